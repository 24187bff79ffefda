"""Honest summaries and warnings (issue 16; issue 15 item 5, the simulate half).

Stalls against a constraint, impossible input bounds (``check`` warns, ``simulate`` flags
fallbacks), the input's continuity (total variation, jumps, rate) and the table's flags.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

import geocbf_spec as gc
from geocbf_spec.api import simulate_spec
from geocbf_spec.build import feedforward_bound_conflicts, input_bounds
from geocbf_spec.cli import main
from geocbf_spec.errors import SpecError
from geocbf_spec.simulate import input_continuity, tracking_check

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
STALL = (
    DATA / "summary" / "so3_slew_blocked.yaml"
)  # 120 s slew whose goal is inside the Sun keep-out
WEAK = DATA / "summary" / "r3_weak_thrust.yaml"  # 2 kg in gravity, 5 N per axis
CHATTER = (
    DATA / "summary" / "drone_room_chatter.yaml"
)  # issue 15's room: walls +-5.5, +-40 N, lambda 1000


def _summary(path: Path, **kw):
    spec = gc.load_spec(path)
    r = simulate_spec(spec, **kw)
    return r, r.summary(
        jump_threshold=spec.simulation.jump_threshold, input_bounds=input_bounds(spec)
    )


# ------------------------------------------------------------------------------------- stalls
def test_stalled_slew_is_flagged_with_the_active_constraint():
    """The blocked slew is safe but does not converge: flagged as stalled against the keep-out,
    with V's final value and rate (a shorter, coarser run than the spec's 120 s: the check works
    on the recorded run)."""
    r, s = _summary(STALL, t_final=40.0, dt=0.02)
    assert s["safe"] and s["stop_reason"] == "completed"
    assert s["final_tracking_error"] > 0.5  # far from the goal
    assert np.abs(r.u[-1]).max() < 1e-2  # u ~ 0: it sits still
    assert s["converged"] is False
    stall = s["stall"]
    assert stall["kind"] == "stalled" and stall["active"] == ["sun_keep_out"]
    assert stall["V_final"] == pytest.approx(float(r.V[-1]))
    assert abs(stall["V_rate"]) < 0.01 * stall["V_final"]
    assert any(f.startswith("stalled against sun_keep_out") for f in s["flags"])
    json.dumps(s, allow_nan=False)


def test_converged_slew_is_not_flagged():
    """The same slew with the goal outside the cone converges: no stall, no flag."""
    _r, s = _summary(ROOT / "specs" / "spacecraft_sun_avoidance.yaml", kind="geometric_pd")
    assert s["converged"] is True and s["stall"] is None
    assert not [f for f in s["flags"] if "converge" in f or "stall" in f]


def _flat(V, g, t_final=10.0, n=101):
    t = np.linspace(0.0, t_final, n)
    return t, np.asarray(V, dtype=float), np.asarray(g, dtype=float).reshape(n, -1)


def test_tracking_check_cases():
    """Synthetic records: stalled, stationary with no active constraint, growing, decreasing,
    converged, and unknown for a run that stopped early."""
    n = 101
    decay = np.exp(-np.linspace(0, 10, n))
    hold = 1.0 + decay  # settles at 1 (half its largest value)
    g_to_zero = 1.0 * decay + 1e-3  # the constraint closes in
    names = ("c",)
    t, V, g = _flat(hold, g_to_zero)
    assert tracking_check(t, V, g, names)["stall"]["kind"] == "stalled"
    t, V, g = _flat(hold, np.ones(n))
    assert tracking_check(t, V, g, names)["stall"]["kind"] == "not_converged"
    t, V, g = _flat(np.linspace(1, 2, n), np.ones(n))
    assert tracking_check(t, V, g, names)["stall"]["kind"] == "diverging"
    t, V, g = _flat(np.linspace(2, 1, n), np.ones(n))
    assert tracking_check(t, V, g, names)["stall"]["kind"] == "not_converged_yet"
    t, V, g = _flat(decay, g_to_zero)
    assert tracking_check(t, V, g, names) == {"converged": True, "stall": None}
    assert tracking_check(t, V, g, names, "diverged: x")["converged"] is None
    assert tracking_check(t[:1], V[:1], g[:1], names)["converged"] is None


# ---------------------------------------------------------------------------- impossible bounds
def test_check_warns_when_feedforward_leaves_the_box(capsys):
    """2 kg in gravity needs 19.62 N upwards; the box is 5 N: check warns (exit 0), naming the
    component, where and by how much."""
    assert main(["check", str(WEAK)]) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("warning") and "u_ff" in ln]
    assert len(lines) == 1, out
    assert "u_ff[2]" in lines[0] and "[-5, 5]" in lines[0] and "t = 0" in lines[0]
    assert "19.62" in lines[0] and "14.62 outside" in lines[0]


def test_feedforward_warning_silent_with_room_and_without_bounds():
    spec = gc.load_spec(WEAK)
    ctrl = gc.compile_spec(spec)
    assert feedforward_bound_conflicts(spec, ctrl.manifold, ctrl.clf, ctrl.reference)
    wide = spec.model_copy(update={"qp": spec.qp.model_copy(update={"input_bounds": None})})
    assert feedforward_bound_conflicts(wide, ctrl.manifold, ctrl.clf, ctrl.reference) == []


@pytest.mark.parametrize("path", sorted((ROOT / "specs").glob("*.yaml")), ids=lambda p: p.stem)
def test_no_feedforward_warning_on_shipped_examples(path):
    spec = gc.load_spec(path)
    ctrl = gc.compile_spec(spec)
    assert feedforward_bound_conflicts(spec, ctrl.manifold, ctrl.clf, ctrl.reference) == []


def test_simulate_flags_mostly_fallbacks(tmp_path, capsys):
    """The mass falls through the floor; the CLF-CBF-QP runs on its fallback almost always:
    summary and table flag it."""
    out = tmp_path / "run"
    rc = main(["simulate", str(WEAK), "--out", str(out), "--t-final", "3", "--dt", "0.01"])
    assert rc == 0
    table = capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["fallback_fraction"] > 0.9 and s["fallback_steps"] == s["infeasible_steps"]
    assert any(f.startswith("mostly fallbacks") for f in s["flags"])
    assert "FLAGGED" in table and "flag      clf_cbf_qp: mostly fallbacks" in table


# ---------------------------------------------------------------------------- input continuity
def test_chattering_room_counts_its_jumps(tmp_path, capsys):
    """Issue 15's room: 708 steps where some u_j jumps by more than 10 N (487 of them u_y),
    all 'optimal'; the summary counts them and flags the run."""
    out = tmp_path / "run"
    assert main(["simulate", str(CHATTER), "--out", str(out), "--no-plots", "--quiet"]) == 0
    table = capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    d = np.load(out / "trajectory.npz")
    du = np.abs(np.diff(d["u"], axis=0))
    assert s["input_jump_threshold"] == 10.0
    assert s["input_jumps"] == int((du.max(axis=1) > 10.0).sum()) > 400
    assert int((du[:, 1] > 10.0).sum()) > 400  # u_y chatters
    assert s["status_counts"] == {"optimal": len(d["t"])}
    assert s["largest_input_jump"] == pytest.approx(du.max()) and s["largest_input_jump"] > 40
    assert s["max_input_rate"] == pytest.approx(du.max() / 1e-3, rel=1e-6)
    assert s["input_total_variation"] == pytest.approx(du.sum(axis=0).tolist())
    assert any(f.startswith("input jumps") for f in s["flags"])
    assert "jumps" in table and "FLAGGED" in table
    assert s["max_abs_u_norm"] == "inf"
    assert s["max_abs_u_per_component"] == pytest.approx(np.abs(d["u"]).max(axis=0).tolist())


def test_input_continuity_default_threshold():
    t = np.array([0.0, 0.1, 0.2, 0.3])
    u = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.05], [3.0, 0.05]])
    c = input_continuity(t, u, bounds=(np.array([-5.0, -1.0]), np.array([5.0, 1.0])))
    assert c["input_jump_threshold"] == pytest.approx(1.0)  # a tenth of the widest (10)
    assert c["input_jumps"] == 1  # only the 2.0 step exceeds 1.0
    assert c["input_total_variation"] == pytest.approx([3.0, 0.05])
    assert c["max_input_rate"] == pytest.approx(20.0)
    c = input_continuity(t, u)  # no bounds: a tenth of the run's widest range (3)
    assert c["input_jump_threshold"] == pytest.approx(0.3) and c["input_jumps"] == 2
    one = input_continuity(t[:1], u[:1], 1.0)
    assert one["input_jumps"] == 0 and one["max_input_rate"] is None


@pytest.mark.parametrize("bad", [0.0, -1.0, "1", float("nan"), float("inf"), True])
def test_jump_threshold_is_validated(bad):
    d = yaml.safe_load(CHATTER.read_text())
    d["simulation"]["jump_threshold"] = bad
    with pytest.raises(SpecError, match="jump_threshold"):
        gc.loads_spec(yaml.safe_dump(d))


@pytest.mark.parametrize("n", [0, 1])
def test_summary_of_a_run_with_0_or_1_samples_is_json_safe(n):
    """The new keys of a run that recorded 0 or 1 samples: None statistics, no flags, no NaN."""
    spec = gc.load_spec(CHATTER)
    r = simulate_spec(spec, t_final=0.01, dt=0.01)
    keys = ("t", "q", "v", "u", "V", "g", "h", "status", "delta", "tracking_error")
    keys += ("manifold_error", "solve_time", "q_ref")
    short = dataclasses.replace(r, **{k: getattr(r, k)[:n] for k in keys})
    s = short.summary(input_bounds=input_bounds(spec))
    assert s["input_jumps"] == 0 and s["max_input_rate"] is None
    assert s["input_total_variation"] is None and s["converged"] is None
    assert s["flags"] == [] and s["fallback_fraction"] == (None if n == 0 else 0.0)
    json.dumps(s, allow_nan=False)
