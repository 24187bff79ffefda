"""Step cost of product systems (issue 14): teams of k point masses, a separation for every pair.

For k = 2, 4, 8, 16, 32 (``geocbf_spec.product_examples.team_swap``: n = 3k inputs, l = k(k-1)/2
rows, input bounds), the CLF-CBF-QP step on the numpy path (products have no compiled kernel:
``ctrl.fast_reason``) against a bare ``daqp.solve`` of the very QP the step built, interleaved
state by state over states of the closed loop; plus the growth exponent of the step cost against
l (least squares on log-log). Run from the repo root::

    PYTHONPATH=. python benchmarks/bench_products.py [--reps 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import daqp
import numpy as np

from geocbf_spec.product_examples import team_swap
from geocbf_spec.simulate import simulate


def states(ctrl, q0, v0, n: int = 40) -> list:
    res = simulate(ctrl, t_final=4.0, dt=0.01, q0=q0, v0=v0, record_every=max(1, 400 // n))
    return [(float(t), q, v) for t, q, v in zip(res.t, res.q, res.v, strict=True)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    print(f"{'k':>3} {'n':>3} {'l':>4} {'step ms':>9} {'bare daqp ms':>13} {'step/bare':>9}")
    ls, meds = [], []
    for k in (2, 4, 8, 16, 32):
        ctrl, q0, v0, _, _ = team_swap(k, radius=0.5 * k)
        ws = ctrl.qp_backend.ws
        st, bt = [], []
        for t, q, v in states(ctrl, q0, v0) * args.reps:
            t0 = time.perf_counter()
            ctrl.step(t, q, v)
            t1 = time.perf_counter()
            daqp.solve(ws.P, ws.f, ws.A, ws.b, ws.b_lower, ws.sense)
            t2 = time.perf_counter()
            st.append(t1 - t0)
            bt.append(t2 - t1)
        s, b = statistics.median(st) * 1e3, statistics.median(bt) * 1e3
        l = ctrl.constraints.size
        ls.append(l)
        meds.append(s)
        print(f"{k:>3} {3 * k:>3} {l:>4} {s:>9.3f} {b:>13.4f} {s / b:>9.1f}")
    slope = np.polyfit(np.log(ls), np.log(meds), 1)[0]
    print(f"growth exponent of the step cost against l: {slope:.2f} (numpy path)")


if __name__ == "__main__":
    main()
