"""Verification at scale (issue 6): executors, growth with N, batched vs per-state, simulate_many.

Reproduce (from the repository root, the venv active)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_scale.py          # ~2 min
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_scale.py --quick  # ~30 s

Everything is measured in the same run, on the Fig. 3 spherical pendulum (S2, l = 2) unless
stated:

1. *executors*: feasibility samples drawn per second (``run.feasibility_s`` of the report: the
   sharded feasibility phase, the part that scales with N) for 1 process, 2 processes
   (``--workers 2``) and a ``dask.distributed.LocalCluster`` (2 worker processes on loopback,
   1 thread each); the reports are checked identical (minus the ``run`` block).
2. *growth*: feasibility time for N = 1e4, 1e5, 1e6 (1 process) and the fitted exponent of
   ``time ~ N^a`` (linear: a ~ 1).
3. *batched vs loop*: the batched path (one ``evaluate_rows`` + exact ``box_margin`` over the
   whole batch: ``VerifyContext.analyse``) against a per-state Python loop doing the same math one
   state at a time (single-state ``evaluate_rows`` + ``scaled_rows`` + ``box_margin`` of one
   state), per sample, for R3 / S2 / SO3 (target >= 20x).
4. *simulate_many*: N closed-loop runs of clf_cbf_qp at once against a loop of ``simulate``
   (same horizon and step; the per-state QP solves are the same in both).

No timing is asserted in the tests. Measured 2026-12-15 04:20 UTC on the shared 2-core box while
two other sessions' pytest runs kept both cores busy (load average 3.4), so the executor rows
measure contention, not scaling: with no free core, 2 processes or 2 Dask workers cannot beat 1
(the reports are identical in every case, which is what the tests check)::

    1. executors (S2, l=2, N = 400000)       samples/s   identical report
       1 process                                347697   yes
       2 processes                              296156   yes
       LocalCluster 2x1 (processes, loopback)   186616   yes
    2. growth (S2, 1 process)     N = 1e4: 0.024 s, 1e5: 0.219 s, 1e6: 2.296 s
       fitted exponent 0.993 (local 0.965, 1.020): linear
    3. batched vs per-state loop  R3 186899/s vs 2331/s (80x), S2 222010/s vs 1849/s (120x),
                                  SO3 64566/s vs 747/s (86x)   (target >= 20x)
    4. simulate_many (64 runs, 2 s, dt 1e-2), an early release: 5.5 s vs 38.4 s for the loop
       (7.0x), max difference of the final tracking error 0.0 (now one compiled simulate per
       state: on a par with the loop)
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import geocbf_spec as gc  # noqa: E402
from geocbf_spec.batch import simulate_many  # noqa: E402
from geocbf_spec.rows import evaluate_rows  # noqa: E402
from geocbf_spec.verify import verify_spec  # noqa: E402
from geocbf_spec.verify.context import VerifyContext  # noqa: E402
from geocbf_spec.verify.margin import box_margin, scaled_rows  # noqa: E402

SPECS = {
    "R3": ROOT / "specs/paper_fig2_point_mass.yaml",
    "S2": ROOT / "specs/paper_fig3_spherical_pendulum.yaml",
    "SO3": ROOT / "specs/so3_rigid_body_cones.yaml",
}
LIGHT = dict(lipschitz_pairs=6, margin_pairs=100, on_d_samples=100, probes=64)


def _strip(rep: object) -> str:
    d = rep.to_json()  # type: ignore[attr-defined]
    d.pop("run")
    return json.dumps(d, sort_keys=True)


def executors(spec: object, n: int) -> list[tuple[str, float, bool]]:
    """Samples/s of the feasibility phase for 1, 2 processes and a LocalCluster."""
    rows = []
    ref = verify_spec(spec, samples=n, seed=0, **LIGHT)
    rows.append(("1 process", n / ref.data["run"]["feasibility_s"], True))
    two = verify_spec(spec, samples=n, seed=0, workers=2, **LIGHT)
    rows.append(("2 processes", n / two.data["run"]["feasibility_s"], _strip(two) == _strip(ref)))
    try:
        from dask.distributed import LocalCluster
    except ImportError:
        rows.append(("LocalCluster (dask missing)", float("nan"), False))
        return rows
    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        # warm the workers (imports) once, then measure
        verify_spec(spec, samples=8192, seed=1, scheduler=cluster.scheduler_address, **LIGHT)
        rep = verify_spec(spec, samples=n, seed=0, scheduler=cluster.scheduler_address, **LIGHT)
    rows.append(
        ("LocalCluster 2x1", n / rep.data["run"]["feasibility_s"], _strip(rep) == _strip(ref))
    )
    return rows


def growth(spec: object, ns: list[int]) -> tuple[list[tuple[int, float]], float]:
    """Feasibility time against N (1 process) and the fitted exponent."""
    out = []
    for n in ns:
        rep = verify_spec(spec, samples=n, seed=0, **LIGHT)
        out.append((n, rep.data["run"]["feasibility_s"]))
    a = float(np.polyfit(np.log([n for n, _ in out]), np.log([t for _, t in out]), 1)[0])
    return out, a


def batched_vs_loop(man_name: str, n_batch: int, n_loop: int) -> tuple[float, float]:
    """Per-sample rate of the batched rows + margins and of a per-state loop of the same math."""
    spec = gc.load_spec(SPECS[man_name])
    ctx = VerifyContext(spec, 0)
    q, v = ctx.domain.states(np.arange(n_batch))
    ctx.analyse(q[:1000], v[:1000])  # warm-up
    t0 = time.perf_counter()
    ctx.analyse(q, v)
    batched = n_batch / (time.perf_counter() - t0)
    mu = ctx.constraints.mu
    deg = ctx.tol.degenerate_row
    t0 = time.perf_counter()
    for i in range(n_loop):
        r = evaluate_rows(ctx.manifold, ctx.constraints, ctx.clf, q[i], v[i], ctx.ref0)
        a, b, _ = scaled_rows(r.phi0[None], r.phi1[None], r.h[None], mu, deg)
        box_margin(a, b, ctx.lo, ctx.hi)
    loop = n_loop / (time.perf_counter() - t0)
    return batched, loop


def sim_many_vs_loop(n: int, t_final: float, dt: float) -> tuple[float, float, float]:
    """Wall time of simulate_many over n initial states and of a loop of simulate."""
    spec = gc.load_spec(SPECS["S2"])
    ctrl = gc.compile_spec(spec)
    man = ctrl.manifold
    rng = np.random.default_rng(0)
    q0 = np.broadcast_to(np.asarray(spec.initial.q, float), (n, 3))
    Q = man.retract(q0, man.tangent_project(q0, 0.05 * rng.standard_normal((n, 3))))
    V = man.tangent_project(
        Q, np.asarray(spec.initial.v, float) + 0.2 * rng.standard_normal((n, 3))
    )
    t0 = time.perf_counter()
    res = simulate_many(ctrl, t_final, dt, Q, V)
    t_many = time.perf_counter() - t0
    t0 = time.perf_counter()
    errs = []
    for i in range(n):
        s = gc.simulate(ctrl, t_final=t_final, dt=dt, q0=Q[i], v0=V[i]).summary()
        errs.append(abs(s["final_tracking_error"] - res.final_tracking_error[i]))
    t_loop = time.perf_counter() - t0
    return t_many, t_loop, float(max(errs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller N (about 30 s)")
    args = ap.parse_args()
    q = args.quick
    print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    s2 = gc.load_spec(SPECS["S2"])

    n_exec = 100_000 if q else 400_000
    print(f"\n1. executors (S2, l=2, N = {n_exec}: feasibility samples drawn per second)")
    print(f"{'executor':<22} {'samples/s':>11} {'identical report':>17}")
    for name, rate, same in executors(s2, n_exec):
        print(f"{name:<22} {rate:11.0f} {'yes' if same else 'NO':>17}")

    ns = [10_000, 100_000, 300_000] if q else [10_000, 100_000, 1_000_000]
    print("\n2. growth (S2, 1 process)")
    print(f"{'N':>9} {'feasibility s':>14} {'samples/s':>11}")
    pts, a = growth(s2, ns)
    for n, t in pts:
        print(f"{n:9d} {t:14.3f} {n / t:11.0f}")
    print(f"fitted exponent a in time ~ N^a over {ns[0]:.0e}..{ns[-1]:.0e}: {a:.3f} (linear: 1)")
    for (n0, t0), (n1, t1) in itertools.pairwise(pts):
        print(f"  local exponent {n0:.0e} -> {n1:.0e}: {np.log(t1 / t0) / np.log(n1 / n0):.3f}")

    print("\n3. batched rows + margins vs a per-state Python loop (per sample, same run)")
    print(f"{'manifold':<9} {'batched/s':>11} {'loop/s':>9} {'speed-up':>9}")
    for man in ("R3", "S2", "SO3"):
        b, lo = batched_vs_loop(man, 50_000 if q else 200_000, 1000 if q else 3000)
        print(f"{man:<9} {b:11.0f} {lo:9.0f} {b / lo:8.1f}x")

    n_sim = 16 if q else 64
    t_final = 1.0 if q else 2.0
    print(
        f"\n4. simulate_many vs a loop of simulate (S2 clf_cbf_qp, {n_sim} runs, "
        f"{t_final:g} s at dt = 1e-2)"
    )
    tm, tl, err = sim_many_vs_loop(n_sim, t_final, 1e-2)
    print(f"{'simulate_many s':>16} {'loop s':>9} {'speed-up':>9} {'max |diff| trk err':>19}")
    print(f"{tm:16.3f} {tl:9.3f} {tl / tm:8.1f}x {err:19.2e}")


if __name__ == "__main__":
    main()
