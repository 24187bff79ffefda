"""Closed-loop simulation on the manifold (MATH.md section 5).

Fixed-step classical RK4 on the structure-preserving form of each manifold (R3: ``(q, v)``;
S2: ``(q, w)``; SO3: ``(R, W)``), the controller evaluated at every stage (continuous closed loop)
or held over a control period (zero-order hold). Every step is recorded (or every K-th), with the
manifold error, QP status and safety/QP events.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from .controller import Controller, StepResult
from .controller import show_input as _show
from .errors import StateError, UsageError
from .integrate import rk4_step
from .spec.models import MAX_STEPS
from .tolerances import DEFAULT

__all__ = ["SimResult", "simulate"]


@dataclass
class SimResult:
    """Recorded closed-loop trajectory (arrays indexed by recorded step).

    ``u[k]`` is the input applied at the start of the step from ``t[k]`` (for the last sample, the
    input the controller would apply there).
    """

    controller: str
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    V: np.ndarray
    g: np.ndarray
    h: np.ndarray
    status: np.ndarray
    delta: np.ndarray
    tracking_error: np.ndarray
    manifold_error: np.ndarray
    solve_time: np.ndarray
    q_ref: np.ndarray
    events: list[dict[str, Any]] = field(default_factory=list)
    stop_reason: str = "completed"
    constraint_names: tuple[str, ...] = ()
    wall_time: float = 0.0

    def summary(
        self,
        safe_tol: float = 1e-9,
        *,
        jump_threshold: float | None = None,
        input_bounds: tuple[Any, Any] | None = None,
    ) -> dict[str, Any]:
        """The ``summary.json`` content (SPEC.md "Outputs").

        A run that stopped before recording anything reports ``None`` for every statistic and
        ``safe = False`` (nothing was shown), never NaN.

        Besides the contract's keys it reports (docs/summary.md):

        * ``max_abs_u`` is the largest ``|u_j|`` over time and components (the inf-norm,
          ``max_abs_u_norm = "inf"``), ``max_abs_u_per_component`` the same per component;
        * input continuity over the recorded samples: ``input_total_variation`` (per component,
          ``sum_k |u_j[k+1] - u_j[k]|``), ``input_jumps`` (samples where some ``|du_j|`` exceeds
          ``input_jump_threshold``), ``largest_input_jump`` and ``max_input_rate``
          (``max_k max_j |du_j| / dt_k``, input units per second);
        * ``fallback_steps`` / ``fallback_fraction`` (steps whose status is a fallback);
        * ``converged`` and ``stall`` (None, or why tracking did not converge: V stationary with
          a constraint active, V's final value and rate);
        * ``flags``: one line per thing a reader must not miss (a stall or no convergence, mostly
          fallbacks or saturated steps, input jumps on more than
          :attr:`Tolerances.input_jump_flag` of the steps), empty for a clean run.

        Parameters
        ----------
        safe_tol
            ``safe`` means every ``min_g >= -safe_tol``.
        jump_threshold
            Input jump threshold in input units (the spec's ``simulation.jump_threshold``);
            None: :attr:`Tolerances.input_jump` of the widest component of ``input_bounds``,
            else of the run's widest input range.
        input_bounds
            ``(lower, upper)`` of the input box, for the default jump threshold.
        """
        l = self.g.shape[1]
        n = len(self.t)

        def stat(f: Callable[[np.ndarray], Any], x: np.ndarray) -> float | None:
            return float(f(x)) if n else None

        min_g = [stat(np.min, self.g[:, i]) for i in range(l)]
        min_h = [stat(np.min, self.h[:, i]) for i in range(l)]
        statuses, counts = np.unique(self.status, return_counts=True)
        non_opt = int(
            sum(
                c
                for s, c in zip(statuses, counts, strict=True)
                if s != "optimal" and s != "saturated"
            )
        )
        fallback = int(sum(c for s, c in zip(statuses, counts, strict=True) if "fallback" in s))
        frac = fallback / n if n else None
        cont = input_continuity(self.t, self.u, jump_threshold, input_bounds)
        trk = tracking_check(self.t, self.V, self.g, self.constraint_names, self.stop_reason)
        flags = []
        if trk["stall"] is not None and trk["stall"]["kind"] != "not_converged_yet":
            flags.append(trk["stall"]["reason"])
        if frac is not None and frac > DEFAULT.fallback_flag:
            flags.append(
                f"mostly fallbacks: {fallback} of {n} steps ({100 * frac:.0f}%, above "
                f"{100 * DEFAULT.fallback_flag:.0f}%) used the QP's fallback, not a solution"
            )
        saturated = int(sum(c for s, c in zip(statuses, counts, strict=True) if s == "saturated"))
        if n and saturated / n > DEFAULT.fallback_flag:
            flags.append(
                f"mostly saturated: {saturated} of {n} steps ({100 * saturated / n:.0f}%) clipped "
                "the input to its bounds"
            )
        if n > 1 and cont["input_jumps"] > DEFAULT.input_jump_flag * (n - 1):
            flags.append(
                f"input jumps: {cont['input_jumps']} steps change some u_j by more than "
                f"{cont['input_jump_threshold']:.3g} (largest {cont['largest_input_jump']:.3g}, "
                f"max rate {cont['max_input_rate']:.3g}/s)"
            )
        return {
            "controller": self.controller,
            "constraints": list(self.constraint_names),
            "min_g": min_g,
            "min_h": min_h,
            "safe": bool(n > 0 and all(m is not None and m >= -safe_tol for m in min_g)),
            "final_tracking_error": stat(lambda x: x[-1], self.tracking_error),
            "max_tracking_error": stat(np.max, self.tracking_error),
            "max_manifold_error": stat(np.max, self.manifold_error),
            "infeasible_steps": non_opt,
            "status_counts": {str(s): int(c) for s, c in zip(statuses, counts, strict=True)},
            "max_abs_u": stat(lambda x: np.abs(x).max(), self.u),
            "max_abs_u_norm": "inf",
            "max_abs_u_per_component": (
                [float(x) for x in np.abs(self.u).max(axis=0)] if n else None
            ),
            **cont,
            "fallback_steps": fallback,
            "fallback_fraction": frac,
            "converged": trk["converged"],
            "stall": trk["stall"],
            "flags": flags,
            "t_final": stat(lambda x: x[-1], self.t),
            "steps": n,
            "stop_reason": self.stop_reason,
            "median_step_time_us": stat(lambda x: np.median(x) * 1e6, self.solve_time),
            "wall_time_s": self.wall_time,
            "events": self.events[:200],
        }


def input_continuity(
    t: np.ndarray,
    u: np.ndarray,
    threshold: float | None = None,
    bounds: tuple[Any, Any] | None = None,
) -> dict[str, Any]:
    """Continuity of a recorded input ``u`` (N, n) at times ``t`` (N): the summary's
    ``input_*`` keys (see :meth:`SimResult.summary`); None statistics for fewer than 2 samples.
    """
    u = np.asarray(u, dtype=float)
    u = u.reshape(len(t), u.shape[-1] if u.ndim > 1 else -1) if u.size else np.zeros((len(t), 0))
    if threshold is None:
        if bounds is not None:
            width = np.asarray(bounds[1], dtype=float) - np.asarray(bounds[0], dtype=float)
        elif len(t):
            width = u.max(axis=0) - u.min(axis=0)
        else:
            width = np.zeros(1)
        threshold = DEFAULT.input_jump * float(np.max(width, initial=0.0))
    out: dict[str, Any] = {
        "input_total_variation": None,
        "input_jumps": 0,
        "input_jump_threshold": float(threshold),
        "largest_input_jump": None,
        "max_input_rate": None,
    }
    if len(t) < 2:
        return out
    du = np.abs(np.diff(u, axis=0))  # (N-1, n)
    step = du.max(axis=1)
    dt = np.diff(np.asarray(t, dtype=float))
    rate = np.divide(step, dt, out=np.zeros_like(step), where=dt > 0)
    out.update(
        input_total_variation=[float(x) for x in du.sum(axis=0)],
        input_jumps=int(np.count_nonzero(step > threshold)) if threshold > 0 else 0,
        largest_input_jump=float(step.max()),
        max_input_rate=float(rate.max()),
    )
    return out


def tracking_check(
    t: np.ndarray,
    V: np.ndarray,
    g: np.ndarray,
    names: tuple[str, ...],
    stop_reason: str = "completed",
) -> dict[str, Any]:
    """Whether tracking converged over a recorded run, and if not, why (the summary's
    ``converged`` and ``stall``).

    Converged: the final V is at most :attr:`Tolerances.stall_converged` of the run's largest V.
    Otherwise V's mean rate over the last :attr:`Tolerances.stall_window` of the time is
    reported (``kind``: ``stalled``, ``not_converged``, ``diverging`` or ``not_converged_yet``
    when V is still decreasing, which is not flagged), and the run has
    *stalled* when V is stationary there (changed by at most
    :attr:`Tolerances.stall_stationary` of its final value) with a constraint active (final g at
    most :attr:`Tolerances.stall_active` of its largest g in the run): the controller holds the
    state against that constraint. A run still decreasing or with no active constraint is
    ``not converged`` with that reason. Computed on the recorded samples, so it works on any
    horizon; None (unknown) for a run that stopped early or has fewer than 2 samples.
    """
    tol = DEFAULT
    n = len(t)
    if n < 2 or stop_reason != "completed":
        return {"converged": None, "stall": None}
    V = np.asarray(V, dtype=float)
    v_end, v_max = float(V[-1]), float(V.max())
    if v_end <= tol.stall_converged * v_max or v_max <= 0.0:
        return {"converged": True, "stall": None}
    t = np.asarray(t, dtype=float)
    start = t[-1] - tol.stall_window * (t[-1] - t[0])
    w0 = min(int(np.searchsorted(t, start)), n - 2)
    span = float(t[-1] - t[w0])
    change = v_end - float(V[w0])
    rate = change / span if span > 0 else 0.0
    stationary = abs(change) <= tol.stall_stationary * v_end
    g = np.asarray(g, dtype=float).reshape(n, -1)
    g_end, g_max = g[-1], g.max(axis=0)
    active = [
        i for i in range(g.shape[1]) if g_max[i] > 0 and g_end[i] <= tol.stall_active * g_max[i]
    ]
    what = f"V = {v_end:.3g} ({100 * v_end / v_max:.3g}% of its largest value), rate {rate:.3g}/s"
    if stationary and active:
        act = ", ".join(f"{names[i]} (g = {g_end[i]:.3g})" for i in active)
        kind, reason = "stalled", f"stalled against {act}: {what}, stationary over the last "
        reason += f"{span:.3g} s"
    elif stationary:
        kind = "not_converged"
        reason = f"not converged: {what}, stationary with no constraint active"
    elif change > 0:
        kind = "diverging"
        reason = f"not converged, V growing: {what} over the last {span:.3g} s"
    else:  # still on its way: reported, not flagged
        kind = "not_converged_yet"
        reason = f"not converged (still decreasing): {what} over the last {span:.3g} s"
    return {
        "converged": False,
        "stall": {
            "kind": kind,
            "active": [names[i] for i in active],
            "V_final": v_end,
            "V_rate": rate,
            "reason": reason,
        },
    }


def _positive(x: Any, name: str, who: str) -> float:
    """A positive finite real number (not a bool or a string), else :class:`UsageError`."""
    ok = isinstance(x, numbers.Real) and not isinstance(x, bool | np.bool_)
    try:
        f = float(x) if ok else math.nan
    except (OverflowError, TypeError, ValueError):
        f = math.nan
    if not (ok and math.isfinite(f) and f > 0.0):
        raise UsageError(f"{who}: {name}: expected a positive finite number, got {_show(x)}")
    return f


def _count(x: Any, name: str, who: str, minimum: int) -> int:
    """An integer >= ``minimum`` (not a bool or a float), else :class:`UsageError`."""
    if isinstance(x, numbers.Integral) and not isinstance(x, bool | np.bool_):
        n = int(x)
        if n >= minimum:
            return n
    raise UsageError(f"{who}: {name}: expected an integer >= {minimum}, got {_show(x)}")


def run_settings(
    ctrl: Controller,
    t_final: float | None,
    dt: float | None,
    q0: Any,
    v0: Any,
    who: str = "simulate",
    *,
    max_steps: int | None = None,
) -> tuple[float, float, Any, Any]:
    """Horizon, step and initial state of a run: the given ones, else the spec's (checked).

    ``t_final`` and ``dt`` must be positive finite numbers with ``dt <= t_final``, and the run
    at most ``max_steps`` steps (default :data:`geocbf_spec.spec.models.MAX_STEPS`); else
    :class:`UsageError`, naming the argument and, for the step count, the estimate.
    """
    spec = ctrl.spec
    if spec is None and any(x is None for x in (t_final, dt, q0, v0)):  # `in` breaks on arrays
        raise UsageError(
            f"{who}: t_final, dt and the initial state are required for a controller built "
            "without a spec (use compile_spec, or pass them)"
        )
    t_final = (
        float(spec.simulation.t_final) if t_final is None else _positive(t_final, "t_final", who)
    )
    dt = float(spec.simulation.dt) if dt is None else _positive(dt, "dt", who)
    if q0 is None:
        q0 = spec.initial.q
    if v0 is None:
        v0 = spec.initial.v
    if dt > t_final:
        raise UsageError(
            f"{who}: dt: expected dt <= t_final = {t_final:g}, got dt = {dt:g}; shorten dt or "
            "lengthen t_final"
        )
    limit = MAX_STEPS if max_steps is None else _count(max_steps, "max_steps", who, 1)
    steps = t_final / dt
    if steps > limit + 0.5:  # the run takes round(steps) steps
        if math.isfinite(steps):
            est, how = (
                f"about {steps:.3g} steps",
                f", or pass max_steps >= {steps:.3g} to run it anyway",
            )
        else:
            est, how = "more steps than a float can count", ""
        raise UsageError(
            f"{who}: max_steps: t_final/dt = {t_final:g}/{dt:g} is {est}, above the limit "
            f"max_steps = {limit:g}; increase dt or shorten t_final{how}"
        )
    return t_final, dt, q0, v0


def run_options(
    dt: float,
    control_period: Any,
    project: Any,
    record_every: Any = 1,
    progress: Any = None,
    who: str = "simulate",
) -> int | None:
    """Check the options of a run; returns the zero-order-hold period in steps (or None).

    ``control_period`` None or a positive number >= ``dt`` (as the spec's
    ``simulation.control_period``), ``project`` a bool, ``record_every`` an integer >= 1,
    ``progress`` None or a callable; else :class:`UsageError` naming the argument.
    """
    if not isinstance(project, bool | np.bool_):
        raise UsageError(f"{who}: project: expected True or False, got {_show(project)}")
    _count(record_every, "record_every", who, 1)
    if progress is not None and not callable(progress):
        raise UsageError(f"{who}: progress: expected a callable or None, got {_show(progress)}")
    if control_period is None:
        return None
    period = _positive(control_period, "control_period", who)
    if period < dt:
        raise UsageError(
            f"{who}: control_period: expected control_period >= dt = {dt:g}, got {period:g}; the "
            "controller cannot be sampled faster than the integration step (None for a "
            "continuous closed loop)"
        )
    return max(1, round(period / dt))


_CHUNK = 4096
"""Steps per call of the compiled loop (its records and events are allocated per call)."""


_LOOP_CALLS = {n: getattr(Controller, n) for n in ("step", "acceleration", "reference_at")}
"""What the Python loop calls, as shipped (a subclass or a patch replacing one: that loop)."""


def compiled_loop_for(ctrl: Controller, project: bool) -> Any:
    """The compiled loop for this run (``Controller.compiled_loop``), or None: re-projection
    (``project``) and a subclass or patch replacing what the loop below calls run that loop."""
    cls = type(ctrl)
    if project or any(getattr(cls, n) is not f for n, f in _LOOP_CALLS.items()):
        return None
    return ctrl.compiled_loop()


def _next_progress(k: int, n_steps: int, nxt: float) -> int:
    """The first step ``>= k`` after which the loop calls ``progress`` (``k/n_steps >= nxt``)."""
    kp = max(k, math.ceil(nxt * n_steps))
    while kp > k and (kp - 1) / n_steps >= nxt:
        kp -= 1
    while kp / n_steps < nxt:
        kp += 1
    return kp


def _list_part(rec: dict[str, list], l: int) -> dict[str, Any]:
    """The rows recorded by the Python loop as arrays (the lists emptied)."""
    part: dict[str, Any] = {k: np.asarray(v) for k, v in rec.items() if k != "status"}
    part["g"] = part["g"].reshape(len(rec["t"]), l)
    part["h"] = part["h"].reshape(len(rec["t"]), l)
    part["status"] = list(rec["status"])
    for v in rec.values():
        v.clear()
    return part


def _chunk_part(chunk: dict[str, np.ndarray], man: Any) -> dict[str, Any]:
    """A compiled chunk's records in the Python loop's form (tracking error from them)."""
    from .fast.simloop import STATUS_NAMES

    m = len(chunk["t"])
    q = chunk["q"].reshape(m, *man.point_shape)
    qref = chunk["qref"].reshape(m, *man.point_shape)
    part: dict[str, Any] = {k: chunk[k] for k in ("t", "v", "u", "V", "g", "h", "delta")}
    part.update(
        q=q,
        qref=qref,
        trk=np.asarray(man.distance(q, qref), dtype=float),
        merr=chunk["merr"],
        time=chunk["time"],
        status=[STATUS_NAMES[c] for c in chunk["status"].tolist()],
    )
    return part


def _chunk_events(
    ev_i: np.ndarray, ev_f: np.ndarray, dt: float, last_status: str, names: tuple[str, ...]
) -> list[dict[str, Any]]:
    """A compiled chunk's events, worded as the loop below words them (``last_status``: the
    status before the chunk, for a change from one the compiled loop has no code for)."""
    from .fast.simloop import EV_STATUS, STATUS_NAMES

    out: list[dict[str, Any]] = []
    for e, (k, kind, a, b) in enumerate(ev_i.tolist()):
        if kind == EV_STATUS:
            old = last_status if a < 0 else STATUS_NAMES[a]
            out.append({"t": k * dt, "kind": "qp_status", "detail": f"{old} -> {STATUS_NAMES[b]}"})
        else:
            g = float(ev_f[e])
            out.append(
                {"t": k * dt, "kind": "safety_violation", "detail": f"{names[a]}: g = {g:.3g}"}
            )
    return out


def simulate(
    ctrl: Controller,
    *,
    t_final: float | None = None,
    dt: float | None = None,
    q0: Any = None,
    v0: Any = None,
    control_period: float | None = None,
    project: bool = False,
    record_every: int = 1,
    progress: Callable[[float], None] | None = None,
    max_steps: int | None = None,
) -> SimResult:
    """Integrate the closed loop from ``(q0, v0)`` over ``[0, t_final]`` with step ``dt``.

    Parameters
    ----------
    ctrl
        The compiled controller.
    t_final, dt
        Horizon and RK4 step (default: the spec's ``simulation`` settings).
    q0, v0
        Initial state, validated (default: the spec's ``initial``).
    control_period
        If given, zero-order hold: ``u`` is recomputed every ``control_period`` seconds
        (rounded to a whole number of steps) and held in between.
    project
        Re-project onto the manifold after each step.
    record_every
        Record every K-th step (the first and last are always recorded).
    progress
        Called with the fraction done, about every 1%.
    max_steps
        Refuse runs of more than this many steps ``t_final / dt`` (default
        :data:`geocbf_spec.spec.models.MAX_STEPS`, the spec's own limit); raise it to run a
        longer one deliberately.

    Returns
    -------
    SimResult
        Stops early with ``stop_reason = "diverged: ..."`` (data so far kept) if the state
        becomes non-finite, leaves the manifold or blows up. The initial state is always
        recorded, however short the run.

    Raises
    ------
    UsageError
        On an invalid argument (named), or a run longer than ``max_steps``.
    StateError
        On an invalid initial state, or a non-finite control at it.
    """
    man = ctrl.manifold
    t_final, dt, q0, v0 = run_settings(ctrl, t_final, dt, q0, v0, max_steps=max_steps)
    hold = run_options(dt, control_period, project, record_every, progress)
    q, v = ctrl.check_state(q0, v0)
    n_steps = max(1, round(t_final / dt))
    x, y = man.to_flow(q, v)

    def accel(
        t: float, qq: np.ndarray, vv: np.ndarray, check: bool
    ) -> tuple[np.ndarray, StepResult]:
        r = ctrl.step(t, qq, vv, check=check)
        return ctrl.acceleration(qq, vv, r.u), r

    def f(t: float, x: np.ndarray, y: np.ndarray, u_hold: np.ndarray | None):
        qq, vv = man.from_flow(x, y)
        if u_hold is None:
            a, _ = accel(t, qq, vv, False)
        else:
            a = ctrl.acceleration(qq, vv, u_hold)
        return man.flow(x, y, a)

    rec: dict[str, list] = {
        k: []
        for k in (
            "t",
            "q",
            "v",
            "u",
            "V",
            "g",
            "h",
            "status",
            "delta",
            "trk",
            "merr",
            "time",
            "qref",
        )
    }
    events: list[dict[str, Any]] = []
    violated = np.zeros(ctrl.constraints.size, dtype=bool)
    last_status = "optimal"
    stop = "completed"
    wall0 = time.perf_counter()
    u_hold = None
    next_progress = 0.0

    def record(
        t: float, qq: np.ndarray, vv: np.ndarray, r: StepResult, u: np.ndarray, merr: float
    ) -> None:
        ref = ctrl.reference_at(t)
        rec["t"].append(t)
        rec["q"].append(qq)
        rec["v"].append(vv)
        rec["u"].append(u)
        rec["V"].append(float(r.rows.V))
        rec["g"].append(r.rows.g)
        rec["h"].append(r.rows.h)
        rec["status"].append(r.status)
        rec["delta"].append(r.delta)
        rec["trk"].append(float(man.distance(qq, ref.p)))
        rec["merr"].append(merr)
        rec["time"].append(r.solve_time)
        rec["qref"].append(ref.p)

    # The compiled loop (geocbf_spec.fast.simloop) runs the steps it can conclude exactly as
    # below; a step it hands back (a stop, a point of D, a solve it does not accept) runs here.
    loop = compiled_loop_for(ctrl, project)
    parts: list[dict[str, np.ndarray]] = []  # the compiled chunks' records, in order
    if loop is not None:
        from .fast import simloop

        xf, yf, uf = np.zeros(9), np.zeros(3), np.zeros(3)
        st = np.zeros(simloop.ST_SIZE, dtype=np.int64)
        tols = (float(ctrl.tol.diverged_manifold), float(ctrl.tol.diverged_speed))
        chunk_len = _CHUNK  # shrinks while steps are handed back, so that stays cheap
    k = 0
    while k <= n_steps:
        if loop is not None:
            xf[: x.size] = x.ravel()
            yf[:] = y
            st[simloop.ST_LAST] = (
                simloop.STATUS_NAMES.index(last_status)
                if last_status in simloop.STATUS_NAMES
                else -1
            )
            st[simloop.ST_HAS_HOLD] = u_hold is not None
            if u_hold is not None:
                uf[:] = u_hold
            k_end = min(n_steps + 1, k + chunk_len)
            k_prog = _next_progress(k, n_steps, next_progress) if progress is not None else None
            if k_prog is not None and k_prog < n_steps:
                k_end = min(k_end, k_prog + 1)
            k_back, chunk, ev_i, ev_f, code = loop.run(
                k, k_end, n_steps, dt, hold or 0, record_every, tols, xf, yf, uf, st, violated
            )
            x, y = xf[: x.size].reshape(x.shape).copy(), yf.copy()
            if len(chunk["t"]):
                if rec["t"]:  # rows recorded here since the last chunk come first
                    parts.append(_list_part(rec, ctrl.constraints.size))
                parts.append(_chunk_part(chunk, man))
            events += _chunk_events(ev_i, ev_f, dt, last_status, ctrl.constraints.names)
            if st[simloop.ST_LAST] >= 0:
                last_status = simloop.STATUS_NAMES[st[simloop.ST_LAST]]
            if st[simloop.ST_HAS_HOLD]:
                u_hold = uf.copy()
            if code == simloop.RUN_DONE:
                break
            chunk_len = min(_CHUNK, 2 * chunk_len) if k_back > k else max(1, chunk_len // 16)
            k = k_back
            if code == simloop.CHUNK_DONE:
                if k_prog is not None and k == k_prog + 1 and k_prog < n_steps:
                    progress(k_prog / n_steps)  # type: ignore[misc]
                    next_progress += 0.01
                continue
            # HAND_BACK: step k runs here
        t = k * dt
        q, v = man.from_flow(x, y)
        # The integrated state is validated every step: divergence stops the run, data kept.
        merr = float(man.flow_residual(x, y))
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            stop = f"diverged: non-finite state at t={t:.6g}"
        elif merr > ctrl.tol.diverged_manifold:
            stop = f"diverged: manifold error {merr:.3g} at t={t:.6g}"
        elif np.linalg.norm(v) > ctrl.tol.diverged_speed:
            stop = f"diverged: speed {np.linalg.norm(v):.3g} at t={t:.6g}"
        if stop != "completed" and k > 0:
            events.append({"t": t, "kind": "stop", "detail": stop})
            break
        try:
            a, r = accel(t, q, v, False)
        except StateError as exc:  # a non-finite control at a finite state: stop, keep the data
            if k == 0:  # nothing to keep: the run cannot start (a validated initial state)
                raise StateError(
                    f"simulate: the controller gives no finite control at the initial state "
                    f"({exc}); check the gains and the initial state"
                ) from None
            stop = f"diverged: {exc}"
            events.append({"t": t, "kind": "stop", "detail": stop})
            break
        if stop != "completed":  # diverged at t = 0 (e.g. a huge initial speed): one record
            record(t, q, v, r, r.u, merr)
            events.append({"t": t, "kind": "stop", "detail": stop})
            break
        if r.status != last_status:
            events.append({"t": t, "kind": "qp_status", "detail": f"{last_status} -> {r.status}"})
            last_status = r.status
        newly = (r.rows.g < 0) & ~violated
        for i in np.flatnonzero(newly):
            events.append(
                {
                    "t": t,
                    "kind": "safety_violation",
                    "detail": f"{ctrl.constraints.names[i]}: g = {float(r.rows.g[i]):.3g}",
                }
            )
        violated |= r.rows.g < 0
        if hold is not None and k % hold == 0:
            u_hold = r.u
        if k % record_every == 0 or k == n_steps:
            # under zero-order hold the applied input is the held one (rows are fresh: logging)
            record(t, q, v, r, r.u if u_hold is None else u_hold, merr)
        if k == n_steps:
            break
        # RK4 (RKMK4 on SO3); the first stage reuses the step's controller evaluation.
        k1 = man.flow(x, y, a) if hold is None else f(t, x, y, u_hold)
        try:
            x, y = rk4_step(man, partial(f, u_hold=u_hold), t, x, y, dt, k1)
        except StateError as exc:  # a Runge-Kutta stage blew up: stop, keep the data so far
            stop = f"diverged: in the step from t={t:.6g}: {exc}"
            events.append({"t": t, "kind": "stop", "detail": stop})
            break
        if project:
            qq, vv = man.project(*man.from_flow(x, y))
            x, y = man.to_flow(qq, vv)
        if progress is not None and k / n_steps >= next_progress:
            progress(k / n_steps)
            next_progress += 0.01
        k += 1

    l = ctrl.constraints.size
    if parts:  # some steps ran compiled: their chunks and the rows recorded here, in order
        if rec["t"]:
            parts.append(_list_part(rec, l))
        cols: dict[str, Any] = {
            k: np.concatenate([p[k] for p in parts]) for k in rec if k != "status"
        }
        cols["status"] = [s for p in parts for s in p["status"]]
        rec = cols
    return SimResult(
        controller=ctrl.kind,
        t=np.asarray(rec["t"]),
        q=np.asarray(rec["q"]),
        v=np.asarray(rec["v"]),
        u=np.asarray(rec["u"]),
        V=np.asarray(rec["V"]),
        g=np.asarray(rec["g"]).reshape(len(rec["t"]), l),
        h=np.asarray(rec["h"]).reshape(len(rec["t"]), l),
        status=np.asarray(rec["status"]),
        delta=np.asarray(rec["delta"]),
        tracking_error=np.asarray(rec["trk"]),
        manifold_error=np.asarray(rec["merr"]),
        solve_time=np.asarray(rec["time"]),
        q_ref=np.asarray(rec["qref"]),
        events=events,
        stop_reason=stop,
        constraint_names=ctrl.constraints.names,
        wall_time=time.perf_counter() - wall0,
    )
