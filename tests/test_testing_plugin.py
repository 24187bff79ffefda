"""The two front ends of geocbf_spec.testing: the pytest plugin and `geocbf testgen`."""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from geocbf_spec.errors import SpecError, UsageError
from geocbf_spec.testing.cli import add_testgen_parser
from geocbf_spec.testing.testgen import default_output, render_module, write_module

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
PLANTED = ROOT / "tests" / "data" / "testing" / "planted_unsafe_pd.yaml"
BASE = ["-p", "no:cacheprovider", "-q"]


# ---------------------------------------------------------------------------------------- plugin
def test_plugin_is_a_noop_without_its_option(pytester):
    shutil.copy(R3_SPEC, pytester.path / "spec.yaml")
    pytester.makepyfile("def test_one():\n    assert True\n")
    res = pytester.runpytest(*BASE)
    res.assert_outcomes(passed=1)


def test_plugin_import_is_light():
    """Loading the plugin (every pytest run) imports neither hypothesis nor the strategies."""
    code = (
        "import sys, geocbf_spec.testing.plugin\n"
        "bad = [m for m in ('hypothesis', 'geocbf_spec.testing.strategies', "
        "'geocbf_spec.testing.properties', 'cvxpy') if m in sys.modules]\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_plugin_collects_every_property_of_every_spec(pytester):
    d = pytester.mkdir("specs")
    shutil.copy(R3_SPEC, d / "a.yaml")
    shutil.copy(PLANTED, d / "b.yml")
    (d / "notes.txt").write_text("not a spec")
    pytester.makepyfile("def test_one():\n    assert True\n")
    res = pytester.runpytest(*BASE, "--co", "--geocbf-specs", str(d))
    out = res.stdout.str()
    assert "a.yaml::row_consistency" in out and "b.yml::forward_invariance" in out
    assert "test_one" not in out  # without positional arguments, only the specs
    assert "22 tests collected" in out
    res = pytester.runpytest(*BASE, "--co", "--geocbf-specs", str(d), str(pytester.path))
    assert "23 tests collected" in res.stdout.str()  # with them, in addition


def test_plugin_runs_properties_and_passes_on_a_good_spec(pytester):
    res = pytester.runpytest(
        *BASE,
        "--geocbf-specs",
        str(R3_SPEC),
        "--geocbf-properties",
        "qp_optimality,cbf_rows_satisfied,safety_filter_passthrough",
    )
    res.assert_outcomes(passed=3)


def test_plugin_fails_with_a_shrunk_replayable_counterexample(pytester):
    res = pytester.runpytest(
        *BASE, "--geocbf-specs", str(PLANTED), "--geocbf-properties", "forward_invariance"
    )
    res.assert_outcomes(failed=1)
    out = res.stdout.str()
    assert "geocbf property 'forward_invariance' failed for spec 'planted-unsafe-pd'" in out
    assert "left C" in out and "replay(" in out
    assert "v=[0.0, 0.0, 0.0]" in out  # shrunk to a state at rest
    assert "Failing test case" in out or "Falsifying example" in out  # hypothesis' report


def test_plugin_profiles_and_a_user_defined_profile(pytester):
    # subprocesses: --hypothesis-profile loads a profile globally, which must not leak into
    # this session's other hypothesis tests
    res = pytester.runpytest_subprocess(
        *BASE, "--co", "--geocbf-specs", str(R3_SPEC), "--hypothesis-profile", "geocbf-thorough"
    )
    assert res.ret == 0, res.stdout.str()
    # a profile registered first (e.g. in a conftest) is kept, not overwritten or rejected
    pytester.makeconftest(
        "from hypothesis import settings\n"
        "settings.register_profile('geocbf-ci', max_examples=3, deadline=None, database=None)\n"
    )
    res = pytester.runpytest_subprocess(
        *BASE,
        "--geocbf-specs",
        str(R3_SPEC),
        "--geocbf-properties",
        "qp_optimality",
        "--hypothesis-profile",
        "geocbf-ci",
    )
    res.assert_outcomes(passed=1)


def test_plugin_usage_errors(pytester):
    res = pytester.runpytest(*BASE, "--geocbf-specs", str(pytester.path / "missing"))
    assert res.ret != 0 and "does not exist" in res.stderr.str()
    res = pytester.runpytest(
        *BASE, "--co", "--geocbf-specs", str(R3_SPEC), "--geocbf-properties", "nope"
    )
    assert res.ret != 0 and "unknown nope" in (res.stdout.str() + res.stderr.str())


# --------------------------------------------------------------------------------------- testgen
def test_render_module_is_readable_pytest(tmp_path):
    out = tmp_path / "tests" / "test_fig2.py"
    text = render_module(R3_SPEC, out, "paper-fig2-point-mass")
    compile(text, str(out), "exec")
    assert text.count("\ndef test_") == 12  # 11 properties + the shape-coverage test
    assert "def test_forward_invariance(case):" in text
    assert '@property_settings("row_consistency")' in text
    assert "from geocbf_spec.testing import properties as P" in text
    assert "specs/paper_fig2_point_mass.yaml" in text  # relative to the module's folder
    assert str(tmp_path) not in text


def test_write_module_refuses_to_overwrite(tmp_path):
    out = tmp_path / "test_fig2.py"
    assert write_module(R3_SPEC, out) == out
    first = out.read_text()
    with pytest.raises(UsageError, match="--force"):
        write_module(R3_SPEC, out)
    write_module(R3_SPEC, out, force=True, properties=["qp_optimality"])
    assert out.read_text() != first and out.read_text().count("\ndef test_") == 1
    with pytest.raises(UsageError, match=r"\.py"):
        write_module(R3_SPEC, tmp_path / "x.txt")
    with pytest.raises(UsageError, match="unknown"):
        write_module(R3_SPEC, tmp_path / "test_y.py", properties=["nope"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    with pytest.raises(SpecError):
        write_module(bad, tmp_path / "test_bad.py")
    assert not (tmp_path / "test_bad.py").exists()
    assert default_output("specs/My Spec.yaml") == Path("tests/test_my_spec.py")


def test_testgen_subcommand_via_argparse(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="geocbf")
    add_testgen_parser(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "test_gen.py"
    args = parser.parse_args(["testgen", str(R3_SPEC), "-o", str(out)])
    assert args.func(args) == 0
    assert out.exists() and "wrote" in capsys.readouterr().out
    args = parser.parse_args(["testgen", str(R3_SPEC), "-o", str(out)])
    with pytest.raises(UsageError):
        args.func(args)


def test_testgen_through_the_geocbf_cli(tmp_path, capsys):
    from geocbf_spec import cli

    out = tmp_path / "test_gen.py"
    assert cli.main(["testgen", str(R3_SPEC), "-o", str(out)]) == 0
    assert cli.main(["testgen", str(R3_SPEC), "-o", str(out)]) == 2  # exists, no --force
    assert "--force" in capsys.readouterr().err
    assert cli.main(["testgen", str(R3_SPEC), "-o", str(out), "--force"]) == 0


def test_generated_module_passes_and_fails_where_it_should(pytester):
    good = write_module(
        R3_SPEC,
        pytester.path / "test_good.py",
        properties=["row_consistency", "qp_optimality", "rotation_equivariance"],
    )
    bad = write_module(PLANTED, pytester.path / "test_bad.py", properties=["forward_invariance"])
    res = pytester.runpytest(*BASE, str(good), str(bad))
    res.assert_outcomes(passed=3, failed=1)
    out = res.stdout.str()
    assert "test_forward_invariance" in out and "replay(" in out and "left C" in out
