"""The pytest plugin and testgen as a user meets them (issue 16 "Pytest plugin"): pasteable node
ids, an invalid spec as one failed item with the CLI's message, the vacuous-run message, whole
docstrings in generated modules, and a light import."""

from __future__ import annotations

import ast
import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from geocbf_spec.testing.testgen import render_module

pytest_plugins = ["pytester"]

# pytester's in-process runs drop the modules first imported inside them, and numpy and numba
# cannot be loaded twice in one process; geocbf_spec imports its public names on first use, so
# they are loaded here, before any in-process run.
import geocbf_spec as _gc  # noqa: E402

for _name in _gc.__all__:
    getattr(_gc, _name)
# ... and numba's lazily imported parts, loaded by a compiled step (a duplicate registration of
# numba's types otherwise fails the second in-process run that compiles or loads a kernel)
_gc.simulate_spec(
    _gc.load_spec(Path(__file__).resolve().parents[1] / "specs" / "paper_fig2_point_mass.yaml"),
    t_final=0.02,
    dt=0.01,
)

ROOT = Path(__file__).resolve().parents[1]
R3_SPEC = ROOT / "specs" / "paper_fig2_point_mass.yaml"
BASE = ["-p", "no:cacheprovider", "-q"]


def test_invalid_spec_is_one_failed_item_and_the_session_goes_on(pytester):
    d = pytester.mkdir("specs")
    shutil.copy(R3_SPEC, d / "good.yaml")
    (d / "bad.yaml").write_text("name: bad\nsystem: {manifold: R3, mass: -1}\n")
    res = pytester.runpytest(
        *BASE, "--geocbf-specs", str(d), "--geocbf-properties", "row_consistency"
    )
    res.assert_outcomes(passed=1, failed=1)  # not "Interrupted: 1 error during collection"
    out = res.stdout.str()
    assert "Interrupted" not in out and "Traceback" not in out
    assert "specs/bad.yaml::load" in out
    assert "error: " in out and "system.mass: expected a number > 0, got -1" in out


def test_node_ids_can_be_pasted_back(pytester):
    d = pytester.mkdir("specs")
    shutil.copy(R3_SPEC, d / "a.yaml")
    res = pytester.runpytest(*BASE, "--co", "--geocbf-specs", str(d))
    ids = [ln for ln in res.stdout.lines if ln.startswith("specs/a.yaml::")]
    assert "specs/a.yaml::row_consistency" in ids and len(ids) == 11
    # the id as printed, pasted alone: exactly that item runs (no --geocbf-specs needed)
    res = pytester.runpytest(*BASE, "specs/a.yaml::row_consistency")
    res.assert_outcomes(passed=1)
    res = pytester.runpytest(*BASE, "--co", "specs/a.yaml")
    assert "11 tests collected" in res.stdout.str()


def test_yaml_arguments_that_are_not_specs_are_left_alone(pytester):
    """A YAML file without a top-level ``system:`` key is not taken for a spec; one with it
    that does not load is one failed load item."""
    (pytester.path / "other.yaml").write_text("just: data\n")
    res = pytester.runpytest(*BASE, "other.yaml")
    # pytest's own answer for a file no plugin collects ("found no collectors"), as before
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    assert "::load" not in res.stdout.str() and "geocbf" not in res.stdout.str()
    (pytester.path / "broken.yaml").write_text("name: x\nsystem: {manifold: R4}\n")
    res = pytester.runpytest(*BASE, "broken.yaml")
    res.assert_outcomes(failed=1)
    assert "broken.yaml::load" in res.stdout.str() and "error: " in res.stdout.str()


def test_vacuous_run_message_speaks_to_users_without_a_strategy():
    from geocbf_spec.testing import PROPERTIES, SpecHarness, run_property
    from geocbf_spec.testing.runner import property_settings

    H = SpecHarness.from_path(R3_SPEC)
    never = dataclasses.replace(
        PROPERTIES["row_consistency"], check=lambda H, case, tol=None: "never applies here"
    )
    with pytest.raises(AssertionError) as ei:
        run_property(H, never, settings_=property_settings(never))
    msg = str(ei.value)
    assert "check the strategy" not in msg
    assert "checked nothing" in msg and "most often: never applies here" in msg
    assert "--geocbf-properties" in msg


def test_testgen_docstrings_are_whole_sentences():
    from geocbf_spec.testing import PROPERTIES

    text = render_module(R3_SPEC, Path("tests/test_x.py"), "x")
    tree = ast.parse(text)
    docs = {
        f.name[len("test_") :]: ast.get_docstring(f)
        for f in tree.body
        if isinstance(f, ast.FunctionDef) and f.name.startswith("test_")
    }
    for name, p in PROPERTIES.items():
        if name not in docs:
            continue
        doc = " ".join(docs[name].split())
        first = " ".join(p.check.__doc__.strip().split("\n\n")[0].split())
        assert doc == first, name
        assert doc.endswith((".", ")", "``")), (name, doc)  # a sentence's end, not cut
    assert max(len(ln) for ln in text.splitlines()) <= 100
    # the property that used to be cut after "and the"
    assert docs["backend_agreement"].split()[-1] != "the"


def test_plugin_import_costs_little():
    """Importing the plugin without --geocbf-specs imports no numpy, scipy or pydantic (the
    geocbf_spec package imports its public names on first use)."""
    code = (
        "import sys, geocbf_spec.testing.plugin\n"
        "print([m for m in ('numpy', 'scipy', 'pydantic', 'numba', 'geocbf_spec.api') "
        "if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_lazy_package_keeps_its_public_names():
    import geocbf_spec as gc
    import geocbf_spec.simulate  # the submodule of the same name as the function

    assert callable(gc.simulate) and gc.simulate.__module__ == "geocbf_spec.simulate"
    for name in gc.__all__:
        assert getattr(gc, name) is not None, name
    with pytest.raises(AttributeError):
        gc.no_such_name  # noqa: B018
