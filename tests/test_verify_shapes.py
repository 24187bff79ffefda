"""``geocbf verify`` generic over constraint shapes (issue 13 item 2, MATH.md 6 and 8).

* the reports of the example specs (fixed balls) are unchanged: golden files written by main's
  code before the shape work (``tests/data/verify_golden``, small settings, timings and the
  version-dependent run key removed). A deliberate change of verify's numbers regenerates them:
  ``json.dumps(_strip(verify_spec(spec, **GOLDEN_SETTINGS).data), indent=1) + "\n"`` per spec;
* D per shape (``shape.singular_components``), the per-constraint D summary, a shape whose D is
  empty (halfspace), speed rows in the margin LP;
* moving shapes: states carry a time, the worst t is reported, counterexamples replay at their t;
* the three campaigns with known answers (``verify/``), each checked against the mathematics
  written in its comment.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from cases import BALL_SPECS
from cli_inproc import run_cli

import geocbf_spec as gc
from geocbf_spec.spec import validate_spec_data
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.campaign import campaign_base_data, compare, load_campaign
from geocbf_spec.verify.cli import replay_state
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.sampling import Domain

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "verify_golden"
SPECS = BALL_SPECS  # the paper's examples (the shape examples: tests/test_examples_shapes.py)
GOLDEN_SETTINGS = dict(
    samples=3000, seed=3, probes=64, lipschitz_pairs=8, margin_pairs=100, on_d_samples=400
)
SMALL = dict(probes=64, lipschitz_pairs=12, margin_pairs=200, on_d_samples=300)
POINTING = ROOT / "verify" / "fault_pointing_keepout_small_torque.yaml"
CONTROL = ROOT / "verify" / "control_pointing_keepout_speed_limit.yaml"
MOVING = ROOT / "verify" / "fault_moving_obstacle_overtakes.yaml"


def _strip(data: dict) -> dict:
    d = json.loads(json.dumps(data))
    for k in (
        "elapsed_s",
        "feasibility_s",
        "feasibility_samples_per_s",
        "run_key",
        "falsification_s",
    ):
        d["run"].pop(k, None)
    return d


@pytest.fixture(scope="module")
def campaign_reports():
    out = {}
    for p in (POINTING, CONTROL, MOVING):
        camp, spec, source = load_campaign(p)
        out[p.stem] = (camp, spec, verify_spec(spec, source=source, samples=8000, **SMALL))
    return out


# -------------------------------------------------------------------- fixed balls: unchanged
@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_example_spec_reports_are_unchanged(path):
    """What main's verify wrote before verify went through the shape blocks (timings and the
    version-dependent run key aside): the same keys, strings, counts and verdicts, and floats to
    1e-9 relative. On the tested pins the text is identical apart from the floats it quotes at
    full precision (compared as floats: the compiled verify chunk's last bits); at the lowest
    supported numpy/scipy a float of a counterexample's state differs in its 12th digit
    (measured in CI)."""
    rep = verify_spec(gc.load_spec(str(path)), **GOLDEN_SETTINGS)
    got = json.loads(json.dumps(_strip(rep.data)))
    want = json.loads((GOLDEN / f"{path.stem}.json").read_text())
    _same(got, want, "report")


def _same(a, b, where):
    if isinstance(b, float) or isinstance(a, float):
        assert isinstance(a, int | float) and isinstance(b, int | float), where
        # abs 1e-9: a fitted slope near 0 (-2.7e-4) moves by 1e-11 when u moves by an ulp
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9), (where, a, b)
    elif isinstance(b, dict):
        assert isinstance(a, dict) and list(a) == list(b), (where, list(a), list(b))
        for k in b:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(b, str) and isinstance(a, str):
        # a float quoted at full precision in a text (the certificate's cap and covering
        # radius) is compared as the floats are: the compiled verify chunk's rows differ from
        # numpy's in the last bits (docs/performance.md); the rest of the text is the same
        assert _NUMBER.split(a) == _NUMBER.split(b), (where, a, b)
        for x, y in zip(_NUMBER.findall(a), _NUMBER.findall(b), strict=True):
            assert x == y or float(x) == pytest.approx(float(y), rel=1e-9, abs=1e-9), (where, x, y)
    else:
        assert a == b, (where, a, b)


_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def test_fixed_ball_reports_have_no_shape_fields():
    rep = verify_spec(gc.load_spec(str(SPECS[0])), samples=500, **SMALL)
    sing = rep.data["singular_set"]
    assert "per_constraint" not in sing and "worst_t" not in rep.data["feasibility"]
    assert all("shape" not in c and "codimension" not in c for c in sing["components"])


# ---------------------------------------------------------------------- D per shape, speed
HALFSPACE_SPEC = """
name: wall-and-post
system: {manifold: R3, mass: 1.0}
reference: {kind: constant, point: [0.0, 0.0, 0.0]}
constraints:
  - {name: wall, shape: halfspace, normal: [1, 0, 0], offset: 2.0, gamma: 2.0, mu: 10.0}
  - {name: post, center: [-1.0, 0.0, 0.0], keep: outside, radius: 0.5, gamma: 2.0, mu: 10.0}
  - {name: rate, shape: speed, max: 2.0, mu: 1.0}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp: {H: identity, lambda: 1000.0, input_bounds: {max_abs: 20.0}, fallback: zero}
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [0.5, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
simulation: {t_final: 5.0, dt: 0.001}
verification:
  samples: 4000
  seed: 1
  velocity_bound: 2.5
  position_bounds: {lower: [-3, -3, -3], upper: [3, 3, 3]}
"""


def test_halfspace_empty_d_and_speed_rows():
    spec = gc.loads_spec(HALFSPACE_SPEC)
    rep = verify_spec(spec, **SMALL)
    sing = rep.data["singular_set"]
    per = {p["constraint"]: p for p in sing["per_constraint"]}
    assert per["wall"]["shape"] == "halfspace" and per["wall"]["D_empty"]
    assert per["wall"]["components"] == [] and per["wall"]["samples"] == 0
    assert per["post"]["components"] == [{"component": "centre", "codimension": 3}]
    assert not per["post"]["D_meets_C"]  # the post's centre is outside C
    assert per["rate"]["components"] == [{"component": "rest", "codimension": 3}]
    assert per["rate"]["D_meets_C"] and per["rate"]["qp_feasible_on_D"]
    near = {n["row"]: n for n in sing["near_D"]}
    assert near["wall"]["expected_codimension"] is None
    assert near["rate"]["expected_codimension"] == 3
    rest = [c for c in sing["components"] if c["set"] == "D_CBF,rate"]
    assert rest[0]["shape"] == "speed" and rest[0]["expected_in_C"] is True
    # the speed row is in the margin LP: a state at the limit moving outward needs v.u <= 0
    ctx = VerifyContext(spec, 0)
    q, v = np.array([[0.0, 2.0, 0.0]]), np.array([[0.0, 1.99, 0.0]])
    an = ctx.analyse(q, v)
    names = list(ctx.constraints.names)
    assert an.phi0_norm[0, names.index("rate")] == pytest.approx(2 * 1.99)
    assert "wall" in rep.text() and "D = empty" in rep.text()


# --------------------------------------------------------------------------- timed domains
def test_timed_domain_is_index_based_and_uniform_in_t():
    _camp, spec, _ = load_campaign(MOVING)
    ctx = VerifyContext(spec, 5)
    assert ctx.moving and ctx.domain.timed and ctx.domain.dim == 3 + 3 + 1
    q, _v, t = ctx.domain.timed_states(np.arange(2000))
    q2, _v2, t2 = ctx.domain.timed_states(np.arange(700, 1300))
    assert np.array_equal(q[700:1300], q2) and np.array_equal(t[700:1300], t2)
    assert t.min() >= 0.0 and t.max() <= 4.0 and abs(t.mean() - 2.0) < 0.05
    # a static set keeps the untimed domain (the float 0.0)
    static = VerifyContext(gc.load_spec(str(SPECS[0])), 5)
    assert not static.domain.timed and static.domain.timed_states(np.arange(3))[2] == 0.0
    d = Domain(ctx.domain.manifold, ctx.domain.box, 1.0, ctx.domain.shift, None)
    assert d.dim == 6


# ------------------------------------------------------------ campaign 1: pointing, small box
def _angle(R: np.ndarray, b, r) -> float:
    return float(np.arccos(np.clip((R @ np.asarray(b, float)) @ np.asarray(r, float), -1, 1)))


def test_pointing_keepout_small_torque_fails(campaign_reports):
    camp, _spec, rep = campaign_reports[POINTING.stem]
    assert compare(camp, rep, POINTING)["matches"]
    assert rep.verdict == "fail" and rep.checks["feasibility"] == "FAIL"
    theta = math.radians(40)
    feas = rep.data["feasibility"]["counterexamples"]
    assert feas
    for ce in feas:
        phi = _angle(np.asarray(ce["q"]), [0, 0, 1], [1, 0, 0])
        assert phi >= theta - 1e-9 and ce["binding_rows"] == ["sun"]  # in C, the sun row binds
        # the worst states are near the anti-aligned D (the row scales as 1 / sin phi) ...
        assert min(abs(phi - theta), math.pi - phi) < 0.6
    per = rep.data["singular_set"]["per_constraint"][0]
    assert [c["component"] for c in per["components"]] == ["aligned", "anti-aligned"]
    anti = [c for c in rep.data["singular_set"]["components"] if c["component"] == "anti-aligned"]
    # ... but ON it the row is -|W x b|^2 + mu (gamma (1 + cos theta))^3 > 0 for |W| <= 3
    assert anti[0]["in_C"] == anti[0]["samples"] and anti[0]["infeasible"] == 0


def test_pointing_keepout_edge_state_is_infeasible_as_computed():
    """The campaign comment's state on the cone's edge, turning about the bisector of b and
    y = R^T r at |W| = 3: h = 0 and margin = 0.25 |phat|_1 - (1 - cos theta)/2 w^2 / sin theta."""
    _, spec, _ = load_campaign(POINTING)
    theta, w = math.radians(40), 3.0
    # R rotates e3 (= b) to R b at angle theta from r = e1, in the x-z plane
    a = math.pi / 2 - theta
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    b, y = np.array([0.0, 0, 1]), R.T @ np.array([1.0, 0, 0])
    W = w * (b + y) / np.linalg.norm(b + y)
    out = replay_state(spec, {"q": R.tolist(), "v": W.tolist(), "t": 0.0})
    assert out["g"][0] == pytest.approx(0.0, abs=1e-12) and out["h"][0] == pytest.approx(
        0, abs=1e-12
    )
    p = -np.cross(b, y)
    ph = p / np.linalg.norm(p)
    expect = 0.25 * np.abs(ph).sum() - (1 - math.cos(theta)) / 2 * w**2 / math.sin(theta)
    assert out["margin"] == pytest.approx(expect, abs=1e-9) and expect < -1.2
    assert out["infeasible"] and out["linprog_margin"] == pytest.approx(expect, abs=1e-8)


# ------------------------------------------------- campaign 2: the same with a rate limit
def test_pointing_keepout_with_speed_limit_has_no_counterexample(campaign_reports):
    camp, spec, rep = campaign_reports[CONTROL.stem]
    assert compare(camp, rep, CONTROL)["matches"]
    assert not rep.counterexamples and rep.data["feasibility"]["infeasible"] == 0
    assert rep.data["feasibility"]["min_margin"] >= 0.0
    # the proof in the campaign comment, checked densely: uniform attitudes, |W| <= 0.2, in C
    ctx = VerifyContext(spec, 11)
    rng = np.random.default_rng(11)
    n = 60000
    q = ctx.manifold.point_from_cube(rng.random((n, 3)))
    v = ctx.manifold.tangent_from_cube(q, rng.random((n, 3)), 0.2)
    an = ctx.analyse(q, v)
    assert an.in_c.sum() > 20000
    assert an.margin.margin[an.in_c].min() >= -1e-12


# ----------------------------------------------------- campaign 3: a moving obstacle overtakes
def test_moving_obstacle_fails_at_reported_t(campaign_reports):
    camp, spec, rep = campaign_reports[MOVING.stem]
    assert compare(camp, rep, MOVING)["matches"]
    feas = rep.data["feasibility"]
    assert feas["status"] == "FAIL" and 0.0 < feas["worst_t"] < 4.0
    assert feas["worst_t"] == feas["counterexamples"][0]["t"]
    assert "t uniform in [0, 4]" in rep.data["domain"]["description"]
    ces = feas["counterexamples"]
    assert len({ce["t"] for ce in ces}) == len(ces)  # each carries its own time
    assert any(set(ce["binding_rows"]) == {"intruder", "speed_limit"} for ce in ces)
    for ce in ces[:3]:
        # replayed at its t: infeasible, the same margin; the same (q, v) at another t is not
        out = replay_state(spec, {"q": ce["q"], "v": ce["v"], "t": ce["t"]})
        assert out["infeasible"] and out["margin"] == pytest.approx(ce["margin"], abs=1e-12)
        later = replay_state(spec, {"q": ce["q"], "v": ce["v"], "t": ce["t"] + 2.0})
        assert later["margin"] != pytest.approx(ce["margin"])


def test_moving_obstacle_conflict_state_as_computed():
    """d = D e1 with D = 1 + sqrt(2), v = e1: the speed row forces u_1 <= 0, the intruder row
    u_1 >= 4 - 4/D; both rows are along e1, so the margin is -(4 - 4/D)/2 exactly."""
    _, spec, _ = load_campaign(MOVING)
    D, t = 1 + math.sqrt(2), 1.5  # the intruder is at x = -4 + 3 t = 0.5
    q = [0.5 + D, 0.0, 0.0]
    out = replay_state(spec, {"q": q, "v": [1.0, 0.0, 0.0], "t": t})
    assert out["h"][0] == pytest.approx(0.0, abs=1e-12) and out["g"][1] == 0.0
    assert out["margin"] == pytest.approx(-(4 - 4 / D) / 2, abs=1e-9) and out["infeasible"]
    assert replay_state(spec, {"q": q, "v": [1.0, 0.0, 0.0], "t": 0.0})["margin"] > 0


def test_moving_obstacle_without_the_speed_limit_is_not_a_counterexample():
    """The speed limit is the cause: without it the sampling finds no infeasible state."""
    camp, _, _ = load_campaign(MOVING)
    base = campaign_base_data(MOVING, camp)
    base["constraints"] = [c for c in base["constraints"] if c["name"] == "intruder"]
    assert len(base["constraints"]) == 1
    rep = verify_spec(validate_spec_data(base), samples=8000, **SMALL)
    assert rep.data["feasibility"]["infeasible"] == 0


def test_moving_report_identical_for_any_worker_count():
    _, spec, _ = load_campaign(MOVING)
    a = verify_spec(spec, samples=3000, workers=1, chunk=512, **SMALL)
    b = verify_spec(spec, samples=3000, workers=2, chunk=512, **SMALL)
    da, db = _strip(a.data), _strip(b.data)
    for d in (da, db):
        d.pop("run")
    assert da == db


# --------------------------------------------------------------------------- hostile inputs
def test_lipschitz_pairs_zero_runs():
    """lipschitz_pairs = 0 is a valid setting (it crashed: np.concatenate of nothing)."""
    rep = verify_spec(gc.load_spec(str(SPECS[0])), samples=500, probes=16, lipschitz_pairs=0)
    assert rep.data["lipschitz"]["pairs"] == 0


def test_bare_gamma_sweep_skips_speed():
    """``--sweep gamma=...`` sets the gain of every constraint that has one; it gave speed a
    gamma, which the spec refuses (every variant of a spec with a speed limit was invalid)."""
    from geocbf_spec.verify.sweep import apply_assignment, build_variant

    camp, _, _ = load_campaign(CONTROL)
    base = campaign_base_data(CONTROL, camp)
    data = json.loads(json.dumps(base))
    apply_assignment(data, "gamma", 3.0)
    assert data["constraints"][0]["gamma"] == 3.0 and "gamma" not in data["constraints"][1]
    apply_assignment(data, "mu", 2.0)
    assert [c["mu"] for c in data["constraints"]] == [2.0, 2.0]
    spec = build_variant(base, {"gamma": 3.0}, source="x", campaign=False)
    assert spec.constraints[0].gamma == 3.0


def test_per_constraint_moving_flag_is_per_constraint():
    """A fixed ball in the same block as a moving one is not reported as moving."""
    from geocbf_spec.spec import parse_yaml

    raw, _ = parse_yaml((ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml").read_bytes())
    raw["constraints"][0]["center"] = {
        "kind": "circle",
        "axis": [0, 0, 1],
        "half_angle_deg": 90,
        "rate": 0.5,
    }
    ctx = VerifyContext(validate_spec_data(raw), 0)
    assert ctx.moving and len(ctx.constraints.blocks) == 1
    assert ctx.moving_constraints().tolist() == [True, False]
    rep = verify_spec(validate_spec_data(raw), samples=1000, **SMALL)
    assert [p["moving"] for p in rep.data["singular_set"]["per_constraint"]] == [True, False]


def test_replay_of_a_moving_spec_without_t_says_so():

    _, spec, _ = load_campaign(MOVING)
    state = {"q": [2.9, 0.0, 0.0], "v": [1.0, 0.0, 0.0]}
    assert "t_note" in replay_state(spec, state)
    assert "t_note" not in replay_state(spec, {**state, "t": 1.5})
    static = gc.load_spec(str(SPECS[0]))
    assert "t_note" not in replay_state(static, {"q": [2.0, 0, 0], "v": [0, 0, 0]})
    # the command's output is checked, not a fresh process (tests/cli_inproc.py)
    r = run_cli("verify", str(MOVING), "--replay", json.dumps(state))
    assert r.returncode in (0, 1) and "no t was given" in r.stderr


def test_moving_margin_lipschitz_includes_the_time_direction(campaign_reports):
    """The covering radius of a timed domain includes dt, so L must too."""
    _, _, rep = campaign_reports[MOVING.stem]
    cert = rep.data["certificate"]
    assert "in t" in cert["L_source"] and any("dt^2" in a for a in cert["assumptions"])
    assert "+ (t - t')^2" in rep.data["domain"]["metric"]
    # pairs: (q, v) perturbations plus one time perturbation per base state and rho
    ml = rep.data["feasibility"]["margin_lipschitz"]
    _, _, static = campaign_reports[POINTING.stem]
    assert ml["pairs"] > static.data["feasibility"]["margin_lipschitz"]["pairs"]
