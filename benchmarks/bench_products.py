"""Latency and scale of product systems (issue 14): the compiled step against a bare DAQP solve.

Run from the repo root::

    PYTHONPATH=. .venv/bin/python benchmarks/bench_products.py            # ~3 min
    PYTHONPATH=. .venv/bin/python benchmarks/bench_products.py --quick    # ~1 min

Table 1, ``specs/products/team_swap_8.yaml`` (8 R3 bodies, n = 24 inputs, l = 28 separation
rows), with its input box and without input bounds, on the same states of its own closed loop:

* ``step``: the full ``ctrl.step(t, q, v)``, the compiled product step's one call
  (:mod:`geocbf_spec.fast.product`: state check, references, rows, QP scaling, DAQP's C solve,
  acceptance check, result);
* ``bare``: one ``daqp.solve`` of the canonical arrays that very step built (the baseline),
  with the backend's own settings;
* ``numpy``: the same controller with ``compiled=False`` (the numpy path, the oracle);
* ``C solve``: DAQP's C solve alone of the QP that very step built, on the step's kept
  workspace, from compiled code (the floor: what the step's own solve costs);

``step`` and ``bare`` interleaved state by state, in alternating order; ``numpy`` in a pass of
its own (see :func:`timings`). Medians and p90 in microseconds, and the ratios (issue 17's
target: step < 1x bare), also per status of the step: an infeasible step solves the
least-violation LP too (two solves where the bare call does one).

Table 2: teams of k = 2, 4, 8, 16, 32 point masses (``product_examples.team_swap``, all pairs:
n = 3k, l = k(k-1)/2), the same three timings, and the growth exponent of each cost against l
(least squares on log-log); ``optimal%`` is the share of optimal steps, ``opt s/b`` the ratio
on those alone.

Table 3: ``verify`` throughput on ``specs/products/se3_docking.yaml`` (SE3, a 12-dimensional
TM): :func:`geocbf_spec.verify.product.verify_product_spec` (sampling on the product, the exact
box margin of the hard rows at every state of the safe set), states drawn per second and states
of the safe set checked per second.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import daqp
import numpy as np
from numba import njit

from geocbf_spec.api import load_any_spec
from geocbf_spec.fast import cdaqp
from geocbf_spec.fast.cdaqp import status_line
from geocbf_spec.fast.product import I_CADDR
from geocbf_spec.product_examples import team_swap
from geocbf_spec.products import build_product
from geocbf_spec.simulate import simulate
from geocbf_spec.verify.product import verify_product_spec

ROOT = Path(__file__).resolve().parents[1]


@njit(cache=False)
def _c_solves(addr: Any, reps: int) -> None:
    for _ in range(reps):
        cdaqp.ws_solve(addr)


def c_solve_times(ctrl: Any, states: list, reps: int) -> np.ndarray:
    """DAQP's C solve alone of each state's QP (the one its step built and copied for the
    solver, without input bounds: with them the step solves the simple-bounds form), on the
    step's kept workspace: the fastest of ``reps`` compiled loops of 10 solves, per solve."""
    fs = ctrl._fast
    addr = fs._ii_nocheck[I_CADDR : I_CADDR + cdaqp.ADDR_SIZE].copy()
    out = np.zeros(len(states))
    for i, (t, q, v) in enumerate(states):
        ctrl.step(t, q, v)
        _c_solves(addr, 1)
        best = np.inf
        for _ in range(reps):
            t0 = time.perf_counter()
            _c_solves(addr, 10)
            best = min(best, (time.perf_counter() - t0) / 10)
        out[i] = best
    return out


def closed_loop_states(ctrl: Any, q0: Any, v0: Any, n: int) -> list[tuple[float, Any, Any]]:
    """``n`` states of a 4 s closed loop (realistic active sets)."""
    res = simulate(ctrl, t_final=4.0, dt=0.01, q0=q0, v0=v0)
    idx = np.linspace(0, len(res.t) - 1, n).astype(int)
    return [(float(res.t[i]), res.q[i], res.v[i]) for i in idx]


def timings(ctrl: Any, states: list, reps: int) -> dict[str, Any]:
    """Interleaved, state by state: the compiled step and a bare daqp.solve of the QP it built
    (in alternating order: each runs first in every other repetition, so neither always finds
    the other's DAQP code and data in the caches); the numpy step in a pass of its own (its
    ~1 ms of Python between the two evicts the caches the compiled step then refills: measured
    on a 2-body team, 18 us a step after a numpy step against 10 us without). Each state's
    figure is its fastest of ``reps`` (on a loaded machine a step of a millisecond is often
    preempted for ~10 ms: the minimum over repetitions drops those)."""
    slow = ctrl.replace(compiled=False)
    backend = ctrl.qp_backend
    ws = backend.ws
    tol, limit = backend.primal_tol, backend.iter_limit  # the backend's own daqp settings
    raw = np.zeros((3, reps, len(states)))
    status = [""] * len(states)
    perf = time.perf_counter
    for r in range(2 * reps):
        for i, (t, q, v) in enumerate(states):
            if r % 2:  # the QP of this state first, then the bare solve before the step
                ctrl.step(t, q, v)
                args = (ws.P.copy(), ws.f.copy(), ws.A.copy(), ws.b.copy())
                t0 = perf()
                daqp.solve(*args, ws.b_lower, ws.sense, primal_tol=tol, iter_limit=limit)
                t1 = perf()
                res = ctrl.step(t, q, v)
                t2 = perf()
                dt_step, dt_bare = t2 - t1, t1 - t0
            else:
                t0 = perf()
                res = ctrl.step(t, q, v)
                t1 = perf()
                daqp.solve(
                    ws.P, ws.f, ws.A, ws.b, ws.b_lower, ws.sense, primal_tol=tol, iter_limit=limit
                )
                t2 = perf()
                dt_step, dt_bare = t1 - t0, t2 - t1
            k = r // 2
            raw[0, k, i] = dt_step if r % 2 == 0 else min(raw[0, k, i], dt_step)
            raw[1, k, i] = dt_bare if r % 2 == 0 else min(raw[1, k, i], dt_bare)
            status[i] = res.status
    for r in range(reps):
        for i, (t, q, v) in enumerate(states):
            t0 = perf()
            slow.step(t, q, v)
            raw[2, r, i] = perf() - t0
    best = raw.min(axis=1)
    out: dict[str, Any] = {"step": best[0], "bare": best[1], "numpy": best[2]}
    for st in sorted(set(status)):  # the step's cost by its status
        sel = np.array([x == st for x in status])
        out[st] = best[0][sel]
        out["bare " + st] = best[1][sel]
    return out


def med(x: Any) -> float:
    return float(np.median(x)) * 1e6


def p90(x: Any) -> float:
    return float(np.percentile(x, 90)) * 1e6


def table1(n_states: int, reps: int) -> None:
    spec = load_any_spec(ROOT / "specs" / "products" / "team_swap_8.yaml")
    ctrl, q0, v0 = build_product(spec)
    assert ctrl.fast_reason is None, ctrl.fast_reason
    states = closed_loop_states(ctrl, q0, v0, n_states)
    print(f"team_swap_8 (n = {ctrl.manifold.input_dim}, l = {ctrl.constraints.size}), "
          f"{len(states)} states of its closed loop, the fastest of {reps} steps of each, "
          "step and bare interleaved")  # fmt: skip
    for label, c in (
        ("with its input box", ctrl),
        ("without input bounds", ctrl.replace(bounds=None)),
    ):
        tm = timings(c, states, reps)
        keys = ["step", "bare", "numpy"]
        if c.bounds is None:  # (with bounds the step's first solve is another form)
            tm["C solve"] = c_solve_times(c, states, reps)
            keys.append("C solve")
        print(f"  {label}:")
        print(f"    {'':8} {'median us':>10} {'p90 us':>9}")
        for k in keys:
            print(f"    {k:8} {med(tm[k]):>10.1f} {p90(tm[k]):>9.1f}")
        s, b, n = med(tm["step"]), med(tm["bare"]), med(tm["numpy"])
        print(f"    step/bare {s / b:.2f} (target < 1)   numpy/bare {n / b:.1f}   "
              f"numpy/step {n / s:.1f}")  # fmt: skip
        if "C solve" in tm:
            f = med(tm["C solve"])
            print(f"    C solve/bare {f / b:.2f}: outside DAQP's solve, the step {s - f:.1f} us, "
                  f"the bare call {b - f:.1f} us")  # fmt: skip
        for k in sorted(x for x in tm if x not in ("step", "bare", "numpy") and " " not in x):
            ratio = med(tm[k]) / med(tm["bare " + k])
            print(f"    {k}: {len(tm[k])} steps, median {med(tm[k]):.1f} us, step/bare {ratio:.2f}")


def table2(n_states: int, reps: int) -> None:
    print("\nteams of k point masses, a separation for every pair (medians, us)")
    print(f"{'k':>3} {'n':>3} {'l':>4} {'step':>9} {'bare':>9} {'numpy':>10} {'step/bare':>9} "
          f"{'numpy/bare':>10} {'optimal%':>8} {'opt s/b':>9}")  # fmt: skip
    ls, rows = [], []
    for k in (2, 4, 8, 16, 32):
        ctrl, q0, v0, _, _ = team_swap(k, radius=0.5 * k)
        assert ctrl.fast_reason is None, ctrl.fast_reason
        tm = timings(ctrl, closed_loop_states(ctrl, q0, v0, n_states), reps)
        s, b, n = med(tm["step"]), med(tm["bare"]), med(tm["numpy"])
        l = ctrl.constraints.size
        ls.append(l)
        rows.append((s, b, n))
        share = len(tm.get("optimal", [])) / len(tm["step"])
        opt = med(tm["optimal"]) / med(tm["bare optimal"]) if "optimal" in tm else float("nan")
        print(f"{k:>3} {3 * k:>3} {l:>4} {s:>9.1f} {b:>9.1f} {n:>10.1f} {s / b:>9.2f} "
              f"{n / b:>10.1f} {100 * share:>8.0f} {opt:>9.2f}")  # fmt: skip
    x = np.log(ls)
    for j, name in enumerate(("compiled step", "bare daqp.solve", "numpy step")):
        slope = np.polyfit(x, np.log([r[j] for r in rows]), 1)[0]
        slope_big = np.polyfit(x[2:], np.log([r[j] for r in rows][2:]), 1)[0]
        print(f"growth exponent against l, {name}: {slope:.2f} (k = 2..32), "
              f"{slope_big:.2f} (k = 8..32)")  # fmt: skip


def table3(samples: int) -> None:
    spec = load_any_spec(ROOT / "specs" / "products" / "se3_docking.yaml")
    verify_product_spec(spec, samples=200, seed=1)  # warm-up
    t0 = time.perf_counter()
    rep = verify_product_spec(spec, samples=samples, seed=1)
    wall = time.perf_counter() - t0
    f = rep["feasibility"]
    print(f"\nverify on se3_docking (SE3, 12-dimensional TM): {f['drawn']} drawn, "
          f"{f['samples']} in the safe set, {wall:.2f} s: {f['drawn'] / wall:.3g} drawn states/s, "
          f"{f['samples'] / wall:.3g} checked states/s; verdict {rep['verdict']}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer states and repetitions")
    args = ap.parse_args()
    n_states, reps, samples = (40, 3, 20000) if args.quick else (100, 5, 100000)
    print(status_line())
    table1(n_states, reps)
    table2(n_states, reps)
    table3(samples)


if __name__ == "__main__":
    main()
