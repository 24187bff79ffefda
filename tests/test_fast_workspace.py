"""Issue 17: the DAQP workspace kept across solves (geocbf_spec.fast.cdaqp.CSolver).

A compiled step sets its DAQP workspaces up once, and every solve resets them to what a fresh
one holds (``cdaqp.ws_solve``). These tests check that nothing leaks between solves or between
controllers, that threads sharing a controller get what sequential steps give, that the
workspaces are freed, and that the per-call ``daqp_quadprog`` stands in when a symbol is hidden
or the check finds a mismatch.
"""

from __future__ import annotations

import gc as pygc
import threading
from pathlib import Path

import daqp
import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.fast import cdaqp
from geocbf_spec.rows import ConstraintSet

ROOT = Path(__file__).resolve().parents[1]
FIG3 = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
DRONE = ROOT / "specs" / "drone_room.yaml"


@pytest.fixture(scope="module")
def fig3():
    return gc.compile_spec(gc.load_spec(FIG3))


@pytest.fixture(scope="module")
def drone():
    return gc.compile_spec(gc.load_spec(DRONE))


def _four_cones(base: ConstraintSet) -> ConstraintSet:
    ang = np.array([0.0, np.pi])
    c = np.stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), np.full(2, 0.75)], axis=-1)
    c /= np.linalg.norm(c, axis=-1, keepdims=True)
    return ConstraintSet(
        (*base.names, "keep_out_0", "keep_out_1"),
        np.concatenate([base.centers, c]),
        np.concatenate([base.b, np.full(2, 1 - np.cos(np.radians(10)))]),
        np.concatenate([base.sign, -np.ones(2)]),
        np.concatenate([base.gamma, np.full(2, 3.0)]),
        np.concatenate([base.mu, np.full(2, 10.0)]),
    )


def _controller(base, fallback="zero"):
    """Fig. 3 with four cones and a box of 40: about half of random states are infeasible."""
    return gc.Controller(
        base.manifold,
        _four_cones(base.constraints),
        base.clf,
        base.reference,
        kind="clf_cbf_qp",
        H=base.H,
        lam=base.lam,
        bounds=(np.full(3, -40.0), np.full(3, 40.0)),
        fallback=fallback,
    )


def _states(man, n, seed, box=None):
    rng = np.random.default_rng(seed)
    Q = man.random_point(rng, n) if box is None else man.random_point(rng, n, box=box)
    V = man.random_tangent(rng, Q, 4.0)
    t = rng.uniform(0.0, 5.0, n)
    return [(float(t[i]), Q[i], V[i]) for i in range(n)]


def _kept(ctrl) -> bool:
    fs = ctrl._fast
    return fs.c_path and fs._cq.work is not None and fs._cl.work is not None


def _no_workspace(make, monkeypatch):
    """``make()`` with the workspace symbols hidden: a daqp_quadprog per solve."""
    with monkeypatch.context() as m:
        m.setattr(cdaqp, "WS_SYMBOLS", (*cdaqp.WS_SYMBOLS, "no_such_symbol"))
        ctrl = make()
    assert ctrl._fast.c_path and ctrl._fast._cq.work is None
    return ctrl


def _identical(a, b):
    """Bit for bit: a kept workspace must give what a fresh one gives, not just close."""
    assert a.status == b.status
    assert np.array_equal(a.u, b.u), (a.u, b.u)
    assert np.array_equal(a.v, b.v)
    assert a.delta == b.delta or (np.isnan(a.delta) and np.isnan(b.delta))
    assert a.feasible == b.feasible
    assert np.array_equal(a.active, b.active)


def test_the_pinned_daqp_keeps_a_workspace(fig3):
    assert cdaqp.WS_NOTE[0] == ""
    assert "C solver" in cdaqp.status_line() and "per solve" not in cdaqp.status_line()
    assert _kept(_controller(fig3))


def test_interleaved_controllers_and_states_equal_fresh_solves(fig3, drone, monkeypatch):
    """Two controllers of one spec (both fallbacks) and a drone, stepped in turn through
    feasible and infeasible states: every answer equals, bit for bit, the one of a controller
    without a kept workspace (daqp_quadprog's fresh workspace per solve), and of a controller
    built afresh for that state."""
    a, b = _controller(fig3, "zero"), _controller(fig3, "least_violation")
    a0 = _no_workspace(lambda: _controller(fig3, "zero"), monkeypatch)
    b0 = _no_workspace(lambda: _controller(fig3, "least_violation"), monkeypatch)
    d, d0 = drone.replace(), _no_workspace(lambda: drone.replace(), monkeypatch)
    assert _kept(a) and _kept(b) and _kept(d)
    s_states = _states(fig3.manifold, 240, seed=3)
    box = (np.array([-5.0, -4.0, 0.0]), np.array([5.0, 4.0, 4.0]))
    d_states = _states(drone.manifold, 240, seed=4, box=box)
    statuses = set()
    for k, (x, y) in enumerate(zip(s_states, d_states, strict=True)):
        ra, rb, rd = a.step(*x), b.step(*x), d.step(*y)
        _identical(ra, a0.step(*x))
        _identical(rb, b0.step(*x))
        _identical(rd, d0.step(*y))
        statuses |= {ra.status, rb.status, rd.status}
        if k % 60 == 0:  # a new controller: a workspace that never solved anything before
            _identical(ra, _controller(fig3, "zero").step(*x))
    assert {"optimal", "infeasible_fallback"} <= statuses, statuses


def _random_qp(rng, M, kind):
    """A QP of the step's form (4 variables, one-sided rows), an infeasible one, or an LP."""
    H = np.diag([rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0), 1000.0])
    f = rng.normal(size=4) * 0.3
    A = rng.normal(size=(M, 4))
    b = rng.normal(size=M) + (0.5 if kind == "qp" else -1.5)
    if kind == "lp":
        H, f = np.zeros((4, 4)), np.array([0.0, 0.0, 0.0, 1.0])
    if rng.uniform() < 0.1:
        A[0] = 0.0  # a zero row
    return H, f, A, b


def test_a_kept_workspace_answers_as_the_wrapper_on_random_qps():
    """3000 random QPs, infeasible ones and LPs in turn on one kept workspace per size: exit
    flag, iterations, x and multipliers are daqp.solve's, bit for bit."""
    fns, note = cdaqp.state()
    assert fns is not None, note
    settings = cdaqp.make_settings(fns, 1e-9, 1000)
    rng = np.random.default_rng(11)
    flags = set()
    for M in (3, 7, 17):
        arrays = (
            np.zeros((4, 4)),
            np.zeros(4),
            np.zeros((M, 4)),
            np.zeros(M),
            np.full(M, -1e30),
            np.zeros(M, dtype=np.int32),
        )
        cs = cdaqp.CSolver(
            fns["daqp_quadprog"], settings, arrays, np.zeros(4), np.zeros(M), workspace=fns
        )
        assert cs.work is not None
        for k in range(1000):
            H, f, A, b = _random_qp(rng, M, ("qp", "infeasible", "qp", "lp")[k % 4])
            for dst, src in zip(arrays, (H, f, A, b), strict=False):
                dst[...] = src
            flag, iters = cs.solve()
            wx, _, wflag, info = daqp.solve(
                H, f, A, b, np.full(M, -1e30), np.zeros(M, dtype=np.int32),
                primal_tol=1e-9, iter_limit=1000,
            )  # fmt: skip
            assert (flag, iters) == (wflag, info["iterations"]), (M, k)
            if flag == 1:
                assert np.array_equal(cs.x, wx) and np.array_equal(cs.lam, info["lam"]), (M, k)
            flags.add(flag)
        cs.close()
        assert cs.work is not None and cs.waddr[cdaqp.A_WORK] == 0
    assert {1, -1} <= flags, flags


def test_threads_sharing_a_controller_get_the_sequential_answers(fig3):
    """One thread per controller is not required: the compiled step holds the GIL from its
    start to its end, so steps of several threads on one controller are serialised, and each
    thread gets exactly what a sequential step gives (its own result buffer)."""
    ctrl = _controller(fig3)
    states = _states(fig3.manifold, 200, seed=9)
    want = [ctrl.step(*x) for x in states]
    got: dict[int, list] = {}

    def run(j):
        order = states[j::2] if j < 2 else states[::-1]
        got[j] = [ctrl.step(*x) for x in order * 3]

    threads = [threading.Thread(target=run, args=(j,)) for j in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for j in range(3):
        order = (want[j::2] if j < 2 else want[::-1]) * 3
        for r, w in zip(got[j], order, strict=True):
            _identical(r, w)


def _rss_kib() -> int:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    import resource

    return pages * resource.getpagesize() // 1024


def test_workspaces_are_freed(fig3):
    """Controllers built and dropped: their workspaces are freed (the count of live ones goes
    back), and 20000 solvers set up and collected do not grow the process (each leaked
    workspace would hold about 1.5 KiB of daqp's allocations: 30 MiB)."""
    pygc.collect()
    base = cdaqp.LIVE_WORKSPACES[0]
    ctrls = [_controller(fig3) for _ in range(5)]
    assert cdaqp.LIVE_WORKSPACES[0] == base + 10  # a QP and an LP workspace each
    for c in ctrls:
        c.step(*_states(fig3.manifold, 1, seed=1)[0])
    del ctrls, c
    pygc.collect()
    assert cdaqp.LIVE_WORKSPACES[0] == base
    fns, _ = cdaqp.state()
    assert fns is not None
    settings = cdaqp.make_settings(fns, 1e-9, 1000)
    M = 17
    rng = np.random.default_rng(0)
    H, f, A, b = _random_qp(rng, M, "qp")
    arrays = (H, f, A, b, np.full(M, -1e30), np.zeros(M, dtype=np.int32))
    x, lam = np.zeros(4), np.zeros(M)

    def churn(n):
        for _ in range(n):
            cs = cdaqp.CSolver(fns["daqp_quadprog"], settings, arrays, x, lam, workspace=fns)
            assert cs.work is not None
            cs.solve()
            del cs

    churn(2000)  # the allocator's steady state
    before = _rss_kib()
    churn(20000)
    pygc.collect()
    assert cdaqp.LIVE_WORKSPACES[0] == base
    assert _rss_kib() - before < 8 * 1024


def test_a_hidden_workspace_symbol_keeps_the_c_path_with_a_quadprog_per_solve(fig3, monkeypatch):
    """Without one of the workspace symbols, the C path stays on and solves with a fresh
    workspace per call (today's daqp_quadprog); the note says so; the answers are the same."""
    real = cdaqp._symbols

    def hiding():
        fns = real()
        del fns["daqp_update_ldp"]
        return fns

    monkeypatch.setattr(cdaqp, "WS_NOTE", [""])
    fns, note = cdaqp.check(symbols=hiding)
    assert fns is not None and note == ""
    assert "daqp_update_ldp" in cdaqp.WS_NOTE[0]
    assert not any(k in fns for k in cdaqp.WS_SYMBOLS)
    monkeypatch.setattr(cdaqp, "_STATE", [(fns, "")])
    assert "a daqp_quadprog per solve" in cdaqp.status_line()
    assert "daqp_update_ldp" in cdaqp.status_line()
    ctrl = _controller(fig3)
    assert ctrl._fast.c_path and ctrl._fast._cq.work is None
    monkeypatch.undo()
    kept = _controller(fig3)
    assert _kept(kept)
    for x in _states(fig3.manifold, 100, seed=5):
        _identical(ctrl.step(*x), kept.step(*x))


def test_a_mismatch_on_a_kept_workspace_turns_it_off(monkeypatch):
    """If a kept workspace answers otherwise than the wrapper (here: faked), the check keeps
    the C path with a daqp_quadprog per solve, and says why."""
    real = cdaqp._agrees

    def wrong_on_reuse(fns, settings, qp, cs):
        why = real(fns, settings, qp, cs)
        if cs is not None:  # a solve on a kept workspace
            return why or "exit flag 1, 3 iterations, the wrapper 1, 4 (faked)"
        return why

    monkeypatch.setattr(cdaqp, "_agrees", wrong_on_reuse)
    monkeypatch.setattr(cdaqp, "WS_NOTE", [""])
    fns, note = cdaqp.check()
    assert fns is not None and note == ""
    assert "kept workspace" in cdaqp.WS_NOTE[0] and "faked" in cdaqp.WS_NOTE[0]
    assert not any(k in fns for k in cdaqp.WS_SYMBOLS)
