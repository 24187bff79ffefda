"""Per-step latency of the compiled controller, against a bare solver call on the same QP data.

Run::

    .venv/bin/python benchmarks/bench_step.py            # ~1 min
    .venv/bin/python benchmarks/bench_step.py --quick    # fewer repetitions
    .venv/bin/python benchmarks/bench_step.py --inputs-only   # table 3 only
    .venv/bin/python benchmarks/bench_step.py --mixed-only    # the mixed-shapes table only
    .venv/bin/python benchmarks/bench_step.py --examples-only # every example spec only
    .venv/bin/python benchmarks/bench_step.py --summary-only  # issue 17's table, every spec

Table 1: for every backend, l in {1, 4, 10} CBF rows, without and with input bounds, it times

* ``step``: the full control step ``ctrl.step(t, q, v)`` (state check, reference, rows, row
  scaling, QP, residual/KKT re-check, result). ``daqp`` is the default (compiled step,
  :mod:`geocbf_spec.fast`), ``daqp-ref`` the same backend on the reference numpy path
  (``compiled=False``), ``cvxpy`` the reference backend;
* ``bare``: one ``daqp.solve`` call on the canonical arrays the step built (the baseline; the
  same data, measured in the same run, interleaved with the steps),

on 400 states of a real closed-loop run (the Fig. 3 spherical pendulum; the extra constraints are
keep-out cones elsewhere on the sphere), and prints median and p99 in microseconds and the ratio
step / bare. The states come from a simulation, so active sets are realistic.

Table 2: the same for every example spec in ``specs/`` (its own manifold, constraints, bounds and
reference), compiled and reference path.

Table 3: the compiled step with the inputs a user naturally passes -- ``q`` and ``v`` as Python
lists, tuples, float32 arrays, read-only arrays -- against float64 arrays, interleaved state by
state in the same run, as the ratio of medians (issue 11 item 8: lists within 1.3x).

Mixed shapes (issue 13): a drone-like R3 spec (6 halfspaces, 2 cylinders, a moving ball, a
speed limit) and an SO3 spec (2 pointing, one with a moving direction, and a speed limit),
compiled and on the numpy path, against a bare ``daqp.solve`` of the same QP in the same run.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import daqp
import numpy as np

import geocbf_spec as gc
from geocbf_spec.build import initial_state
from geocbf_spec.rows import ConstraintSet

ROOT = Path(__file__).resolve().parents[1]


def constraint_set(base: ConstraintSet, l: int) -> ConstraintSet:
    """The spec's two cones, plus keep-out cones of 10 deg around upward directions."""
    if l <= base.size:
        sl = slice(0, l)
        return ConstraintSet(
            base.names[sl],
            base.centers[sl],
            base.b[sl],
            base.sign[sl],
            base.gamma[sl],
            base.mu[sl],
        )
    extra = l - base.size
    ang = np.linspace(0, 2 * np.pi, extra, endpoint=False)
    centers = np.stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), np.full(extra, 0.75)], axis=-1)
    centers /= np.linalg.norm(centers, axis=-1, keepdims=True)
    b = np.full(extra, 1 - np.cos(np.radians(10)))
    return ConstraintSet(
        base.names + tuple(f"keep_out_{k}" for k in range(extra)),
        np.concatenate([base.centers, centers]),
        np.concatenate([base.b, b]),
        np.concatenate([base.sign, -np.ones(extra)]),
        np.concatenate([base.gamma, np.full(extra, 3.0)]),
        np.concatenate([base.mu, np.full(extra, 10.0)]),
    )


def pct(xs: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(xs), p))


def bare_arrays(ctrl: gc.Controller) -> tuple[np.ndarray, ...]:
    """The canonical arrays the step writes (the same objects at every step), bound once so the
    bare call's timing holds the call only: ``daqp.solve(*arrays)``, daqp's default settings
    (no keyword arguments: the cheapest bare call; the step solves to primal_tol 1e-9)."""
    ws = ctrl.qp_backend.ws
    return ws.P, ws.f, ws.A, ws.b, ws.b_lower, ws.sense


class StateQPs:
    """The canonical arrays the step builds at each state (copies taken before the timing)
    and one set of arrays the bare call solves: :meth:`load` copies state ``k``'s QP into
    them, outside the timer, so the bare call finds its data in cache as the step does."""

    def __init__(self, ctrl: gc.Controller, states: list) -> None:
        self.qps = []
        for t, q, v in states:
            ctrl.step(t, q, v)
            self.qps.append(tuple(np.array(a) for a in bare_arrays(ctrl)))
        self.arrays = tuple(np.array(a) for a in self.qps[0])

    def load(self, k: int) -> None:
        for dst, src in zip(self.arrays, self.qps[k % len(self.qps)], strict=True):
            np.copyto(dst, src)


def measure(ctrl: gc.Controller, states: list, reps: int) -> tuple[list[float], list[float]]:
    """Step and bare-solve times (s), interleaved state by state: the bare call solves the QP
    the step builds at that state (:class:`StateQPs`), and at every other state it goes
    first -- the first call on a new state pays for the caches and branch predictors the
    second finds warm (0.05-0.2 us here)."""
    qps = StateQPs(ctrl, states)
    solve, clock, step = daqp.solve, time.perf_counter, ctrl.step
    step_t: list[float] = []
    bare_t: list[float] = []
    qp = qps.arrays
    for k, (t, q, v) in enumerate(states * reps):
        qps.load(k)
        if k % 2:
            t0 = clock()
            solve(*qp)
            t1 = clock()
            step(t, q, v)
            t2 = clock()
            bare_t.append(t1 - t0)
            step_t.append(t2 - t1)
        else:
            t0 = clock()
            step(t, q, v)
            t1 = clock()
            solve(*qp)
            t2 = clock()
            step_t.append(t1 - t0)
            bare_t.append(t2 - t1)
    return step_t, bare_t


STEP_LIMIT = 1.0
"""Issue 17: the full compiled ``ctrl.step`` costs less than one bare ``daqp.solve`` call."""


def row(
    label: str, l: int, bounds: bool, step_t: list[float], bare_t: list[float], flag: bool = False
) -> str:
    us = 1e6
    sm, bm = statistics.median(step_t), statistics.median(bare_t)
    mark = ""
    if flag:
        mark = "  ok" if sm / bm < STEP_LIMIT else f"  ABOVE {STEP_LIMIT:g}x"
    return (
        f"{label:<24} {l:>3} {'yes' if bounds else 'no':<6} {sm * us:9.2f} "
        f"{pct(step_t, 99) * us:9.1f} {bm * us:9.2f} {pct(bare_t, 99) * us:9.1f} "
        f"{sm / bm:10.2f}{mark}"
    )


HEADER = (
    f"{'backend':<24} {'l':>3} {'bounds':<6} {'step med':>9} {'step p99':>9} "
    f"{'bare med':>9} {'bare p99':>9} {'step/bare':>10}"
)


INPUT_LIMIT = 1.3
"""A list-input step must stay within this factor of the float64-array step (issue 11)."""


def _read_only(x: np.ndarray) -> np.ndarray:
    y = np.array(x)
    y.setflags(write=False)
    return y


INPUTS = {
    "float64 array": lambda x: x,
    "list": lambda x: x.tolist(),
    "tuple": lambda x: tuple(map(tuple, x)) if x.ndim == 2 else tuple(x.tolist()),
    "float32 array": lambda x: x.astype(np.float32),
    "read-only array": _read_only,
}


def measure_inputs(ctrl: gc.Controller, states: list, reps: int) -> dict[str, list[float]]:
    """Step times (s) per input form, interleaved: every form at one state, then the next."""
    forms = [(t, {k: (f(q), f(v)) for k, f in INPUTS.items()}) for t, q, v in states]
    out: dict[str, list[float]] = {k: [] for k in INPUTS}
    clock = time.perf_counter
    memo = ctrl._ref_cache  # the reference samples of the last times: each form pays its own
    for t, by_form in forms * reps:
        for k, (q, v) in by_form.items():
            memo.clear()
            t0 = clock()
            ctrl.step(t, q, v)
            out[k].append(clock() - t0)
    return out


def input_table(reps: int) -> None:
    print("\nInput forms of q and v, compiled step (microseconds; ratio to float64 arrays)")
    print(f"{'spec':<24} {'input':<16} {'step med':>9} {'step p99':>9} {'ratio':>7}")
    for name in ("paper_fig3_spherical_pendulum", "paper_fig2_point_mass"):
        spec = gc.load_spec(ROOT / "specs" / f"{name}.yaml")
        ctrl = gc.compile_spec(spec)
        states = closed_loop_states(ctrl, spec, 200)
        measure_inputs(ctrl, states[:5], 1)  # warm up every form
        times = measure_inputs(ctrl, states, reps)
        base = statistics.median(times["float64 array"])
        for k, ts in times.items():
            m = statistics.median(ts)
            flag = ""
            if k == "list":
                flag = "  ok" if m / base <= INPUT_LIMIT else f"  ABOVE {INPUT_LIMIT}x"
            print(
                f"{name[:24]:<24} {k:<16} {m * 1e6:9.1f} {pct(ts, 99) * 1e6:9.1f} "
                f"{m / base:7.2f}{flag}"
            )


def closed_loop_states(ctrl: gc.Controller, spec: object, n: int = 400) -> list:
    q0, v0 = initial_state(spec)
    # dt = 2e-3: nine-entry RK4 on SO3 leaves the 1e-6 state tolerance at dt = 1e-2 (MATH.md 5)
    run = gc.simulate(ctrl, t_final=4.0, dt=2e-3, q0=q0, v0=v0)
    idx = np.linspace(0, len(run.t) - 1, n).astype(int)
    return [(float(run.t[i]), run.q[i], run.v[i]) for i in idx]


def random_states(man: object, n: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    Q = man.random_point(rng, n)  # type: ignore[attr-defined]
    V = man.random_tangent(rng, Q, 4.0)  # type: ignore[attr-defined]
    t = rng.uniform(0.0, 5.0, n)
    return [(float(t[i]), Q[i], V[i]) for i in range(n)]


def measure_fused(ctrl: gc.Controller, states: list, reps: int) -> dict[str, list]:
    """step, step_into, bare daqp.solve, the C solve alone; interleaved state by state (step
    and bare taking turns at going first; step_into after them)."""
    ws = ctrl.qp_backend.ws
    fs = ctrl._fast
    out = ctrl.step_output()
    clock = time.perf_counter
    solve = daqp.solve
    rec: dict[str, list] = {k: [] for k in ("step", "into", "bare", "c", "c_in", "status")}
    cs = fs._cq if fs.c_path else None
    step, into = ctrl.step, ctrl.step_into
    qps = StateQPs(ctrl, states)
    qp = qps.arrays
    for k, (t, q, v) in enumerate(states * reps):
        qps.load(k)
        if k % 2:  # step and bare take turns at going first (see summary_table)
            t0 = clock()
            solve(*qp)
            t1 = clock()
            r = step(t, q, v)
            t2 = clock()
            took = [t2 - t1, 0.0, t1 - t0]
        else:
            t0 = clock()
            r = step(t, q, v)
            t1 = clock()
            solve(*qp)
            t2 = clock()
            took = [t1 - t0, 0.0, t2 - t1]
        t0 = clock()
        into(out, t, q, v)  # third: warm
        took[1] = clock() - t0
        if cs is not None:
            ws.solver_qp()  # the step's QP, fresh copy
            t4 = clock()
            cs.solve()
            t5 = clock()
            rec["c"].append(t5 - t4)
            res = cs.result_buf.view(np.float64)
            rec["c_in"].append(res[6])  # daqp's own solve_time (a kept workspace: no setup)
        rec["step"].append(took[0])
        rec["into"].append(took[1])
        rec["bare"].append(took[2])
        rec["status"].append(r.status)
    return rec


def fused_table(reps: int) -> None:
    """Issue 17: random states of a 4-constraint S2 spec with input bounds (~10% infeasible)."""
    from geocbf_spec.fast import cdaqp

    print(f"\nIssue 17 (one compiled call). {cdaqp.status_line()}")
    spec = gc.load_spec(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml")
    base = gc.compile_spec(spec)
    pool = random_states(base.manifold, 2000, seed=17)
    us = 1e6
    print(
        f"{'fallback':<16} {'states':<11} {'n':>5} {'step med':>9} {'step p99':>9} "
        f"{'mean':>7} {'into med':>9} {'bare med':>9} {'bare p99':>9} {'step/bare':>9} "
        f"{'C call':>7} {'C in':>6}"
    )
    import geocbf_spec.fast as fast_mod

    for fallback, c_on in (("zero", True), ("least_violation", True), ("zero", False)):
        fast_mod.C_PATH[0] = c_on  # off: today's path (daqp.solve, numpy conclusion)
        ctrl = gc.Controller(
            base.manifold, constraint_set(base.constraints, 4), base.clf, base.reference,
            kind="clf_cbf_qp", H=base.H, lam=base.lam,
            bounds=(np.full(3, -40.0), np.full(3, 40.0)), fallback=fallback,
        )  # fmt: skip
        fast_mod.C_PATH[0] = True
        label_fb = fallback if c_on else f"{fallback} (no C)"
        # a state set in which 10% of the QPs are infeasible (uniform random states: ~45%)
        ok = [x for x in pool if ctrl.step(*x).status == "optimal"]
        bad = [x for x in pool if ctrl.step(*x).status != "optimal"]
        states = ok[:360] + bad[:40]
        np.random.default_rng(0).shuffle(states)  # type: ignore[arg-type]
        measure_fused(ctrl, states[:20], 1)  # compile / warm up
        rec = measure_fused(ctrl, states, reps)
        st = np.array(rec["status"])
        for label, mask in (
            ("10% infeas.", np.ones(len(st), bool)),
            ("optimal", st == "optimal"),
            ("infeasible", st != "optimal"),
        ):
            if not mask.any():
                continue
            pick = {k: np.asarray(v)[mask] for k, v in rec.items() if k != "status" and v}
            s, b = pick["step"], pick["bare"]
            c = (
                f"{np.median(pick['c']) * us:7.2f} {np.median(pick['c_in']) * us:6.2f}"
                if "c" in pick
                else ""
            )
            print(
                f"{label_fb:<16} {label:<11} {int(mask.sum()):>5} {np.median(s) * us:9.1f} "
                f"{np.percentile(s, 99) * us:9.1f} {s.mean() * us:7.1f} "
                f"{np.median(pick['into']) * us:9.1f} {np.median(b) * us:9.1f} "
                f"{np.percentile(b, 99) * us:9.1f} {np.median(s) / np.median(b):9.2f} {c}"
            )
    print(
        "  (step/bare: ratio of medians, the two taking turns at going first; 'into': timed "
        "after them, warm; 'C call': one solve on the kept workspace through the compiled call "
        "from Python; 'C in': daqp's own solve time, the floor)"
    )


MIXED_LIMIT = 3.0
"""Issue 13: a step with 10 mixed shapes stays within this factor of a bare DAQP solve."""

DRONE_SPEC = """
# A drone in a 10 x 8 x 4 m room (6 walls), two pillars, a moving keep-out ball, a speed limit.
name: bench-drone-room
system: {manifold: R3, mass: 1.2, gravity: [0.0, 0.0, -9.81]}
reference:
  kind: sines
  x: {terms: [{amplitude: 4.0, frequency: 0.5, phase: 0.0}]}
  y: {terms: [{amplitude: 3.0, frequency: 0.7, phase: 1.0}]}
  z: {offset: 2.0, terms: [{amplitude: 1.5, frequency: 0.9, phase: 0.0}]}
constraints:
  - {name: east, shape: halfspace, normal: [1, 0, 0], offset: 5.0, gamma: 2, mu: 10}
  - {name: pillar_a, shape: cylinder, point: [2, 1, 0], axis: [0, 0, 1], radius: 0.5,
     keep: outside, gamma: 2, mu: 10}
  - {name: west, shape: halfspace, normal: [-1, 0, 0], offset: 5.0, gamma: 2, mu: 10}
  - {name: north, shape: halfspace, normal: [0, 1, 0], offset: 4.0, gamma: 2, mu: 10}
  - {name: intruder, shape: ball, keep: outside, radius: 0.6, gamma: 2, mu: 10,
     center: {kind: sines, x: {offset: -3, rate: 0.8}, y: {terms: [{amplitude: 2.0,
     frequency: 0.4, phase: 0.0}]}, z: 2.0}}
  - {name: south, shape: halfspace, normal: [0, -1, 0], offset: 4.0, gamma: 2, mu: 10}
  - {name: speed_limit, shape: speed, max: 4.0, mu: 5}
  - {name: floor, shape: halfspace, normal: [0, 0, -1], offset: -0.2, gamma: 2, mu: 10}
  - {name: pillar_b, shape: cylinder, point: [-2, -1, 0], axis: [0, 0, 1], radius: 0.5,
     keep: outside, gamma: 2, mu: 10}
  - {name: ceiling, shape: halfspace, normal: [0, 0, 1], offset: 4.0, gamma: 2, mu: 10}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp: {H: identity, lambda: 1000.0, input_bounds: {max_abs: 40.0}, fallback: zero}
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [0.0, -2.0, 2.0], v: [0.0, 0.0, 0.0]}
simulation: {t_final: 10.0, dt: 0.001, control_period: null, project: false}
verification: {samples: 2000, seed: 0, velocity_bound: 3.0, input_bound: 50.0}
"""

POINTING_SPEC = """
# A spacecraft: keep the camera (body z) out of a 30 deg cone around a moving sun, keep the
# antenna (body x) within 70 deg of the Earth direction, limit the body rate.
name: bench-spacecraft-pointing
system: {manifold: SO3, inertia: [1.0, 1.2, 1.5], gravity_torque: [0.0, 0.0, 0.0]}
reference:
  kind: zyx
  yaw: {terms: [{amplitude: 1.9, frequency: 0.5, phase: 0.0}]}
  pitch: {terms: [{amplitude: 0.4, frequency: 0.7, phase: 0.0}]}
  roll: {terms: [{amplitude: 0.3, frequency: 1.0, phase: 0.0}]}
constraints:
  - {name: sun, shape: pointing, body_axis: [0, 0, 1], direction: {kind: circle,
     axis: [0, 0, 1], half_angle_deg: 80, rate: 0.2}, half_angle: 0.5236, keep: outside,
     gamma: 2, mu: 10}
  - {name: rate_limit, shape: speed, max: 2.0, mu: 5}
  - {name: earth, shape: pointing, body_axis: [1, 0, 0], direction: [1, 0, 0],
     half_angle: 1.2217, keep: inside, gamma: 2, mu: 10}
clf: {alpha: 4.0, eps: 0.5, eta: 1.0}
qp: {H: identity, lambda: 1000.0, input_bounds: null, fallback: zero}
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], v: [0, 0, 0]}
simulation: {t_final: 10.0, dt: 0.001, control_period: null, project: false}
verification: {samples: 2000, seed: 0, velocity_bound: 3.0, input_bound: 50.0}
"""


def cdaqp_line() -> str:
    from geocbf_spec.fast import cdaqp

    return "C path on" if cdaqp.state()[0] is not None else "C path off"


def mixed_table(reps: int) -> None:
    """Issue 13: the new shapes in the compiled step, against a bare daqp.solve of the same QP."""
    from geocbf_spec.spec import parse_spec_text

    print(f"\nIssue 13: mixed constraint shapes (microseconds; within {MIXED_LIMIT:g}x bare daqp)")
    print(HEADER)
    for label, text in (
        ("10 mixed shapes (R3)", DRONE_SPEC),
        ("2 pointing+speed SO3", POINTING_SPEC),
    ):
        spec = parse_spec_text(text, source="bench.yaml")
        base = gc.compile_spec(spec)
        if base.fast_reason is not None:
            print(f"  {label}: NOT COMPILED ({base.fast_reason})")
        states = closed_loop_states(base, spec)
        shapes = ", ".join(f"{b.shape.size} {b.shape.name}" for b in base.constraints.blocks)
        box = (np.full(3, -40.0), np.full(3, 40.0))
        for compiled, bounds in ((True, box), (True, None), (False, box)):
            ctrl = base.replace(compiled=compiled, bounds=bounds)
            ctrl.step(*states[0])
            st, bt = measure(ctrl, states, reps if compiled else 1)
            ratio = statistics.median(st) / statistics.median(bt)
            flag = ""
            if compiled:
                flag = "  ok" if ratio < STEP_LIMIT else f"  ABOVE {STEP_LIMIT:g}x"
                flag += "" if ratio <= MIXED_LIMIT else f" (ABOVE issue 13's {MIXED_LIMIT:g}x)"
            name = label if compiled else label[:20] + "-ref"
            print(row(name, ctrl.constraints.size, ctrl.bounds is not None, st, bt) + flag)
        res = [base.step(*x) for x in states]
        n_act = sum(bool(r.active.any()) for r in res)
        print(
            f"  ({shapes}; statuses {sorted({r.status for r in res})}; "
            f"{n_act}/{len(res)} states with an active CBF row; {cdaqp_line()})"
        )


def simulate_table() -> None:
    """Per-RK4-step cost of simulate (Fig. 3 spec, 4 s at dt = 1e-3): the compiled loop
    (fast/simloop.py), the Python loop with the compiled step at each stage (C path on, off)."""
    import geocbf_spec.fast as fast_mod
    from geocbf_spec.fast import simloop

    spec = gc.load_spec(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml")
    q0, v0 = initial_state(spec)
    print("\nsimulate, per RK4 step (Fig. 3 spec, 4000 steps; microseconds)")
    rows = (
        ("compiled loop", True, True),
        ("Python loop, C path", False, True),
        ("Python loop, daqp.solve", False, False),
    )
    for label, loop_on, c_on in rows:
        fast_mod.C_PATH[0] = c_on
        simloop.ENABLED[0] = loop_on
        try:
            ctrl = gc.compile_spec(spec)
            gc.simulate(ctrl, t_final=0.05, dt=1e-3, q0=q0, v0=v0)  # warm up
            best = math.inf
            for _ in range(3):
                t0 = time.perf_counter()
                run = gc.simulate(ctrl, t_final=4.0, dt=1e-3, q0=q0, v0=v0)
                best = min(best, (time.perf_counter() - t0) / (len(run.t) - 1))
            used = "compiled loop" if ctrl.compiled_loop() is not None else "Python loop"
        finally:
            fast_mod.C_PATH[0] = True
            simloop.ENABLED[0] = True
        print(f"  {label:<24} {best * 1e6:8.1f}  (best of 3; {used})")


def batch_table() -> None:
    """step_batch throughput: the compiled loop over states against the numpy path (same run)."""
    from geocbf_spec.batch import step_batch
    from geocbf_spec.fast import simloop

    print("\nstep_batch, states per second (random states, N = 20000; best of 3)")
    for name in ("paper_fig3_spherical_pendulum", "so3_rigid_body_cones", "drone_room"):
        spec = gc.load_spec(ROOT / "specs" / f"{name}.yaml")
        for kind in ("clf_cbf_qp", "geometric_pd"):
            ctrl = gc.compile_spec(spec, kind=kind)
            man = ctrl.manifold
            rng = np.random.default_rng(0)
            Q = man.random_point(rng, 20000, box=(np.full(3, -4.0), np.full(3, 4.0)))
            V = man.random_tangent(rng, Q, 3.0)
            T = rng.uniform(0.0, 5.0, len(V))
            rate = {}
            for label, on in (("compiled", True), ("numpy", False)):
                simloop.ENABLED[0] = on
                try:
                    step_batch(ctrl, T[:50], Q[:50], V[:50])  # warm up
                    best = math.inf
                    for _ in range(3):
                        t0 = time.perf_counter()
                        step_batch(ctrl, T, Q, V)
                        best = min(best, time.perf_counter() - t0)
                finally:
                    simloop.ENABLED[0] = True
                rate[label] = len(V) / best
            print(
                f"  {name[:24]:<24} {kind:<12} compiled {rate['compiled']:10.3g}  "
                f"numpy {rate['numpy']:10.3g}  ({rate['compiled'] / rate['numpy']:.1f}x)"
            )


def _c_floor(fs: object, reps: int = 2000) -> float:
    """Seconds per solve of the step's last QP, in a compiled loop (no Python, no dispatch):
    the copy into the solver's buffer and the C solve, as the step does them (the floor)."""
    from numba import njit  # importable: the C path is on

    from geocbf_spec.fast.cdaqp import ws_solve
    from geocbf_spec.fast.fused import copy_bytes

    global _FLOOR_LOOP
    if _FLOOR_LOOP is None:

        @njit
        def loop(addr, src, dst, n):  # type: ignore[no-untyped-def]
            for _ in range(n):
                copy_bytes(dst, src)
                ws_solve(addr)

        _FLOOR_LOOP = loop
    qb, qc, _, _ = fs._bufs  # type: ignore[attr-defined]
    addr = fs._cq.waddr  # type: ignore[attr-defined]
    _FLOOR_LOOP(addr, qb, qc, 10)
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        _FLOOR_LOOP(addr, qb, qc, reps)
        best = min(best, (time.perf_counter() - t0) / reps)
    return best


_FLOOR_LOOP = None


def summary_specs() -> list[tuple[str, object]]:
    """Every example spec, the 10-shape drone spec and the SO3 pointing spec of table 4."""
    from geocbf_spec.spec import parse_spec_text

    out: list[tuple[str, object]] = [
        (p.stem, gc.load_spec(p)) for p in sorted((ROOT / "specs").glob("*.yaml"))
    ]
    out.append(("10 mixed shapes (R3)", parse_spec_text(DRONE_SPEC, source="bench.yaml")))
    out.append(("2 pointing+speed SO3", parse_spec_text(POINTING_SPEC, source="bench.yaml")))
    return out


def summary_table(reps: int) -> None:
    """Issue 17's must-show in one table: for every example spec, the 10-shape spec and the
    SO3 pointing spec, with and without input bounds, on closed-loop states: ``ctrl.step``
    median / p99 / mean, ``step_into`` median, a bare ``daqp.solve`` of the same QP (median),
    step / bare, into / bare (ratios of medians, interleaved state by state in one run, each
    pair taking turns at going first), and the C floor (the step's QP copied and solved in a
    compiled loop)."""
    from geocbf_spec.fast import cdaqp

    print(f"\nIssue 17 summary (microseconds). {cdaqp.status_line()}")
    print(
        f"{'spec':<24} {'l':>3} {'bounds':<6} {'step med':>9} {'p99':>7} {'mean':>7} "
        f"{'into med':>9} {'bare med':>9} {'step/bare':>9} {'into/bare':>9} {'C floor':>8}"
    )
    worst = 0.0
    for name, spec in summary_specs():
        base = gc.compile_spec(spec)  # type: ignore[arg-type]
        states = closed_loop_states(base, spec, 200)
        n_in = base.manifold.input_dim
        box = (np.full(n_in, -40.0), np.full(n_in, 40.0))
        for bounds in (base.bounds, None if base.bounds is not None else box):
            ctrl = base.replace(bounds=bounds)
            if not ctrl._fast or not ctrl._fast.c_path:
                print(f"{name[:24]:<24} (not on the C path)")
                continue
            out = ctrl.step_output()
            solve, clock = daqp.solve, time.perf_counter
            step, into = ctrl.step, ctrl.step_into
            for x in states[:10]:
                step(*x)
                into(out, *x)
            qps = StateQPs(ctrl, states)
            qp = qps.arrays
            st: list[float] = []
            bt: list[float] = []
            it: list[float] = []
            bi: list[float] = []
            # two passes, each a call of the compiled step against a bare call of the same QP
            # (StateQPs, loaded outside the timer), which goes first at every other state: the
            # first call on a new state pays for the branch predictors and caches the second
            # finds warm (0.05-0.2 us here)
            for fn, mine, bare in ((step, st, bt), (None, it, bi)):
                for k, (t, q, v) in enumerate(states * reps):
                    qps.load(k)
                    if k % 2:
                        t0 = clock()
                        solve(*qp)
                        t1 = clock()
                        fn(t, q, v) if fn is not None else into(out, t, q, v)
                        t2 = clock()
                        bare.append(t1 - t0)
                        mine.append(t2 - t1)
                    else:
                        t0 = clock()
                        fn(t, q, v) if fn is not None else into(out, t, q, v)
                        t1 = clock()
                        solve(*qp)
                        t2 = clock()
                        mine.append(t1 - t0)
                        bare.append(t2 - t1)
            floor = _c_floor(ctrl._fast)
            sm, bm, im = statistics.median(st), statistics.median(bt), statistics.median(it)
            bim = statistics.median(bi)  # the bare calls of the step_into pass
            worst = max(worst, sm / bm)
            flag = "  ok" if sm / bm < STEP_LIMIT else f"  ABOVE {STEP_LIMIT:g}x"
            print(
                f"{name[:24]:<24} {ctrl.constraints.size:>3} "
                f"{'yes' if ctrl.bounds is not None else 'no':<6} {sm * 1e6:9.2f} "
                f"{pct(st, 99) * 1e6:7.1f} {statistics.fmean(st) * 1e6:7.2f} {im * 1e6:9.2f} "
                f"{bm * 1e6:9.2f} {sm / bm:9.2f} {im / bim:9.2f} {floor * 1e6:8.2f}{flag}"
            )
    print(f"  (worst step/bare: {worst:.2f}; the 10 %-infeasible state sets: --fused-only)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--inputs-only", action="store_true", help="only table 3 (input forms)")
    ap.add_argument("--fused-only", action="store_true", help="only the issue 17 tables")
    ap.add_argument("--mixed-only", action="store_true", help="only the issue 13 table")
    ap.add_argument("--examples-only", action="store_true", help="only the example specs")
    ap.add_argument("--simulate-only", action="store_true", help="only simulate per RK4 step")
    ap.add_argument("--batch-only", action="store_true", help="only step_batch throughput")
    ap.add_argument(
        "--summary-only", action="store_true", help="only issue 17's table over every spec"
    )
    args = ap.parse_args()
    if args.simulate_only:
        simulate_table()
        return
    if args.batch_only:
        batch_table()
        return
    reps = 3 if args.quick else 10
    if args.summary_only:
        summary_table(reps)
        return
    if args.mixed_only:
        mixed_table(reps)
        return
    if args.examples_only:
        examples_table(reps)
        return
    if args.inputs_only:
        input_table(reps)
        return
    if args.fused_only:
        fused_table(reps)
        simulate_table()
        return

    spec = gc.load_spec(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml")
    base = gc.compile_spec(spec)
    states = closed_loop_states(base, spec)
    print("Fig. 3 states, l constraints (microseconds)")
    print(HEADER)
    for backend, compiled in (("daqp", True), ("daqp-ref", False), ("cvxpy", False)):
        for l in (1, 4, 10):
            for bounds in (None, (np.full(3, -40.0), np.full(3, 40.0))):
                ctrl = gc.Controller(
                    base.manifold,
                    constraint_set(base.constraints, l),
                    base.clf,
                    base.reference,
                    kind="clf_cbf_qp",
                    H=base.H,
                    lam=base.lam,
                    bounds=bounds,
                    backend=backend.split("-")[0],
                    compiled=compiled,
                )
                ctrl.step(*states[0])  # compile / warm up outside the timing
                n_reps = reps if backend != "cvxpy" else 1
                times = measure(ctrl, states, n_reps)
                print(row(backend, l, bounds is not None, *times, flag=compiled))

    examples_table(reps)
    input_table(reps)
    mixed_table(reps)
    summary_table(reps)
    fused_table(reps)
    simulate_table()


def examples_table(reps: int) -> None:
    """Every example spec with its own controller, with and without input bounds (a spec
    without them gets a box of 40 per input), compiled (flagged against STEP_LIMIT) and on the
    reference path."""
    print("\nEvery example spec, its own controller (microseconds)")
    print(HEADER)
    for path in sorted((ROOT / "specs").glob("*.yaml")):
        spec = gc.load_spec(path)
        base = gc.compile_spec(spec)
        states = closed_loop_states(base, spec)
        n_in = base.manifold.input_dim
        other = None if base.bounds is not None else (np.full(n_in, -40.0), np.full(n_in, 40.0))
        variants = [(True, base.bounds), (False, base.bounds), (True, other)]
        for compiled, bounds in variants:
            ctrl = base.replace(compiled=compiled, bounds=bounds)
            ctrl.step(*states[0])
            label = f"{path.stem[:19]}{'' if compiled else '-ref'}"
            bounded = ctrl.bounds is not None
            n = ctrl.constraints.size
            times = measure(ctrl, states, reps if compiled else 1)
            print(row(label, n, bounded, *times, flag=compiled))


if __name__ == "__main__":
    main()
