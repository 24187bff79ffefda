"""Throughput of the exact verify margin (issue 12 item 4): states per second against HiGHS.

Reproduce (one core, from the repository root)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_margin.py

For every input dimension ``n`` in {3, 6, 24} and constraint count ``l`` in {1, 4, 20, 100}, on
random unit rows ``a_i`` and offsets ``b_i ~ N(0.5, 1)`` (mixed signs of the margin) in the box
``[-2, 2]^n``, measured in the same run:

* ``margin/s``: :func:`box_margin` over ``S`` states (the path it takes: ``enum`` = the closed-form
  3-D enumeration, ``simplex`` = the batched certified simplex), best of ``--repeat``;
* ``highs/s``: one HiGHS ``linprog`` per state (:func:`margin_linprog`) on up to 200 states;
  ``ratio`` = margin/s / highs/s;
* ``pivots``: lock-step simplex pivots per block, ``fallback``: states re-solved by HiGHS, and
  ``err``: ``max |m - m_HiGHS|`` on the HiGHS states (exactness check);
* for ``n = 3``, ``l = 4`` the enumeration is also timed (``enum`` row) for the crossover.

Then (or alone, ``--quick``: ``n`` in {3, 24}, ``l`` in {3, 10, 20, 100}) the compiled margin
of the verify chunk (``compiled/s``: :func:`compiled_box_margin`, the same closed form or
simplex one state at a time in numba) against the numpy path (``numpy/s``), alternated in the
same run, with their largest differences of margins and multipliers and the load average.

No timing is asserted in the tests.

Measured 2026-12-18 01:29 UTC, ``--quick`` (load average 4.8 on 2 cores)::

      n    l path          S    numpy/s  compiled/s      x  max|dm| max|dlam|
      3    3 simplex    5000  3.812e+05   1.339e+06   3.51  4.4e-16   0.0e+00
      3   10 simplex    5000  1.601e+05   7.493e+05   4.68  8.9e-16   1.1e-16
      3   20 simplex    3086  9.873e+04    4.63e+05   4.69  6.7e-16   1.7e-16
      3  100 simplex     300  2.662e+04   1.275e+05   4.79  1.1e-15   1.1e-16
     24    3 simplex     300  2.279e+04   2.205e+05   9.68  2.7e-15   0.0e+00
     24   10 simplex     300   1.08e+04   8.554e+04   7.92  1.3e-15   1.1e-16
     24   20 simplex     300       6025   4.634e+04   7.69  8.9e-16   1.1e-16
     24  100 simplex     300       1586        9797   6.18  4.4e-16   8.3e-17

Measured 2026-12-17 on the shared 2-core development box (other jobs running, so +-30%)::

      n    l path          S   margin/s   highs/s   ratio  pivots fallback      err
      3    1 enum      20000  1.651e+07     428.8 3.85e+04     0.0        0  0.0e+00
      3    4 simplex   20000  3.179e+05     699.5     454     8.0        0  1.4e-15
      3    4 enum      20000  1.755e+05     699.5     251     0.0        0  7.8e-16
      3   20 simplex   12345  1.043e+05     693.9     150    10.8        0  1.1e-14
      3  100 simplex     718  2.702e+04     581.1    46.5    11.8        0  1.0e-14
      6    1 simplex   20000  9.883e+05     730.4 1.35e+03     1.0        0  0.0e+00
      6    4 simplex   20000  1.873e+05     720.2     260    11.2        0  1.8e-15
      6   20 simplex    5611  5.099e+04     653.2    78.1    17.4        0  1.5e-14
      6  100 simplex     500  1.295e+04     550.2    23.5    21.5        0  1.4e-14
     24    1 simplex    1183  2.223e+05     747.9     297     1.0        0  3.6e-15
     24    4 simplex    1000  2.259e+04     660.9    34.2    25.5        0  2.7e-15
     24   20 simplex     500       6327     578.1    10.9    51.6        0  2.0e-14
     24  100 simplex     500       1567     300.4    5.22    78.2        0  3.6e-14

Pivots grow about linearly in ``l + n`` and one pivot costs ``O((l + n) n)`` per state, so the
cost per state is ``O((l + n)^2 n)`` at worst; the enumeration it replaces grew as ``l^4`` and
was refused beyond 16 constraints. The fast path (enumeration, n = 3, l <= 2) is kept where it is
4-10x faster.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from geocbf_spec.verify import limits  # noqa: E402
from geocbf_spec.verify import margin as M  # noqa: E402


def _rows(rng: np.random.Generator, S: int, l: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    a = rng.normal(size=(S, l, n))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    return a, rng.normal(size=(S, l)) + 0.5


def _best(
    a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray, repeat: int, fn=None
) -> float:
    """Best wall time of ``fn`` (:func:`box_margin`) over ``repeat`` runs."""
    fn = M.box_margin if fn is None else fn
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(a, b, lo, hi)
        best = min(best, time.perf_counter() - t0)
    return best


def compiled_vs_numpy(dims: list[int], rows: list[int], states: int, repeat: int) -> None:
    """The compiled margin of the verify chunk (:func:`compiled_box_margin`, one state at a time
    in numba) against the numpy path (:func:`box_margin`), alternated in the same run."""
    rng = np.random.default_rng(1)
    M.compiled_box_margin(*_rows(rng, 4, 3, 3), -np.ones(3), np.ones(3))  # load / compile
    print(f"compiled margin vs numpy (load average {os.getloadavg()[0]:.2f})")
    head = f"{'n':>3} {'l':>4} {'path':<8} {'S':>6} {'numpy/s':>10} {'compiled/s':>11}"
    print(head + f" {'x':>6} {'max|dm|':>8} {'max|dlam|':>9}")
    for n in dims:
        for l in rows:
            entries = M._tableau_entries(l, n) * (l + 2 * n + 1)
            S = int(max(300, min(states, states * 2000 // entries)))
            a, b = _rows(rng, S, l, n)
            lo, hi = np.full(n, -2.0), np.full(n, 2.0)
            t_np = t_c = np.inf
            for _ in range(repeat):  # alternated: the same load for both
                t_np = min(t_np, _best(a, b, lo, hi, 1))
                t_c = min(t_c, _best(a, b, lo, hi, 1, M.compiled_box_margin))
            r, c = M.box_margin(a, b, lo, hi), M.compiled_box_margin(a, b, lo, hi)
            dm = float(np.abs(r.margin - c.margin).max())
            dl = float(np.abs(r.lam - c.lam).max())
            name = "enum" if M.uses_enumeration(l, n) else "simplex"
            print(
                f"{n:>3} {l:>4} {name:<8} {S:>6} {S / t_np:>10.4g} {S / t_c:>11.4g} "
                f"{t_np / t_c:>6.3g} {dm:>8.1e} {dl:>9.1e}",
                flush=True,
            )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--states", type=int, default=20000, help="states per case (scaled down for big l n)"
    )
    ap.add_argument("--highs", type=int, default=200, help="states solved by HiGHS per case")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dims", type=int, nargs="*", default=[3, 6, 24])
    ap.add_argument("--rows", type=int, nargs="*", default=[1, 4, 20, 100])
    ap.add_argument(
        "--quick",
        action="store_true",
        help="only the compiled margin against numpy, n in {3, 24}, l in {3, 10, 20, 100}",
    )
    ap.add_argument("--no-compiled", action="store_true", help="skip the compiled-vs-numpy table")
    args = ap.parse_args(argv)
    if args.quick:
        compiled_vs_numpy([3, 24], [3, 10, 20, 100], min(args.states, 5000), args.repeat)
        return 0
    if not args.no_compiled:
        compiled_vs_numpy(args.dims, args.rows, args.states, args.repeat)
        print()
    rng = np.random.default_rng(0)
    head = f"{'n':>3} {'l':>4} {'path':<8} {'S':>6} {'margin/s':>10} {'highs/s':>9} {'ratio':>7}"
    print(head + f" {'pivots':>7} {'fallback':>8} {'err':>8}")
    for n in args.dims:
        for l in args.rows:
            entries = M._tableau_entries(l, n) * (l + 2 * n + 1)
            S = int(max(500, min(args.states, args.states * 2000 // entries)))
            a, b = _rows(rng, S, l, n)
            lo, hi = np.full(n, -2.0), np.full(n, 2.0)
            k = min(args.highs, S)
            t0 = time.perf_counter()
            ref = np.array([M.margin_linprog(a[i], b[i], lo, hi) for i in range(k)])
            t_h = time.perf_counter() - t0
            paths = ["auto"]
            if n == 3 and l == 4:
                paths.append("enum")
            for path in paths:
                saved = limits.MARGIN_ENUMERATION_MAX_ROWS
                if path == "enum":
                    limits.MARGIN_ENUMERATION_MAX_ROWS = l
                try:
                    name = "enum" if M.uses_enumeration(l, n) else "simplex"
                    M.STATS.update(blocks=0, states=0, pivots=0, fallbacks=0)
                    t = _best(a, b, lo, hi, args.repeat)
                    piv = M.STATS["pivots"] / max(1, M.STATS["blocks"])
                    fb = M.STATS["fallbacks"] // args.repeat
                    got = M.box_margin(a[:k], b[:k], lo, hi).margin
                finally:
                    limits.MARGIN_ENUMERATION_MAX_ROWS = saved
                rate, hrate = S / t, k / t_h
                err = float(np.abs(got - ref).max())
                print(
                    f"{n:>3} {l:>4} {name:<8} {S:>6} {rate:>10.4g} {hrate:>9.4g} "
                    f"{rate / hrate:>7.3g} {piv:>7.1f} {fb:>8d} {err:>8.1e}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
