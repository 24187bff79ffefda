"""CLI start-up: the parser, ``--help``, ``--version``'s parse and argument errors import nothing
heavy (issue 12, CI time: every subprocess test of the CLI used to pay about a core-second of
numba, scipy and pydantic before its arguments were parsed).

Each check runs in a fresh interpreter (``sys.modules`` of this pytest process holds everything
already) and reads ``sys.modules`` after the call.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from geocbf_spec import cli
from geocbf_spec.spec.models import INTERACTIVE_MAX_STEPS

ROOT = Path(__file__).resolve().parents[1]

HEAVY = ("numba", "scipy", "cvxpy", "matplotlib", "pydantic", "hypothesis", "daqp", "clarabel")
"""Libraries that a command imports when it needs them, never the parser."""


def _imported_after(code: str) -> dict[str, object]:
    """Run ``code`` in a fresh interpreter at the repo root; the heavy top-level packages and
    the geocbf_spec modules imported afterwards, plus what the code printed to stdout."""
    head = "import contextlib, io, json, sys\nout = io.StringIO()\nresult = None\n"
    tail = (
        f"heavy = sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))\n"
        "ours = sorted(m for m in sys.modules if m.startswith('geocbf_spec'))\n"
        "print(json.dumps({'heavy': heavy, 'ours': ours, 'result': result, "
        "'out': out.getvalue()}))\n"
    )
    probe = head + textwrap.dedent(code).strip() + "\n" + tail
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_importing_the_cli_imports_nothing_heavy() -> None:
    got = _imported_after("import geocbf_spec.cli")
    assert got["heavy"] == []
    assert "geocbf_spec.cli" in got["ours"]


def test_probe_sees_a_heavy_import() -> None:
    # the probe itself can fail: a module that imports numba is reported
    got = _imported_after("import geocbf_spec.fast.cdaqp")
    assert "numba" in got["heavy"]


@pytest.mark.parametrize(
    ("argv", "allowed"),
    [
        (["--help"], ()),
        # its --max-steps default is read from geocbf_spec.spec.models (a pydantic module)
        (["simulate", "--help"], ("pydantic",)),
        (["verify", "--help"], ()),
        (["testgen", "--help"], ()),
        (["check", "--help"], ()),
    ],
    ids=["help", "simulate-help", "verify-help", "testgen-help", "check-help"],
)
def test_help_imports_nothing_heavy(argv: list[str], allowed: tuple[str, ...]) -> None:
    got = _imported_after(
        f"""
        from geocbf_spec.cli import main
        with contextlib.redirect_stdout(out):
            try:
                main({argv!r})
            except SystemExit as exc:
                result = exc.code
        """
    )
    assert [m for m in got["heavy"] if m not in allowed] == []
    assert got["result"] == 0
    assert "usage: geocbf" in str(got["out"])


@pytest.mark.parametrize(
    "argv",
    [
        ["--bogus-option"],
        [],
        ["simulate", "x.yaml"],  # --out is required
        ["simulate", "x.yaml", "--out", "o", "--max-steps", "-3"],
        ["verify", "x.yaml", "--samples", "many"],
        ["frobnicate"],
    ],
    ids=lambda a: " ".join(a) or "no-arguments",
)
def test_argument_errors_import_nothing_heavy(argv: list[str]) -> None:
    got = _imported_after(
        f"""
        from geocbf_spec.cli import main
        result = main({argv!r})
        """
    )
    assert got["heavy"] == []
    assert got["result"] == 2  # the exit code of an argument error is unchanged


def test_building_the_parser_imports_nothing_heavy() -> None:
    got = _imported_after(
        """
        from geocbf_spec.cli import build_parser
        from geocbf_spec.completion import bash_script
        result = len(bash_script(build_parser()))
        """
    )
    assert got["heavy"] == []
    assert isinstance(got["result"], int) and got["result"] > 0


def test_version_imports_the_solver_status_only_when_asked() -> None:
    got = _imported_after(
        """
        from geocbf_spec.cli import main
        with contextlib.redirect_stdout(out):
            try:
                main(["--version"])
            except SystemExit as exc:
                result = exc.code
        """
    )
    assert got["result"] == 0
    assert str(got["out"]).startswith("geocbf ") and "compiled step:" in str(got["out"])
    assert "geocbf_spec.fast.cdaqp" in got["ours"]  # the status line was computed


def test_max_steps_help_names_the_default_and_the_value_is_stored(capsys) -> None:
    parser = cli.build_parser()
    args = parser.parse_args(["simulate", "s.yaml", "--out", "o", "--max-steps", "5e3"])
    assert args.max_steps == 5000
    assert parser.parse_args(["simulate", "s.yaml", "--out", "o"]).max_steps is None
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "--help"])
    shown = " ".join(capsys.readouterr().out.split())
    assert f"than this; default {INTERACTIVE_MAX_STEPS:.3g}" in shown


def test_the_lazy_verify_package_exports_its_names() -> None:
    import geocbf_spec.verify as verify

    for name in verify.__all__:
        assert getattr(verify, name) is not None, name
    assert set(verify.__all__) <= set(dir(verify))
    with pytest.raises(AttributeError, match="no_such_name"):
        verify.no_such_name  # noqa: B018
