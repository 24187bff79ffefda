"""Throughput and convergence of ``verify --certify`` (issue 15 item 1): cells per second per
process and the undecided volume against the cell budget.

Reproduce (from the repository root)::

    python benchmarks/bench_certify.py [--max 100000] [--workers 2] [--quick]

For the two paper specs (R3: one 6-D box chart; S2: six 4-D cube-face charts):

* ``cells/s/proc``: cells decided per second of CPU time of one process (``workers = 1``; CPU
  time, so that other jobs on a shared machine do not change the figure), and the wall-clock
  rate;
* for budgets ``B = max / 100, max / 10, max``: status, wall time, the undecided and certified
  shares of the chart volume, the undecided volume relative to the smallest budget's (``rel``)
  and the budget estimate of an INCONCLUSIVE certificate. With ``--workers K`` the budgets run
  on ``K`` processes (the certificate is the same for any ``K``).

``--quick``: ``--max 20000``. No timing is asserted in the tests.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from geocbf_spec.spec import load_spec
from geocbf_spec.verify import certify as C
from geocbf_spec.verify.context import VerifyContext

SPECS = Path(__file__).resolve().parents[1] / "specs"


def _run(ctx: VerifyContext, budget: int, workers: int) -> dict[str, Any]:
    t, c = time.perf_counter(), time.process_time()
    res = C.certify(ctx, budget, workers=workers)
    dt, dc = time.perf_counter() - t, time.process_time() - c
    d = res.data
    n = d["cells_evaluated"]
    return {"status": res.status, "s": dt, "rate": n / dt, "cpu_rate": n / max(dc, 1e-9),
            "und": d["volumes"]["undecided"] / d["chart_volume"],
            "cert": d["volumes"]["certified"] / d["chart_volume"],
            "est": d.get("budget_estimate"), "depth": d["max_depth"]}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max", type=int, default=100_000, help="largest cell budget")
    ap.add_argument("--workers", type=int, default=1, help="processes for the budget runs")
    ap.add_argument("--quick", action="store_true", help="--max 20000")
    args = ap.parse_args()
    top = 20_000 if args.quick else args.max
    for name in ("paper_fig2_point_mass.yaml", "paper_fig3_spherical_pendulum.yaml"):
        ctx = VerifyContext(load_spec(SPECS / name), 0)
        probe = _run(ctx, max(1000, top // 10), 1)
        print(f"{name}: {probe['cpu_rate']:.4g} cells/s/proc (CPU time), "
              f"{probe['rate']:.4g} cells/s wall, one process")  # fmt: skip
        print("   budget   status         s  depth  undecided  certified      rel  estimate")
        base = None
        for b in (max(100, top // 100), max(1000, top // 10), top):
            r = _run(ctx, b, args.workers)
            base = r["und"] if base is None else base
            rel = r["und"] / base if base else 0.0
            print(f"{b:9d} {r['status']:>8} {r['s']:9.3g} {r['depth']:6d} {r['und']:10.4g} "
                  f"{r['cert']:10.4g} {rel:8.3g}  {r['est']}")  # fmt: skip


if __name__ == "__main__":
    main()
