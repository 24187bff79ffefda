"""Throughput and convergence of ``verify --certify`` (issue 15 item 1): cells per second per
process and the undecided volume against the cell budget.

Reproduce (one core, from the repository root)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_certify.py [--max 100000]

For the two paper specs (R3: one 6-D box chart; S2: six 4-D cube-face charts), measured in the
same run:

* ``cells/s``: cells decided per second with the mean-value form (interval duals through the
  production rows, intersected with the natural extension; the default) and with the natural
  interval extension alone; ``ratio`` = natural / mean-value throughput;
* for budgets ``B = max / 100, max / 10, max``: the undecided share of the chart volume, the
  certified share, and the undecided volume relative to the smallest budget's (``rel``).

No timing is asserted in the tests.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from geocbf_spec.spec import load_spec
from geocbf_spec.verify import certify as C
from geocbf_spec.verify import interval as I
from geocbf_spec.verify.context import VerifyContext

SPECS = Path(__file__).resolve().parents[1] / "specs"


def _run(ctx: VerifyContext, budget: int, natural: bool) -> dict:
    saved = C.mean_value
    if natural:  # the mean-value bound switched off: only the natural extension decides
        C.mean_value = lambda c, g, lo, hi: I.Interval(  # type: ignore[assignment]
            np.full(c.shape, -np.inf), np.full(c.shape, np.inf)
        )
    try:
        t = time.perf_counter()
        res = C.certify(ctx, budget)
        dt = time.perf_counter() - t
    finally:
        C.mean_value = saved
    d = res.data
    return {"status": res.status, "s": dt, "rate": d["cells_evaluated"] / dt,
            "und": d["volumes"]["undecided"] / d["chart_volume"],
            "cert": d["volumes"]["certified"] / d["chart_volume"],
            "est": d.get("budget_estimate")}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max", type=int, default=100_000, help="largest cell budget")
    args = ap.parse_args()
    for name in ("paper_fig2_point_mass.yaml", "paper_fig3_spherical_pendulum.yaml"):
        ctx = VerifyContext(load_spec(SPECS / name), 0)
        probe = max(1000, args.max // 10)
        mv = _run(ctx, probe, natural=False)
        nat = _run(ctx, probe, natural=True)
        print(f"{name}: {probe} cells: mean-value {mv['rate']:.4g} cells/s, natural "
              f"{nat['rate']:.4g} cells/s, ratio {nat['rate'] / mv['rate']:.3g}; undecided "
              f"share {mv['und']:.4g} vs {nat['und']:.4g}")  # fmt: skip
        print("   budget   status         s  undecided  certified      rel  estimate")
        base = None
        for b in (max(100, args.max // 100), max(1000, args.max // 10), args.max):
            r = _run(ctx, b, natural=False)
            base = r["und"] if base is None else base
            print(f"{b:9d} {r['status']:>8} {r['s']:9.3g} {r['und']:10.4g} {r['cert']:10.4g} "
                  f"{r['und'] / base:8.3g}  {r['est']}")  # fmt: skip


if __name__ == "__main__":
    main()
