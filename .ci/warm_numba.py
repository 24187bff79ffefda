"""CI: compile geocbf's numba kernels into the cache once, before a test job's workers start.

Run by .ci/run with each test venv, in that job's source tree (the lowest-versions job has its
own copy, so the two numba versions never share a cache):
``.ci-venv/tested/bin/python .ci/warm_numba.py``; the kernels go where numba caches them
(``__pycache__`` beside ``geocbf_spec/fast``, or ``NUMBA_CACHE_DIR``). Without it, each of the two
pytest-xdist workers compiles the kernels its first tests need on its own (numba has no lock
between processes: a second process compiling the same function does the work again), and so
does every CLI subprocess a test starts before the kernels are cached: about 40 core-s for the
step entries alone, per process.

The calls below reach every compiled entry the suite uses with the argument types it uses: the
one-call step (``fast.fused``, whose four layouts compile at import) and the flow kernels, the
compiled simulation loop and the batch loop, verify's compiled chunk (draws, rows, margins,
probes), and the product step and simulation of each product example. A kernel missed here is
still compiled on first use (by a worker, as before), so the list is a saving, not a contract;
the printed per-part times show where the compile time goes.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this tree's package (the venv's editable install points here too)


def _timed(label: str, fn: Callable[[], object]) -> None:
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    print(
        f"warm_numba: {label:<34} {time.perf_counter() - wall:6.1f} s wall "
        f"{time.process_time() - cpu:6.1f} s cpu",
        flush=True,
    )


def _single_bodies() -> None:
    import numpy as np

    import geocbf_spec as gc
    from geocbf_spec.build import initial_state

    for p in sorted((ROOT / "specs").glob("*.yaml")):
        spec = gc.load_spec(p)
        ctrl = gc.compile_spec(spec)
        q0, v0 = initial_state(spec)
        ctrl.step(0.0, q0, v0)
        ctrl.step_into(ctrl.step_output(), 0.0, q0, v0)
        dt = spec.simulation.dt
        gc.simulate_spec(spec, t_final=20 * dt, dt=dt)
        Q, V = np.stack([q0, q0]), np.stack([v0, v0])
        gc.step_batch(ctrl, 0.0, Q, V)
        gc.simulate_many(ctrl, t_final=5 * dt, dt=dt, Q0=Q, V0=V)


def _verify_chunks() -> None:
    import geocbf_spec as gc
    from geocbf_spec.verify import verify_spec

    for p in sorted((ROOT / "specs").glob("*.yaml")):
        verify_spec(
            gc.load_spec(p),
            samples=300,
            probes=16,
            lipschitz_pairs=4,
            margin_pairs=50,
            on_d_samples=50,
            falsify_evaluations=0,
            closed_loops=0,
        )


def _products() -> None:
    import geocbf_spec as gc
    from geocbf_spec.api import simulate_product_spec
    from geocbf_spec.products import build_product

    for p in sorted((ROOT / "specs" / "products").glob("*.yaml")):
        spec = gc.load_any_spec(p)
        ctrl, q0, v0 = build_product(spec)
        ctrl.step(0.0, q0, v0)
        dt = spec.simulation.dt
        simulate_product_spec(spec, t_final=20 * dt, dt=dt)


PARTS: dict[str, Callable[[], None]] = {
    "single bodies: step, simulate, batch": _single_bodies,
    "verify chunks": _verify_chunks,
    "products: step, simulate": _products,
}


def main() -> int:
    os.chdir(ROOT)
    from geocbf_spec.fast.kernels import numba_cache_dir

    print(f"warm_numba: into {numba_cache_dir(ROOT / 'geocbf_spec' / 'fast')}")
    _timed("import geocbf_spec.fast (fused)", lambda: __import__("geocbf_spec.fast.fused"))
    for label, part in PARTS.items():
        _timed(label, part)
    return 0


if __name__ == "__main__":
    sys.exit(main())
