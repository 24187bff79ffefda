"""Batched rows: the compiled rows loop against the numpy oracle ``evaluate_rows`` (issue 12).

Run from the repository root::

    PYTHONPATH=. .venv/bin/python benchmarks/bench_rows.py            # 3 repetitions
    PYTHONPATH=. .venv/bin/python benchmarks/bench_rows.py --quick    # 1 repetition

For each spec, it draws N random states on the tangent bundle, with a time per state in
``[0, t_final]``, for N = 1e3, 1e4 and 1e5. Then it times, in the same run and alternating
which goes first:

* ``compiled``: ``geocbf_spec.batch.evaluate_batch(ctrl, T, Q, V)``, the whole public call
  (input checks, one compiled call of ``fast.rows_batch.rows_many``, the ``Rows`` arrays);
* ``numpy``: ``evaluate_rows(man, cs, clf, Q, V, ctrl.reference(T), T)``, the oracle with its
  reference samples.

Each figure is the best of the repetitions, and the ratio numpy / compiled is taken within the
same run. The issue's target is >= 10x at 1e5 states. A second table times ``ctrl.evaluate`` at
one state (200 states in turn) against the same controller with ``compiled=False``. The specs
are the paper's Fig. 2 and Fig. 3 (the repository has no Fig. 1 spec), the two SO(3) examples,
``drone_room`` and the 10-shape drone spec of ``bench_step.py``. The first line prints the load
average: the machine is shared, so absolute times are noisy and the ratios are what counts.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

import geocbf_spec as gc
from geocbf_spec.batch import evaluate_batch
from geocbf_spec.rows import evaluate_rows
from geocbf_spec.spec import parse_spec_text

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_step import DRONE_SPEC  # noqa: E402  (the 10-shape spec, defined once)

SIZES = (1_000, 10_000, 100_000)
SPECS = (
    "paper_fig2_point_mass",
    "paper_fig3_spherical_pendulum",
    "so3_3d_pendulum_gravity",
    "so3_rigid_body_cones",
    "drone_room",
)


def states(ctrl: gc.Controller, n: int, t_final: float, seed: int) -> tuple[np.ndarray, ...]:
    """``n`` random states (positions in a 6 m box, speeds up to 3) and times in [0, t_final]."""
    rng = np.random.default_rng(seed)
    man = ctrl.manifold
    Q = man.random_point(rng, n, box=(np.full(3, -3.0), np.full(3, 3.0)))
    V = man.random_tangent(rng, Q, 3.0)
    return rng.uniform(0.0, t_final, n), Q, V


def numpy_rows(ctrl: gc.Controller, T: np.ndarray, Q: np.ndarray, V: np.ndarray) -> gc.Rows:
    return evaluate_rows(ctrl.manifold, ctrl.constraints, ctrl.clf, Q, V, ctrl.reference(T), T)


def measure(ctrl: gc.Controller, T: np.ndarray, Q: np.ndarray, V: np.ndarray, reps: int):
    """Best times (s) of the compiled and the numpy rows, alternating which goes first."""
    best = {"compiled": np.inf, "numpy": np.inf}
    calls = {
        "compiled": lambda: evaluate_batch(ctrl, T, Q, V),
        "numpy": lambda: numpy_rows(ctrl, T, Q, V),
    }
    for k in range(reps):
        order = ("compiled", "numpy") if k % 2 == 0 else ("numpy", "compiled")
        for name in order:
            t0 = time.perf_counter()
            calls[name]()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best["compiled"], best["numpy"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one repetition per size")
    args = ap.parse_args()
    reps = 1 if args.quick else 3
    la = os.getloadavg()
    print(f"load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} (cores: {os.cpu_count()})")
    specs = [(name, gc.load_spec(ROOT / "specs" / f"{name}.yaml")) for name in SPECS]
    specs.append(("10 mixed shapes (R3)", parse_spec_text(DRONE_SPEC, source="bench.yaml")))
    print(f"{'spec':32s} {'l':>3s} {'N':>7s} {'compiled ms':>12s} {'numpy ms':>10s} "
          f"{'states/s':>10s} {'ratio':>7s}")  # fmt: skip
    for name, spec in specs:
        ctrl = gc.compile_spec(spec)
        if ctrl.fast_reason is not None:
            print(f"{name}: no compiled step ({ctrl.fast_reason})")
            continue
        t_final = float(spec.simulation.t_final)
        evaluate_batch(ctrl, *states(ctrl, 10, t_final, 0))  # compile / load the kernel
        for n in SIZES:
            T, Q, V = states(ctrl, n, t_final, n)
            tc, tn = measure(ctrl, T, Q, V, reps)
            print(f"{name:32s} {ctrl.constraints.size:3d} {n:7d} {1e3 * tc:12.2f} "
                  f"{1e3 * tn:10.2f} {n / tc:10.3g} {tn / tc:6.1f}x")  # fmt: skip
    one_state_table(specs, reps)


def one_state_table(specs: list, reps: int) -> None:
    """``ctrl.evaluate`` at one state: compiled rows against ``compiled=False`` (numpy), in us."""
    print(
        f"\n{'ctrl.evaluate, one state':32s} {'compiled us':>12s} {'numpy us':>10s} {'ratio':>7s}"
    )
    for name, spec in specs:
        ctrl = gc.compile_spec(spec)
        slow = ctrl.replace(compiled=False)
        T, Q, V = states(ctrl, 200, float(spec.simulation.t_final), 1)
        best = [np.inf, np.inf]
        for k in range(max(reps, 2)):
            for c in (ctrl, slow) if k % 2 == 0 else (slow, ctrl):
                j = 0 if c is ctrl else 1
                t0 = time.perf_counter()
                for i in range(len(T)):
                    c.evaluate(T[i], Q[i], V[i])
                best[j] = min(best[j], (time.perf_counter() - t0) / len(T))
        print(f"{name:32s} {1e6 * best[0]:12.1f} {1e6 * best[1]:10.1f} {best[1] / best[0]:6.1f}x")


if __name__ == "__main__":
    main()
