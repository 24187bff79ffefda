"""pytest plugin ``geocbf`` (entry point ``pytest11``): run the spec properties as test items.

``pytest --geocbf-specs specs/`` collects every ``*.yaml`` / ``*.yml`` file under the given
paths and runs every property of :data:`geocbf_spec.testing.properties.PROPERTIES` (of
:data:`geocbf_spec.testing.product.PRODUCT_PROPERTIES` for a product spec) as one item
``<spec file>::<property>``, with hypothesis shrinking; a failure prints the shrunk case and a
``replay(...)`` command. Without positional arguments only the specs are collected; with them,
the specs are collected in addition. ``--geocbf-properties a,b`` runs a subset.

Hypothesis profiles ``geocbf-ci`` (the default for these items) and ``geocbf-thorough``
(``--hypothesis-profile geocbf-thorough``) are registered here, unless already registered.

Node ids are pasteable: ``pytest specs/x.yaml::forward_invariance`` (a spec file -- a YAML file
with a top-level ``system:`` key -- given as a positional argument, with or without
``::property``) runs that item without ``--geocbf-specs``.
A spec that does not load is one failed item ``<spec file>::load`` whose message is the CLI's
``error: ...`` line, not a collection error that interrupts the session.

Without ``--geocbf-specs`` (and without a ``geocbf-*`` profile or a spec file argument) every
hook returns at once and nothing heavy (numpy, hypothesis, geocbf) is imported: normal test runs
do not pay for it (importing this module costs about 20 ms: ``geocbf_spec`` imports its public
names on first use).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

_OPT = "geocbf_specs"
_ROOTS = pytest.StashKey[list[Path]]()
"""The resolved ``--geocbf-specs`` roots, in the pytest config's stash."""
_SUFFIXES = (".yaml", ".yml")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("geocbf", "geocbf spec properties")
    group.addoption(
        "--geocbf-specs",
        action="append",
        default=[],
        dest=_OPT,
        metavar="PATH",
        help="collect geocbf spec files (a file or a folder; repeatable) and run every "
        "property of geocbf_spec.testing on each",
    )
    group.addoption(
        "--geocbf-properties",
        default=None,
        dest="geocbf_properties",
        metavar="NAMES",
        help="comma-separated subset of the properties (default: all)",
    )


_SPEC_KEY = re.compile(r"^system\s*:", re.M)
"""A top-level ``system:`` key: a YAML file named on the command line is taken for a spec."""


def _spec_args(config: pytest.Config) -> list[Path]:
    """Spec files named as positional arguments (a pasted node id ``x.yaml::prop`` included):
    YAML files with a top-level ``system:`` key (other YAML files are left to other plugins)."""
    out = []
    for a in config.args:
        p = Path(str(a).split("::", 1)[0])
        if p.suffix in _SUFFIXES and p.is_file():
            try:
                text = p.read_text(encoding="utf-8", errors="replace")
            except OSError:
                continue
            if _SPEC_KEY.search(text):
                out.append(p)
    return out


def _wants_profiles(config: pytest.Config) -> bool:
    prof = config.getoption("hypothesis_profile", None) if _has_option(config) else None
    return (
        bool(config.getoption(_OPT))
        or (isinstance(prof, str) and prof.startswith("geocbf"))
        or bool(_spec_args(config))
    )


def _has_option(config: pytest.Config) -> bool:
    try:
        config.getoption("hypothesis_profile")
    except ValueError:
        return False
    return True


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config: pytest.Config) -> None:
    # tryfirst: the profiles must exist before hypothesis' own plugin loads --hypothesis-profile
    if not _wants_profiles(config):
        return
    from .runner import register_profiles

    register_profiles()
    named = [p.resolve() for p in _spec_args(config)]  # pasted node ids: collect those files
    paths = [str(Path(p)) for p in config.getoption(_OPT)]
    if not paths:
        if named:
            config.stash[_ROOTS] = named
        return
    for p in paths:
        if not Path(p).exists():
            raise pytest.UsageError(f"--geocbf-specs: {p} does not exist")
    config.stash[_ROOTS] = [Path(p).resolve() for p in paths] + named
    explicit = getattr(config, "args_source", None) == pytest.Config.ArgsSource.ARGS
    config.args = [*config.args, *paths] if explicit else paths


def _selected(config: pytest.Config, available: Any) -> list[str]:
    """The properties to run on one spec: ``available`` (its harness' properties), or those of
    ``--geocbf-properties`` among them (a name no spec kind has is a usage error)."""
    from .product import PRODUCT_PROPERTIES
    from .properties import PROPERTIES

    raw = config.getoption("geocbf_properties")
    if not raw:
        return list(available)
    known = {**PROPERTIES, **PRODUCT_PROPERTIES}
    names = [n.strip() for n in raw.split(",") if n.strip()]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise pytest.UsageError(
            f"--geocbf-properties: unknown {', '.join(unknown)}; expected some of "
            f"{', '.join(known)}"
        )
    return [n for n in names if n in available]


def pytest_collect_file(file_path: Path, parent: pytest.Collector) -> Any:
    roots = parent.config.stash.get(_ROOTS, None)
    if not roots or file_path.suffix not in _SUFFIXES:
        return None
    fp = file_path.resolve()
    if any(fp == r or r in fp.parents for r in roots):
        return SpecFile.from_parent(parent, path=file_path)
    return None


class SpecFile(pytest.File):
    """One spec file: loads and compiles it, yields one item per property."""

    def collect(self) -> Any:
        from ..errors import GeocbfError
        from ..textsafe import message_for_terminal
        from .harness import SpecHarness

        try:
            harness = SpecHarness.from_path(self.path)
        except GeocbfError as exc:  # as the CLI says it: one failed item, the session goes on
            yield SpecErrorItem.from_parent(
                self, name="load", message=f"error: {message_for_terminal(exc)}"
            )
            return
        for name in _selected(self.config, harness.properties):
            yield PropertyItem.from_parent(self, name=name, harness=harness)


class SpecLoadError(Exception):
    """A spec of ``--geocbf-specs`` that does not load (its item fails with the message)."""


class SpecErrorItem(pytest.Item):
    """The one item of a spec file that does not load: it fails with the CLI's message."""

    def __init__(self, *, message: str, **kw: Any) -> None:
        super().__init__(**kw)
        self.message = message

    def runtest(self) -> None:
        raise SpecLoadError(self.message)

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> Any:
        return self.message

    def reportinfo(self) -> tuple[Any, int | None, str]:
        return self.path, None, f"{self.path.name}::{self.name}"


class PropertyItem(pytest.Item):
    """One property of one spec, run with hypothesis."""

    def __init__(self, *, harness: Any, **kw: Any) -> None:
        super().__init__(**kw)
        self.harness = harness

    def runtest(self) -> None:
        from .runner import run_property

        run_property(self.harness, self.name)

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> Any:
        from .harness import PropertyFailure

        exc = excinfo.value
        if isinstance(exc, PropertyFailure | AssertionError):
            notes = [n for n in getattr(exc, "__notes__", ()) if n.strip()]  # hypothesis' own
            return "\n".join([str(exc), *notes])
        return super().repr_failure(excinfo)

    def reportinfo(self) -> tuple[Any, int | None, str]:
        return self.path, None, f"{self.path.name}::{self.name}"
