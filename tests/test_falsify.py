"""Falsification before every verdict (issue 15 item 3, :mod:`geocbf_spec.verify.falsify`).

* planted thin pockets that the sampling misses (an R3 keep-out ball at the speed bound, an S2
  keep-out cap, and keep-out balls of other sizes and places computed here from the formula):
  without falsification verify reports 0 infeasible sampled states, with it the feasibility
  check FAILs with a counterexample in C that HiGHS and ``--replay`` confirm;
* every iterate of the search stays in K cap C (on the manifold, g, h >= 0, |v| <= bound, in the
  position box, t in [0, t_final]) on R3, S2 and SO3 and a moving constraint;
* a feasible spec gets no counterexample; the same seed gives the same block; the budget is a
  setting (0 switches it off) and bad values are refused.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli_inproc import run_cli

import geocbf_spec as gc
from geocbf_spec.errors import UsageError
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.campaign import compare, load_campaign
from geocbf_spec.verify.cli import replay_state
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.core import FALSIFY_WHERE, _draw_in_c
from geocbf_spec.verify.falsify import falsify, start_states

ROOT = Path(__file__).resolve().parents[1]
POCKETS = ROOT / "tests" / "data" / "pockets"
SMALL = dict(probes=32, lipschitz_pairs=4, margin_pairs=50, on_d_samples=100)


def _check_counterexample(spec, ce, vb):
    """A falsification counterexample: in C and K, negative margin confirmed by HiGHS and by
    the replay of its state."""
    assert ce["where"].startswith(FALSIFY_WHERE)
    assert ce["margin"] < 0 and ce["linprog_margin"] is not None and ce["linprog_margin"] < 0
    assert abs(ce["linprog_margin"] - ce["margin"]) < 1e-7
    assert min(ce["g"]) >= 0 and min(ce["h"]) >= 0
    assert np.linalg.norm(ce["v"]) <= vb * (1 + 1e-12)
    rep = replay_state(spec, {"q": ce["q"], "v": ce["v"], "t": ce["t"]})
    assert rep["infeasible"] and rep["in_C"] and rep["margin"] < 0


@pytest.mark.parametrize(
    "name, samples",
    [("r3_keepout_thin", 200_000), ("s2_cap_thin", 200_000)],
)
def test_thin_pocket_missed_by_sampling_found_by_falsification(name, samples):
    spec = gc.load_spec(str(POCKETS / f"{name}.yaml"))
    vb = spec.verification.velocity_bound
    off = verify_spec(spec, samples=samples, seed=0, falsify_evaluations=0, **SMALL).data
    assert off["feasibility"]["infeasible"] == 0  # the sampling misses the pocket
    assert off["checks"]["feasibility"]["status"] != "FAIL"
    assert "falsification" not in off["feasibility"]
    assert off["settings"]["falsify_evaluations"] == 0
    on = verify_spec(spec, samples=20_000, seed=0, **SMALL).data  # default: on
    assert on["feasibility"]["infeasible"] == 0
    assert on["checks"]["feasibility"]["status"] == "FAIL" and on["verdict"] == "fail"
    fal = on["feasibility"]["falsification"]
    assert fal["found"] >= 1 and fal["min_margin"] < 0
    assert fal["evaluations"] <= fal["budget_evaluations"]
    ces = on["feasibility"]["counterexamples"]
    assert ces and ces == fal["counterexamples"]
    assert on["certificate"]["kind"] == "statistical"
    for ce in ces:
        _check_counterexample(spec, ce, vb)


def _keepout_pocket(center, radius, gamma, vb, frac):
    """An R3 spec with one keep-out ball whose input bound is ``frac`` of the critical one at the
    corner of K on a coordinate axis (module :mod:`verify/fault_thin_pocket_keepout.yaml`'s
    formula for any radius: at h = 0 with a radial velocity of size vb, ``m = umax - gamma^2 g
    (1 - g/d^2)/d`` with ``g = (d^2 - r^2)/2`` and ``gamma g / d = vb``)."""
    d = (vb + math.sqrt(vb * vb + gamma * gamma * radius * radius)) / gamma  # gamma g / d = vb
    g = (d * d - radius * radius) / 2
    ucrit = gamma * gamma * g * (1 - g / (d * d)) / d
    c = np.asarray(center, dtype=float)
    half = d + 0.4
    data = {
        "name": "planted-keepout-pocket",
        "system": {"manifold": "R3", "mass": 1.0, "gravity": [0.0, 0.0, 0.0]},
        "reference": {"kind": "constant", "point": (c + np.array([0.0, 0.0, radius + 1])).tolist()},
        "constraints": [
            {
                "name": "ball",
                "center": c.tolist(),
                "keep": "outside",
                "radius": radius,
                "gamma": gamma,
                "mu": 10.0,
            }
        ],
        "clf": {"alpha": 4.0, "eps": 1.0, "eta": 1.0},
        "qp": {"H": "identity", "lambda": 1000.0, "input_bounds": {"max_abs": frac * ucrit}},
        "controller": {"kind": "clf_cbf_qp", "kp": 4.0, "kd": 3.0},
        "initial": {"q": (c + np.array([radius + 1, 0.0, 0.0])).tolist(), "v": [0.0, 0.0, 0.0]},
        "simulation": {"t_final": 5.0, "dt": 0.001},
        "verification": {
            "samples": 20000,
            "seed": 0,
            "velocity_bound": vb,
            "position_bounds": {"lower": (c - half).tolist(), "upper": (c + half).tolist()},
        },
    }
    return data


@pytest.mark.parametrize(
    "center, radius, gamma, vb, frac",
    [
        ([0.5, -1.0, 2.0], 0.5, 3.0, 2.0, 0.97),
        ([10.0, 0.0, 0.0], 2.0, 1.5, 4.0, 0.96),
        ([0.0, 0.0, 0.0], 1.0, 1.0, 1.5, 0.98),
    ],
)
def test_planted_keepout_pockets_of_other_sizes(tmp_path, center, radius, gamma, vb, frac):
    path = tmp_path / "pocket.yaml"
    path.write_text(yaml.safe_dump(_keepout_pocket(center, radius, gamma, vb, frac)))
    spec = gc.load_spec(str(path))
    rep = verify_spec(spec, samples=20_000, seed=1, **SMALL).data
    assert rep["feasibility"]["infeasible"] == 0  # too thin for 20000 samples
    assert rep["checks"]["feasibility"]["status"] == "FAIL", rep["feasibility"]["falsification"]
    for ce in rep["feasibility"]["counterexamples"]:
        _check_counterexample(spec, ce, vb)


def test_same_pocket_just_feasible_gives_no_counterexample(tmp_path):
    """The input bound 2 % above the critical one: the minimum margin is positive, so the search
    must not report anything (and reaches close to the true minimum)."""
    path = tmp_path / "pocket.yaml"
    path.write_text(yaml.safe_dump(_keepout_pocket([0.0, 0.0, 0.0], 1.0, 2.0, 3.0, 1.02)))
    rep = verify_spec(gc.load_spec(str(path)), samples=20_000, seed=0, **SMALL).data
    fal = rep["feasibility"]["falsification"]
    assert rep["checks"]["feasibility"]["status"] != "FAIL"
    assert fal["found"] == 0 and fal["counterexamples"] == []
    assert 0 < fal["min_margin"] < fal["min_margin_start"]


def _iterates_in_k_cap_c(spec, seed=0, evaluations=30_000):
    ctx = VerifyContext(spec, seed)
    aux = _draw_in_c(ctx, 11, 32)[:3]
    samp = _draw_in_c(ctx, 13, 32)[:3]
    res = falsify(ctx, start_states(ctx, samp, aux, 16), evaluations)
    assert res is not None and res.evaluations <= evaluations
    man = ctx.manifold
    tt = res.t if ctx.moving else 0.0
    an = ctx.analyse(res.q, res.v, tt)
    assert (an.rows.g >= 0).all() and (an.rows.h >= 0).all()
    assert (np.linalg.norm(res.v, axis=-1) <= ctx.domain.velocity_bound * (1 + 1e-12)).all()
    assert (man.residual(res.q, res.v) <= ctx.tol.state_manifold).all()
    np.testing.assert_array_equal(an.margin.margin, res.margin)
    assert (res.margin <= res.start_margin).all()  # descent never goes up
    if ctx.domain.box is not None:
        flat = res.q.reshape(res.q.shape[0], -1)
        assert (flat >= ctx.domain.box[0]).all() and (flat <= ctx.domain.box[1]).all()
    if ctx.moving:
        assert (res.t >= 0).all() and (res.t <= ctx.t_final).all()
    return res


@pytest.mark.parametrize(
    "path",
    [
        "specs/paper_fig2_point_mass.yaml",
        "specs/paper_fig3_spherical_pendulum.yaml",
        "specs/so3_rigid_body_cones.yaml",
        "specs/spacecraft_sun_avoidance.yaml",
        "specs/pendulum_rotating_keepout.yaml",
    ],
)
def test_every_iterate_stays_in_k_cap_c(path):
    _iterates_in_k_cap_c(gc.load_spec(str(ROOT / path)))


def test_moving_obstacle_campaign_keeps_t_in_range():
    _, spec, _ = load_campaign(ROOT / "verify" / "fault_moving_obstacle_overtakes.yaml")
    res = _iterates_in_k_cap_c(spec)
    assert np.ptp(res.t) > 0  # the time is a coordinate of the search


def test_feasible_spec_has_no_falsification_counterexample_and_is_deterministic():
    spec = gc.load_spec(str(ROOT / "specs" / "paper_fig2_point_mass.yaml"))
    a = verify_spec(spec, samples=3000, seed=3, **SMALL).data
    b = verify_spec(spec, samples=3000, seed=3, **SMALL).data
    fa = a["feasibility"]["falsification"]
    assert fa == b["feasibility"]["falsification"]
    assert fa["found"] == 0 and a["verdict"] != "fail"
    assert fa["min_margin"] <= a["feasibility"]["min_margin"]
    assert sum(fa["start_kinds"].values()) >= fa["starts"] > 0
    assert "falsification_s" in a["run"]


def test_budget_setting_and_refusals(tmp_path):
    spec = gc.load_spec(str(ROOT / "specs" / "paper_fig2_point_mass.yaml"))
    rep = verify_spec(spec, samples=2000, seed=0, falsify_evaluations=5000, **SMALL).data
    fal = rep["feasibility"]["falsification"]
    assert fal["budget_evaluations"] == 5000 and 0 < fal["evaluations"] <= 5000
    for bad in (-1, 1.5, True, 10**9):
        with pytest.raises(UsageError, match="falsify_evaluations"):
            verify_spec(spec, samples=100, falsify_evaluations=bad)
    proc = run_cli("verify", "specs/paper_fig2_point_mass.yaml", "--falsify-evaluations", "-3",
                   "--quiet")  # fmt: skip
    assert proc.returncode == 2 and "--falsify-evaluations" in proc.stderr


def test_pocket_campaign_fails_and_cli_replay_confirms(tmp_path):
    path = ROOT / "verify" / "fault_thin_pocket_keepout.yaml"
    camp, spec, source = load_campaign(path)
    rep = verify_spec(spec, source=source, **camp.settings.options(), **SMALL)
    assert compare(camp, rep, path)["matches"]
    ce = rep.data["feasibility"]["counterexamples"][0]
    state = json.dumps({"q": ce["q"], "v": ce["v"], "t": ce["t"]})
    # the command's output is checked, not a fresh process: in this one (tests/cli_inproc.py)
    proc = run_cli("verify", str(path), "--replay", state)
    assert proc.returncode == 1, proc.stderr
    assert "in C True" in proc.stdout and "INFEASIBLE" in proc.stdout
    proc = run_cli("verify", str(path), "--quiet", "--falsify-evaluations", "0")
    assert proc.returncode == 1  # the campaign no longer matches: sampling alone misses it
    assert "DOES NOT MATCH" in proc.stdout


def test_budget_is_capped_for_many_constraints():
    """The time bound: a deterministic cap from the margin cost model (many rows: fewer
    evaluations, with a note); the example specs keep the requested budget."""
    from types import SimpleNamespace

    from geocbf_spec.verify.falsify import evaluation_budget

    big = SimpleNamespace(constraints=SimpleNamespace(size=3000), lo=np.zeros(3))
    n, note = evaluation_budget(big, 200_000)
    assert 0 < n < 200_000 and "capped" in note
    assert evaluation_budget(big, 200_000) == (n, note)
    ctx = VerifyContext(gc.load_spec(str(ROOT / "specs" / "paper_fig2_point_mass.yaml")), 0)
    assert evaluation_budget(ctx, 200_000) == (200_000, None)
