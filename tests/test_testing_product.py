"""Property tests of product systems: harness, strategies, properties, testgen and the plugin
(``geocbf_spec.testing.product``, issue 14 item 3)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from geocbf_spec.spec.product import load_product_spec
from geocbf_spec.testing import PRODUCT_PROPERTIES, ProductHarness, SpecHarness, run_property
from geocbf_spec.testing import properties as P
from geocbf_spec.testing.harness import Case, PropertyFailure
from geocbf_spec.testing.product import qp_feasibility
from geocbf_spec.testing.runner import replay
from geocbf_spec.testing.testgen import write_module

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs" / "products"
PM, TEAM, SE3 = SPECS / "pendulum_mass.yaml", SPECS / "team_swap_8.yaml", SPECS / "se3_docking.yaml"
QUICK = settings(
    max_examples=15, deadline=None, derandomize=True, database=None,
    suppress_health_check=list(HealthCheck),
)  # fmt: skip

# a state of C of se3_docking where no input in the box satisfies every hard row (found by the
# qp_feasibility property under --hypothesis-profile geocbf-thorough): the initial pose spinning
# at 0.39 and 0.45 rad/s about the body x and z axes towards the Sun keep-out
SE3_Q = [-5.0, 0.6, 0.3, -0.9615543323509201, 0.03951859174987318, -0.271756410859584,
         -0.03951859174987295, 0.9593785414744771, 0.27934046442363475, 0.2717564108595841,
         0.2793404644236347, -0.9209328738253972]  # fmt: skip
SE3_V = [0.0, 0.0, 0.0, -0.3937376638528289, 0.0, -0.44645654586605615]


@pytest.fixture(scope="module")
def pm():
    return SpecHarness.from_path(PM)


def test_from_path_gives_a_product_harness_with_the_product_properties(pm):
    assert isinstance(pm, ProductHarness) and pm.properties is PRODUCT_PROPERTIES
    assert list(PRODUCT_PROPERTIES) == [
        "row_consistency", "manifold_invariants", "qp_optimality", "cbf_rows_satisfied",
        "qp_feasibility", "forward_invariance",
    ]  # fmt: skip
    assert pm.ctrl.manifold.input_dim == 6 and pm.q0.shape == (6,)


def test_strategies_draw_stacked_states_on_the_product_and_in_c(pm):
    ss = pm.strategies
    man = pm.ctrl.manifold
    seen = set()

    @QUICK
    @given(case=ss.mixed_states(in_C=True))
    def in_c(case):
        seen.add(case.label.split("[")[0])
        assert case.q.shape == (6,) and case.v.shape == (6,)
        assert man.residual(case.q, case.v) < 1e-9  # the S2 bob on its sphere, v tangent
        r = pm.ctrl.evaluate(case.t, case.q, case.v)
        assert np.all(r.g >= 0) and np.all(r.h >= 0)

    in_c()
    assert seen >= {"in_C", "in_C_near_initial", "boundary"}
    assert ss.unreached() == []


def test_the_generic_properties_run_on_a_product(pm):
    for name in ("row_consistency", "qp_feasibility", "cbf_rows_satisfied"):
        counts = run_property(pm, name)
        assert counts["applicable"] > 0, name


def test_qp_feasibility_fails_at_a_state_of_c_without_a_feasible_input():
    H = SpecHarness.from_path(SE3)
    case = Case(0.0, np.array(SE3_Q), np.array(SE3_V))
    r = H.ctrl.evaluate(0.0, case.q, case.v)
    assert np.all(r.g >= 0) and np.all(r.h >= 0)  # in C
    with pytest.raises(PropertyFailure, match="no input in the box") as exc:
        qp_feasibility(H, case)
    assert "replay(" in str(exc.value) and "qp_feasibility" in str(exc.value)
    with pytest.raises(PropertyFailure):  # the printed replay call reproduces it
        replay(SE3, "qp_feasibility", t=0.0, q=SE3_Q, v=SE3_V)
    # control: at the spec's initial state (at rest) the rows are feasible
    assert qp_feasibility(H, Case(0.0, H.q0, H.v0)) is None


def test_forward_invariance_catches_a_team_that_collides():
    """PD ignores the separations: agents 0 and 4, 1 m apart, closing at 0.7 m/s and driven
    towards each other by their references, leave C (h < 0) within the 0.3 s horizon, so
    forward invariance fails; the CLF-CBF-QP keeps the same state in C."""
    spec = load_product_spec(TEAM)
    qp = ProductHarness(spec)
    pd = ProductHarness(spec, ctrl=qp.ctrl.replace(kind="geometric_pd"))
    q = qp.q0.copy()
    q[12:15] = q[0:3] + np.array([-1.0, 0.0, 0.0])  # agent4 next to agent0
    v = np.zeros(24)
    v[0], v[12] = -0.35, 0.35  # h = 2 g + gdot = 0.75 - 0.7 = 0.05
    case = Case(0.0, q, v)
    r = qp.ctrl.evaluate(0.0, q, v)
    assert np.all(r.g >= 0) and np.all(r.h >= 0)
    with pytest.raises(PropertyFailure, match="left C"):
        P.forward_invariance(pd, case)
    assert P.forward_invariance(qp, case) is None


def test_nnls_beyond_eight_active_rows_is_exact():
    """A product's QP may have a dozen bounds active: supports larger than 8 must be found
    (the team's optimal steps were reported as non-optimal before)."""
    G, r = np.eye(10), -np.ones(10)
    mu, res = P._nnls_small(G, r)
    assert res == pytest.approx(0.0, abs=1e-12) and np.allclose(mu, 1.0)
    counts = run_property(SpecHarness.from_path(TEAM), "qp_optimality")
    assert counts["applicable"] > 0


def test_testgen_writes_a_product_module_with_the_spec_only_in_literals(tmp_path):
    evil = tmp_path / "evil.yaml"
    text = PM.read_text().replace("name: pendulum-and-mass", 'name: "x\\"); import os #"')
    evil.write_text(text)
    out = write_module(evil, tmp_path / "test_evil.py", properties=["qp_feasibility"])
    src = out.read_text()
    compile(src, str(out), "exec")
    assert "from geocbf_spec.testing import product as PP" in src
    assert "PP.PRODUCT_PROPERTIES['qp_feasibility']" in src.replace('"', "'")
    assert "PP.qp_feasibility(H, case)" in src
    (name_line,) = [ln for ln in src.splitlines() if ln.startswith("SPEC_NAME = ")]
    assert name_line == "SPEC_NAME = 'x\"); import os #'"
    assert src.count("import os") == 1  # only inside that literal
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(out)],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0 and "1 passed" in proc.stdout, proc.stdout + proc.stderr


def test_the_plugin_runs_a_pasted_product_node_id():
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:randomly",
         f"{SE3}::qp_feasibility", f"{PM}::row_consistency", "--hypothesis-profile",
         "geocbf-thorough"],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
        timeout=600,
    )  # fmt: skip
    out = proc.stdout
    assert proc.returncode == 1, out + proc.stderr
    assert "1 failed, 1 passed" in out and "se3_docking.yaml::qp_feasibility" in out
    assert "no input in the box satisfies every hard CBF row" in out and "replay(" in out
