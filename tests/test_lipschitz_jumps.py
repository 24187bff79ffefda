"""The controller's continuity as it runs (issue 15 item 5, verify half).

* the drone in a room (walls at +-5.5 m, thrust bounds +-40 N, clf_cbf_qp at lambda 1000,
  ``tests/data/chatter/drone_room_chatter.yaml``) chatters: verify's lipschitz check is
  flagged, with the states where u jumps and the active sets either side; the sampled pairs
  alone (closed loops off) PASS it, as in the issue;
* the paper's Fig. 3 stays PASS with the loops on;
* the switches include the input-bound rows (by kind), the reversal count tells chatter from a
  smooth ramp on a synthetic trajectory, the loops are deterministic and their count a setting.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.errors import UsageError
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.core import _loop_stats, _switch_kind

ROOT = Path(__file__).resolve().parents[1]
CHATTER = ROOT / "tests" / "data" / "chatter" / "drone_room_chatter.yaml"
FIG3 = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
SMALL = dict(probes=32, margin_pairs=50, on_d_samples=100, falsify_evaluations=0)


@pytest.fixture(scope="module")
def chatter_report():
    return verify_spec(gc.load_spec(str(CHATTER)), samples=3000, seed=0, **SMALL).data


def test_chattering_drone_is_flagged_with_the_switch_states(chatter_report):
    lip = chatter_report["lipschitz"]
    assert lip["status"] == "INCONCLUSIVE" and lip["flagged"] == ["chatter"]
    assert "chatter" in lip["summary"] and chatter_report["verdict"] != "pass"
    loops = lip["closed_loops"]
    assert loops["jump_threshold"] == pytest.approx(8.0)  # 10 % of the 80 N box side
    first = loops["loops"][0]
    assert first["start"] == "spec's initial state" and first["chatter"]
    assert first["reversals"] >= 5 and first["jumps"] >= first["reversals"]
    assert first["max_jump"] == pytest.approx(80.0, rel=1e-6)  # bang-bang between the bounds
    assert set(first["statuses"]) == {"optimal"}  # every solve "optimal", as in the issue
    assert first["switch_kinds"]["bound"] + first["switch_kinds"]["bound_cbf"] > 0
    assert loops["max_ratio"] > 100 * max(p["max_ratio"] for p in lip["per_rho"])
    ss = first["switch_states"]
    assert ss and ss[0]["du"] == pytest.approx(first["max_jump"])
    assert ss[0]["active_before"] != ss[0]["active_after"]
    assert any(r.startswith("u[") for r in ss[0]["active_before"] + ss[0]["active_after"])


def test_sampled_pairs_alone_pass_the_chattering_drone():
    """What the issue saw: without the closed loops the audit says PASS (switches at pairs are
    rare there) -- the loops are what catches it."""
    rep = verify_spec(
        gc.load_spec(str(CHATTER)), samples=3000, seed=0, closed_loops=0, **SMALL
    ).data
    lip = rep["lipschitz"]
    assert lip["status"] == "PASS" and "flagged" not in lip
    assert lip["closed_loops"]["loops"] == []


def test_smooth_fig3_stays_pass_with_the_loops():
    rep = verify_spec(gc.load_spec(str(FIG3)), samples=3000, seed=0, **SMALL).data
    lip = rep["lipschitz"]
    assert lip["status"] == "PASS", lip["summary"]
    loops = lip["closed_loops"]["loops"]
    assert len(loops) == 3 and not any(lp["chatter"] for lp in loops)
    assert all(lp["reversals"] == 0 for lp in loops)
    assert sum(lip["switch_kinds"].values()) == lip["active_set_switches"]


def test_loops_are_deterministic_and_a_setting(chatter_report):
    again = verify_spec(gc.load_spec(str(CHATTER)), samples=3000, seed=0, **SMALL).data
    assert again["lipschitz"]["closed_loops"] == chatter_report["lipschitz"]["closed_loops"]
    assert chatter_report["settings"]["closed_loops"] == 3
    for bad in (-1, 65, 1.0):
        with pytest.raises(UsageError, match="closed_loops"):
            verify_spec(gc.load_spec(str(FIG3)), samples=100, closed_loops=bad)


def test_switch_kinds():
    f, t = np.array([False, False]), np.array([True, False])
    assert _switch_kind(f, f, [1, 0], [1, 0]) is None
    assert _switch_kind(f, t, [1, 0], [1, 0]) == "bound"
    assert _switch_kind(f, f, [1, 0], [0, 1]) == "cbf"
    assert _switch_kind(t, f, [0, 0], [1, 0]) == "bound_cbf"


@pytest.mark.parametrize("kind", ["chatter", "ramp"])
def test_reversals_tell_chatter_from_a_ramp(kind):
    """A synthetic trajectory of the drone: u alternating +-40 N (chatter) against u ramping
    over the same range (a smooth law with big steps, no reversals)."""
    spec = gc.load_spec(str(CHATTER))
    ctx = VerifyContext(spec, 0)
    ctrl = gc.compile_spec(spec)
    n = 40
    t = np.arange(n) * 1e-3
    q = np.stack([np.linspace(0.0, 0.04, n), np.zeros(n), np.full(n, 1.5)], axis=1)
    v = np.tile([1.0, 0.0, 0.0], (n, 1))
    if kind == "chatter":
        uy = np.where(np.arange(n) % 2 == 0, 40.0, -40.0)
    else:
        uy = np.arange(n) * 9.0 - 40.0
    u = np.stack([np.zeros(n), uy, np.full(n, 9.81)], axis=1)
    run = SimpleNamespace(t=t, q=q, v=v, u=u, status=np.array(["optimal"] * n))
    out = _loop_stats(ctx, ctrl, run, "synthetic", 8.0, 3)
    assert out["jumps"] == n - 1  # every step moves u by more than 8 N in both cases
    if kind == "chatter":
        assert out["reversals"] == n - 2 and out["max_jump"] == pytest.approx(80.0)
    else:
        assert out["reversals"] == 0
    assert len(out["switch_states"]) == 3
