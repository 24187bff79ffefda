"""The ``geocbf testgen`` subcommand (wired into :mod:`geocbf_spec.cli` by
:func:`add_testgen_parser`)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["add_testgen_parser", "cmd_testgen"]


def cmd_testgen(args: argparse.Namespace) -> int:
    """Write the test module; returns the exit code (0). Errors are GeocbfError subclasses."""
    from ..textsafe import for_terminal
    from .testgen import write_module

    props = None
    if args.properties:
        props = [p.strip() for p in args.properties.split(",") if p.strip()]
    out = write_module(args.spec, args.out, force=args.force, properties=props)
    if not out.name.startswith("test_"):
        print(
            f"warning: {for_terminal(out.name)} does not start with test_: pytest will not "
            "collect it by default",
            file=sys.stderr,
        )
    shown = for_terminal(out)
    print(f"wrote {shown} (run: pytest {shown})")
    return 0


def add_testgen_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``testgen SPEC [-o tests/test_<name>.py] [--force] [--properties a,b]``."""
    s = subparsers.add_parser(
        "testgen",
        help="write a pytest module of hypothesis property tests for a spec",
        description="Write a readable pytest module with one hypothesis property test per "
        "geocbf property (row consistency, QP optimality, forward invariance, metamorphic "
        "checks, ...) for SPEC.",
    )
    s.add_argument("spec", help="the spec file")
    s.add_argument(
        "-o",
        "--out",
        default=None,
        help="output module (default: tests/test_<spec stem>.py); never overwritten "
        "without --force",
    )
    s.add_argument("--force", action="store_true", help="overwrite an existing output file")
    s.add_argument(
        "--properties", default=None, help="comma-separated subset of the properties (default: all)"
    )
    s.set_defaults(func=cmd_testgen)
    return s
