"""Cold- and warm-cache cost of the first compiled call (issue 12: <= 10 s cold, <= 0.5 s warm).

Run::

    PYTHONPATH=. .venv/bin/python benchmarks/bench_compile.py            # every case, ~2-4 min
    PYTHONPATH=. .venv/bin/python benchmarks/bench_compile.py --cases step,verify
    PYTHONPATH=. .venv/bin/python benchmarks/bench_compile.py --top 12   # longer compile lists

For each case, a fresh interpreter with an empty ``NUMBA_CACHE_DIR`` (a new temporary folder:
numba compiles everything the call needs and writes it there, "cold"), then a second fresh
interpreter on the same folder ("warm": numba loads the machine code). Each interpreter imports
the package, builds what the call needs ("setup": spec, controller, verify context), then makes
the first call ("first call") and a second one (the steady state, for scale). Wall time and CPU
time (this process) are printed for the setup and the first call; "first" is setup + first
call, what a user waits for after the imports. The cases:

* ``step``: ``compile_spec`` of the Fig. 3 spec, then ``ctrl.step(0, q0, v0)``;
* ``simulate``: ``simulate_spec`` of the Fig. 3 spec over 50 steps (the compiled loop);
* ``verify``: the first feasibility chunk of ``geocbf verify`` on the Fig. 3 spec (its context,
  the probes drawn in C, then ``run_chunk`` on 1 state, as verify's planner calls it);
* ``product``: the first compiled product step of ``specs/products/team_swap_8.yaml``.

Under the table, for each cold case, the functions whose compilation took the most CPU (numba's
``numba:compile`` events: "self" sums the function's compiles -- one per signature -- without
the compiles nested inside them; "incl." is its largest single compile, nested ones included;
a numba ``cfunc`` has no such event: its compile is timed here the same way, marked "(cfunc)").
The machine's load is printed; the absolute figures scale with it, the cold/warm ratio less so.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
FIG3 = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
TEAM = ROOT / "specs" / "products" / "team_swap_8.yaml"
CASES = ("step", "simulate", "verify", "product")


# ------------------------------------------------------------------------- child (one interpreter)
class _Clock:
    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def lap(self) -> dict[str, float]:
        wall, cpu = time.perf_counter(), time.process_time()
        out = {"wall": wall - self.wall, "cpu": cpu - self.cpu}
        self.wall, self.cpu = wall, cpu
        return out


def _compile_recorder() -> list[dict[str, Any]]:
    """numba's compile events (cache misses only: a cache hit is no ``numba:compile`` event),
    each with its CPU time inclusive and exclusive of the compiles nested in it."""
    from numba.core import event

    events: list[dict[str, Any]] = []
    stack: list[list[float]] = []

    class Recorder(event.Listener):  # type: ignore[misc]
        def on_start(self, ev: Any) -> None:
            stack.append([time.process_time(), 0.0])

        def on_end(self, ev: Any) -> None:
            t0, nested = stack.pop()
            incl = time.process_time() - t0
            if stack:
                stack[-1][1] += incl
            disp = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
            py = getattr(disp, "py_func", None)
            name = f"{py.__module__}.{py.__qualname__}" if py is not None else str(disp)
            events.append({"name": name, "incl": incl, "self": incl - nested, "depth": len(stack)})

    event.register("numba:compile", Recorder())

    # a numba ``cfunc`` (the compiled step's body and its infeasible conclusion, fast/fused.py)
    # compiles without a ``numba:compile`` event: recorded here the same way
    from numba.core import ccallback

    plain = ccallback.CFunc.compile

    def compile_cfunc(self: Any) -> Any:
        hits = self._cache_hits
        stack.append([time.process_time(), 0.0])
        try:
            return plain(self)
        finally:
            t0, nested = stack.pop()
            incl = time.process_time() - t0
            if stack:
                stack[-1][1] += incl
            if self._cache_hits == hits:  # compiled, not loaded from the cache
                py = self._pyfunc
                events.append(
                    {
                        "name": f"{py.__module__}.{py.__qualname__} (cfunc)",
                        "incl": incl,
                        "self": incl - nested,
                        "depth": len(stack),
                    }
                )

    ccallback.CFunc.compile = compile_cfunc
    return events


def _setup_and_call(case: str) -> tuple[Any, Any]:
    """The setup of ``case`` (returns the call), timed by the caller."""
    import geocbf_spec as gc

    if case == "step":
        from geocbf_spec.build import initial_state

        spec = gc.load_spec(FIG3)
        ctrl = gc.compile_spec(spec)
        q0, v0 = initial_state(spec)
        return lambda: ctrl.step(0.0, q0, v0), ctrl
    if case == "simulate":
        spec = gc.load_spec(FIG3)
        dt = spec.simulation.dt
        return lambda: gc.simulate_spec(spec, t_final=50 * dt, dt=dt), spec
    if case == "verify":
        from geocbf_spec.tolerances import DEFAULT
        from geocbf_spec.verify.context import VerifyContext
        from geocbf_spec.verify.draws import draw_in_c
        from geocbf_spec.verify.feasibility import run_chunk
        from geocbf_spec.verify.settings import VerifySettings

        spec = gc.load_spec(FIG3)
        st = VerifySettings(samples=spec.verification.samples, seed=spec.verification.seed)
        ctx = VerifyContext(spec, st.seed, DEFAULT)
        pq, pv, pt, _ = draw_in_c(ctx, 1, st.probes)
        probes = (pq, pv, pt) if ctx.moving else (pq, pv)
        kw = dict(  # as verify.shard_run.run_feasibility passes them
            taus=tuple(st.taus),
            keep=max(st.max_counterexamples, st.lipschitz_pairs, 16),
            tail=st.tail,
            tau_away=st.taus[0],
            margin_tol=ctx.tol.audit_margin,
        )
        return lambda: run_chunk(ctx, 0, 1, probes, **kw), ctx
    if case == "product":
        from geocbf_spec.products import build_product

        spec = gc.load_any_spec(TEAM)
        ctrl, q0, v0 = build_product(spec)
        return lambda: ctrl.step(0.0, q0, v0), ctrl
    raise SystemExit(f"bench_compile: unknown case {case!r} (expected one of {CASES})")


def child(case: str) -> None:
    clock = _Clock()
    import numpy  # noqa: F401  (the imports are timed apart from the setup)

    import geocbf_spec.api
    import geocbf_spec.fast  # noqa: F401

    events = _compile_recorder()
    imports = clock.lap()
    call, _keep = _setup_and_call(case)
    setup = clock.lap()
    call()
    first = clock.lap()
    call()
    second = clock.lap()
    print(
        json.dumps(
            {
                "imports": imports,
                "setup": setup,
                "first": first,
                "second": second,
                "events": events,
            }
        )
    )


# ------------------------------------------------------------------------------- parent (table)
def run_child(case: str, cache: Path) -> dict[str, Any]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}
    env.pop("NUMBA_DISABLE_JIT", None)
    res = subprocess.run(
        [sys.executable, __file__, "--child", case],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        raise SystemExit(f"bench_compile: case {case} failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _top(events: list[dict[str, Any]], n: int) -> list[tuple[str, float, float, int]]:
    """The ``n`` functions of most compile CPU (self), summed over their compiles."""
    acc: dict[str, list[float]] = {}
    for e in events:
        a = acc.setdefault(e["name"], [0.0, 0.0, 0])
        a[0] += e["self"]
        a[1] = max(a[1], e["incl"])
        a[2] += 1
    rows = sorted(acc.items(), key=lambda kv: -kv[1][0])[:n]
    return [(k, v[0], v[1], int(v[2])) for k, v in rows]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated of {CASES}")
    ap.add_argument("--top", type=int, default=6, help="compiled functions listed per case")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return
    cases = [c for c in args.cases.split(",") if c]
    for c in cases:
        if c not in CASES:
            raise SystemExit(f"bench_compile: unknown case {c!r} (expected one of {CASES})")
    load0 = os.getloadavg()
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="geocbf-bench-compile-") as tmp:
        for c in cases:
            cache = Path(tmp) / c  # an empty cache per case: each cold figure is the case's own
            cache.mkdir()
            results[c] = {"cold": run_child(c, cache), "warm": run_child(c, cache)}
    load1 = os.getloadavg()
    print(
        f"load average {load0[0]:.2f} at the start, {load1[0]:.2f} at the end "
        f"({os.cpu_count()} cores); seconds; first = setup + first call, after the imports"
    )
    head = (
        f"{'case':<9}{'cache':<6}{'imports':>9}{'setup':>8}{'call':>8}"
        f"{'first wall':>12}{'first cpu':>11}{'2nd call':>10}{'compiles':>10}{'compile cpu':>13}"
    )
    print(head)
    print("-" * len(head))
    for c, r in results.items():
        for which in ("cold", "warm"):
            d = r[which]
            top = [e for e in d["events"] if e["depth"] == 0]
            first_wall = d["setup"]["wall"] + d["first"]["wall"]
            first_cpu = d["setup"]["cpu"] + d["first"]["cpu"]
            print(
                f"{c:<9}{which:<6}{d['imports']['wall']:>9.2f}{d['setup']['wall']:>8.2f}"
                f"{d['first']['wall']:>8.2f}{first_wall:>12.2f}{first_cpu:>11.2f}"
                f"{d['second']['wall']:>10.4f}{len(d['events']):>10d}"
                f"{sum(e['incl'] for e in top):>13.2f}"
            )
        cold = r["cold"]
        ratio = (cold["setup"]["wall"] + cold["first"]["wall"]) / max(
            r["warm"]["setup"]["wall"] + r["warm"]["first"]["wall"], 1e-9
        )
        print(f"{'':<9}cold / warm first (wall): {ratio:.0f}x")
    print(
        "\nmost compile CPU, cold (self: summed over the function's compiles, without the "
        "compiles nested in them; incl.: its largest single compile, nested ones included):"
    )
    for c, r in results.items():
        print(f"  {c}:")
        for name, own, incl, n in _top(r["cold"]["events"], args.top):
            print(f"    {own:7.2f} self {incl:7.2f} incl. {n:3d}x  {name}")


if __name__ == "__main__":
    main()
