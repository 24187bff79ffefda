"""Throughput of ``geocbf verify``'s feasibility core (issue 4): samples per second per core.

Reproduce (one core, from the repository root)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_verify.py

Measured, in the same run, for each manifold with ``l = 2`` (the example specs) and ``l = 4``
constraints with input bounds ``|u_j| <= 20``:

* ``drawn/s``: the whole per-sample pipeline of a verification run (R-sequence state generation,
  batched rows, membership of C, exact margins, near-D statistics, covering-probe distances to 64
  probes), as ``verify`` runs it, over N = 1e3, 1e4, 1e5 drawn states (growth with N);
  ``in C/s`` = drawn/s x acceptance ratio: the states of C whose feasibility is decided per second
  (margins are computed for those only);
* ``margin/s``: the exact box margin alone (vertex enumeration), on all N states;
* ``loop``: the per-sample baseline: one ``evaluate_rows`` and one HiGHS ``linprog`` per state
  (what a straightforward verifier does), on 300 states; ``ratio`` = drawn/s / loop/s.

The issue's target is >= 20k feasibility samples/s per core for l <= 4 with input bounds
(stretch 100k). No timing is asserted in the tests.

Measured 2026-12-15 on the shared 2-core development box (load average ~3, so +-30%)::

    case                      N accept   drawn/s   in C/s  margin/s  loop/s  ratio
    R3 l=4 bounds        100000  0.306    201773    61751     69552     310    651
    S2 l=4 bounds        100000  0.044    334610    14770     80047     411    815
    SO3 l=4 bounds       100000  0.121    154323    18736     76736     339    455
    R3 l=2 box           100000  0.344    413777   142224   1183488     248   1668

Run time is linear in N from 1e4 on (fixed 8192-state chunks); below that, fixed costs show.

Options: ``--cases S2:2`` (MANIFOLD:L pairs; S2:2 is Fig. 3, the issue-12 target of 1e6 drawn/s
per process), ``--clock cpu`` (the process's CPU time: on a loaded shared machine the wall clock
mostly measures the wait for a core), ``--loop 0`` (skip the per-sample baseline).

Measured 2026-12-17 19:28 UTC (load average 9.7 on 2 cores: 8 sessions), Fig. 3 (S2, l = 2),
``--cases S2:2 --sizes 100000 --repeat 3 --loop 0 --clock cpu``, the tree before and after the
round-5 change alternated three times: 290-313k drawn/s before, 332-358k after (x1.14).

Since round 6 a chunk is one compiled call where it applies (``fast/verify_chunk.py``; the
``path`` column), and every case times both paths, alternated in the same run
(``feasibility.COMPILED``): ``numpy/s`` is the numpy chunk (the oracle and the fallback),
``drawn/s`` the path ``verify`` takes, ``x`` their ratio. Measured 2026-12-17 22:26 UTC (load
average 6.2 on 2 cores), ``--cases S2:2,R3:2,SO3:2 --sizes 100000 --repeat 3 --loop 0 --clock
cpu``::

    case                      N accept   drawn/s   in C/s  numpy/s     x     path
    S2 l=2 box           100000  0.324   1497974   485209   352655  4.25 compiled
    R3 l=2 box           100000  0.682   1134991   773701   148616  7.64 compiled
    SO3 l=2 box          100000  0.633    355852   225236    91802  3.88 compiled

Since round 7 the compiled chunk also takes any number of constraints (its exact margin is the
certified simplex of ``verify/margin.py``, compiled): ``R3:L`` is Fig. 2 with ``L - 2`` more
spherical obstacles. Measured 2026-12-18 01:38 UTC (load average 3.3), ``--cases
R3:3,R3:10,R3:20,R3:100 --sizes 20000 --repeat 3 --loop 0 --clock cpu``::

    case                      N accept   drawn/s   in C/s  numpy/s     x     path
    R3 l=3 box            20000  0.647   1154841   746836   290133  3.98 compiled
    R3 l=10 box           20000  0.459    594350   272777   184405  3.22 compiled
    R3 l=20 box           20000  0.366    356384   130597   117725  3.03 compiled
    R3 l=100 box          20000  0.271     78564    21306    28049  2.80 compiled

(``accept`` is the share of K's states in C; SO3 still draws its geodesic-ball proposal in
numpy, see docs/performance.md.)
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

from geocbf_spec.build import initial_state_problems  # noqa: E402
from geocbf_spec.spec import parse_yaml, validate_spec_data  # noqa: E402
from geocbf_spec.verify import feasibility  # noqa: E402
from geocbf_spec.verify.campaign import deep_merge  # noqa: E402
from geocbf_spec.verify.context import VerifyContext  # noqa: E402
from geocbf_spec.verify.feasibility import run_chunk  # noqa: E402
from geocbf_spec.verify.margin import box_margin, margin_linprog  # noqa: E402

SPECS = {
    "R3": "specs/paper_fig2_point_mass.yaml",
    "S2": "specs/paper_fig3_spherical_pendulum.yaml",
    "SO3": "specs/so3_rigid_body_cones.yaml",
}
EXTRA = {  # two more constraints per manifold (l = 4), chosen so that C stays non-empty
    "R3": [
        {"name": "obs_a", "center": [0.0, 0.0, 2.0], "keep": "outside", "radius": 0.3},
        {"name": "obs_b", "center": [0.0, 2.0, 0.0], "keep": "outside", "radius": 0.3},
    ],
    "S2": [
        {"name": "cone_a", "center": [1.0, 0.0, 0.0], "keep": "outside", "half_angle_deg": 10},
        {"name": "cone_b", "center": [0.0, -1.0, 0.0], "keep": "outside", "half_angle_deg": 10},
    ],
    "SO3": [
        {
            "name": "att_a",
            "center": {"axis": [1, 0, 0], "angle_deg": 90},
            "keep": "outside",
            "half_angle_deg": 15,
        },
        {
            "name": "att_b",
            "center": {"axis": [0, 1, 0], "angle_deg": 90},
            "keep": "outside",
            "half_angle_deg": 15,
        },
    ],
}


def r3_obstacles(k: int) -> list[dict]:
    """``k`` spherical obstacles of radius 0.15 on the sphere of radius 2 of Fig. 2 (a golden
    spiral), away from its initial state ``(2, 0, 0)``: the ``R3:L`` cases for ``L > 4``."""
    out: list[dict] = []
    i = 0
    while len(out) < k:
        z = 1.0 - (2.0 * i + 1.0) / (2.0 * k + 2.0)
        th = np.pi * (3.0 - np.sqrt(5.0)) * i
        r = np.sqrt(1.0 - z * z)
        c = 2.0 * np.array([r * np.cos(th), r * np.sin(th), z])
        i += 1
        if np.linalg.norm(c - [2.0, 0.0, 0.0]) > 0.6:
            out.append({"name": f"obs{i}", "center": c.tolist(), "keep": "outside",
                        "radius": 0.15, "gamma": 2.0, "mu": 10.0})  # fmt: skip
    return out


def load(man: str, l: int):
    """The example spec of ``man`` (``l = 2``), with two more constraints and input bounds
    (``l = 4``), or, on R3, with ``l - 2`` spherical obstacles (:func:`r3_obstacles`)."""
    data, _ = parse_yaml((ROOT / SPECS[man]).read_bytes())
    if l == 4:
        cons = list(data["constraints"]) + [dict(c, gamma=2.0, mu=10.0) for c in EXTRA[man]]
        data = deep_merge(data, {"constraints": cons, "qp": {"input_bounds": {"max_abs": 20.0}}})
    elif l > 2:
        data = deep_merge(data, {"constraints": list(data["constraints"]) + r3_obstacles(l - 2)})
    return validate_spec_data(data, validators=(initial_state_problems,))


CLOCK = [time.perf_counter]
"""The clock of every figure: wall time, or the process's CPU time (``--clock cpu``, steadier on
a shared, loaded machine: time spent waiting for a core is not counted)."""


def best_of(fn, repeat: int) -> float:
    ts = []
    clock = CLOCK[0]
    for _ in range(repeat):
        t = clock()
        fn()
        ts.append(clock() - t)
    return min(ts)


def alternated(fn, repeat: int) -> tuple[float, float]:
    """Best times of ``fn`` on the numpy chunk and on the compiled chunk, the two alternated
    ``repeat`` times in the same run (``feasibility.COMPILED``)."""
    clock = CLOCK[0]
    t_np, t_c = [], []
    try:
        for _ in range(repeat):
            for flag, ts in ((False, t_np), (True, t_c)):
                feasibility.COMPILED[0] = flag
                t = clock()
                fn()
                ts.append(clock() - t)
    finally:
        feasibility.COMPILED[0] = True
    return min(t_np), min(t_c)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,10000,100000")
    ap.add_argument("--loop", type=int, default=300, help="states of the per-sample baseline")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--cases",
        default="R3:2,R3:4,S2:2,S2:4,SO3:2,SO3:4",
        help="MANIFOLD:L pairs (L = 2: the example spec, 4: two more constraints and bounds; "
        "R3 takes any L >= 2: L - 2 spherical obstacles); S2:2 is Fig. 3",
    )
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    cases = []
    for c in args.cases.split(","):
        man, _, l = c.partition(":")
        ok = man in SPECS and (l in ("2", "4") or (man == "R3" and l.isdigit() and int(l) >= 2))
        if not ok:
            ap.error(
                f"--cases: expected MANIFOLD:L with MANIFOLD in {list(SPECS)}, L 2 or 4 (R3: any "
                f"L >= 2), got {c!r}"
            )
        cases.append((man, int(l)))
    if args.clock == "cpu":
        CLOCK[0] = time.process_time
    print(
        f"geocbf verify feasibility throughput (samples/s, 1 process, {args.clock} clock; "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}; load average "
        f"{os.getloadavg()[0]:.2f})"
    )
    head = f"{'case':<20}{'N':>7}{'accept':>7}{'drawn/s':>10}{'in C/s':>9}{'numpy/s':>9}"
    print(head + f"{'x':>6}{'path':>9}{'margin/s':>10}{'loop/s':>8}{'ratio':>7}")
    for man, lc in cases:
        spec = load(man, lc)
        ctx = VerifyContext(spec, 0)
        l = ctx.constraints.size
        bounds = "bounds" if spec.qp.input_bounds is not None else "box"
        label = f"{man} l={l} {bounds}"
        rng = np.random.default_rng(0)
        pq, pv = ctx.domain.states(rng.integers(0, 10**6, 64))
        # per-sample baseline
        qs, vs = ctx.domain.states(np.arange(args.loop))

        def loop(qs=qs, vs=vs, ctx=ctx):
            for j in range(qs.shape[0]):
                r = ctx.rows(qs[j][None], vs[j][None])
                a, b = ctx.scaled(r)
                margin_linprog(a[0], b[0], ctx.lo, ctx.hi)

        loop_rate = args.loop / best_of(loop, 1) if args.loop else float("nan")
        for N in sizes:
            kw = dict(taus=(1e-1, 1e-2, 1e-3), keep=64, tail=64, tau_away=0.1, margin_tol=1e-9)

            def chunk(N=N, ctx=ctx, kw=kw, pq=pq, pv=pv):
                for n0 in range(0, N, 8192):
                    run_chunk(ctx, n0, min(n0 + 8192, N), (pq, pv), **kw)

            chunk(N=min(N, 64))  # load (or compile) the compiled chunk before timing
            t_np, t_chunk = alternated(chunk, args.repeat)
            path = "compiled" if feasibility.chunk_plan(ctx) is not None else "numpy"
            q, v = ctx.domain.states(np.arange(N))
            rows = ctx.rows(q, v)
            acc = float(((rows.g >= 0).all(-1) & (rows.h >= 0).all(-1)).mean())
            a, b = ctx.scaled(rows)
            t_m = best_of(lambda a=a, b=b, ctx=ctx: box_margin(a, b, ctx.lo, ctx.hi), args.repeat)
            rate = N / t_chunk
            print(
                f"{label:<20}{N:>7}{acc:>7.3f}{rate:>10.0f}{acc * rate:>9.0f}{N / t_np:>9.0f}"
                f"{t_np / t_chunk:>6.2f}{path:>9}{N / t_m:>10.0f}{loop_rate:>8.0f}"
                f"{rate / loop_rate:>7.0f}"
            )


if __name__ == "__main__":
    main()
