"""The control law and the closed loop over a batch of N states (leading batch axis).

* :func:`step_batch` is :meth:`Controller.step <geocbf_spec.controller.Controller.step>` for N
  states at once. Where the controller has a compiled loop (:meth:`Controller.compiled_loop`),
  one compiled call runs the compiled step at every state (``fast.simloop.step_many``: the same
  kernel as ``step``, bit for bit); the states it does not conclude, and every state otherwise,
  take the numpy path: the rows in one batched :func:`~geocbf_spec.rows.evaluate_rows` call,
  the closed-form laws (geometric_pd, clf_min_norm, bounds clipping) vectorised, and the QP
  kinds solved per state in a tight loop over the controller's own backend. Both use the same
  law pieces (:meth:`Controller.qp_inputs`, :meth:`Controller.closed_form`,
  :func:`~geocbf_spec.controller.closed_form_status`): same semantics, statuses and fallbacks.
* :func:`evaluate_batch` is :meth:`Controller.evaluate
  <geocbf_spec.controller.Controller.evaluate>` for N states: the rows only, in one compiled
  call where the controller has its compiled step (``fast.rows_batch.rows_many``), numpy
  :func:`~geocbf_spec.rows.evaluate_rows` otherwise and for the states it does not conclude.
* :func:`simulate_many` integrates N initial states at once with the same RK4 (RKMK4 on SO3)
  and flow forms as :func:`geocbf_spec.simulate.simulate`, the batched step evaluated at every
  stage. A trajectory that diverges is frozen and flagged; the others continue.

>>> import numpy as np, geocbf_spec as gc  # doctest: +SKIP
>>> ctrl = gc.compile_spec(gc.load_spec("specs/paper_fig2_point_mass.yaml"))  # doctest: +SKIP
>>> res = simulate_many(ctrl, 2.0, 1e-2, Q0, V0)  # doctest: +SKIP
>>> res.safe, res.min_g.min(axis=1)  # doctest: +SKIP
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .compiler import QPData
from .controller import Controller, as_real_array, as_time, closed_form_status, validate_states
from .errors import StateError
from .fast.kernels import OUT_DELTA as K_OUT_DELTA
from .fast.kernels import OUT_FB as K_OUT_FB
from .fast.kernels import OUT_FEASIBLE as K_OUT_FEASIBLE
from .integrate import rk4_step
from .manifolds import matvec
from .rows import Rows, evaluate_rows
from .simulate import compiled_loop_for, run_options, run_settings, simulate

Array = NDArray[Any]
"""Any numpy array."""

__all__ = ["BatchSimResult", "BatchStep", "evaluate_batch", "simulate_many", "step_batch"]


@dataclass(frozen=True)
class BatchStep:
    """N control steps (see :class:`geocbf_spec.controller.StepResult`).

    Attributes
    ----------
    u, v : (N, n)
        Total input ``u_ff + v`` and feedback (``n`` the manifold's ``input_dim``).
    delta : (N,)
        CLF relaxation (0 where there is none).
    status : (N,) object array of str
        The statuses of ``Controller.step``.
    active : (N, l) bool
        CBF rows active at the solution.
    feasible : (N,) bool
        Whether the hard rows were satisfiable.
    finite : (N,) bool
        Whether ``u`` is finite (``Controller.step`` raises :class:`StateError` where it is not;
        the batch reports it instead).
    solve_time : float
        Wall time of the whole batch, seconds.
    rows : Rows
        The batched rows.
    """

    u: Array
    v: Array
    delta: Array
    status: Array
    active: Array
    feasible: Array
    finite: Array
    solve_time: float
    rows: Rows = field(repr=False)


def check_states(ctrl: Controller, Q: Any, V: Any) -> tuple[Array, Array]:
    """Validate a batch of states (finite, on the tangent bundle), vectorised.

    Raises
    ------
    StateError
        Naming the first offending index.
    """
    return validate_states(ctrl.manifold, Q, V, ctrl.tol.state_manifold, batch=True)


def step_batch(ctrl: Controller, t: Any, Q: Any, V: Any, *, check: bool = False) -> BatchStep:
    """``Controller.step`` at N states at once.

    Parameters
    ----------
    ctrl
        The compiled controller (its own QP backend is used).
    t
        A time, or ``(N,)`` times (one per state).
    Q, V
        ``(N, *point_shape)`` configurations and ``(N, n)`` velocities (``n`` the manifold's
        ``input_dim``).
    check
        Validate the states first (:func:`check_states`); off by default, like the simulator's
        stage evaluations.

    Returns
    -------
    BatchStep
        ``u[i]`` equals ``ctrl.step(t[i], Q[i], V[i]).u`` (to rounding) with the same status.
    """
    t0 = time.perf_counter()
    Q, V, tt = _batch_inputs(ctrl, t, Q, V, check, "step_batch")
    ref = ctrl.reference_at(tt) if np.ndim(tt) == 0 else ctrl.reference(tt)
    loop = _compiled_batch(ctrl)
    if loop is not None and V.shape[0]:
        u, fb, delta, status, active, feasible, rows = _compiled_step_batch(ctrl, loop, tt, Q, V)
    else:
        u, fb, delta, status, active, feasible, rows = _numpy_step_batch(ctrl, tt, Q, V, ref)
    finite = np.isfinite(u).all(axis=-1)
    return BatchStep(
        u=u,
        v=fb,
        delta=delta,
        status=status,
        active=active,
        feasible=np.asarray(feasible, dtype=bool),
        finite=finite,
        solve_time=time.perf_counter() - t0,
        rows=rows,
    )


def evaluate_batch(ctrl: Controller, t: Any, Q: Any, V: Any, *, check: bool = False) -> Rows:
    """:meth:`Controller.evaluate <geocbf_spec.controller.Controller.evaluate>` at N states at
    once: the CLF/CBF rows, no QP solved.

    Where the controller has its compiled step (single body), one compiled call computes the
    rows of every state (:func:`geocbf_spec.fast.rows_batch.rows_many`: the kernel of ``step``,
    in a rows-only mode). The states it does not conclude (some row not finite) take the numpy
    :func:`~geocbf_spec.rows.evaluate_rows`, at those indices only. Controllers without the
    compiled step (products, ``compiled=False``, a manifold or shape it does not take), or
    whose ``reference_at`` a subclass or a patch replaces (or with this module's
    ``evaluate_rows`` patched), take numpy for every state.

    Parameters
    ----------
    ctrl
        The compiled controller.
    t
        A time, or ``(N,)`` times (one per state): the reference's time and that of moving
        constraints.
    Q, V
        ``(N, *point_shape)`` configurations and ``(N, n)`` velocities (``n`` the manifold's
        ``input_dim``).
    check
        Validate the states first (:func:`check_states`: finite, on the tangent bundle); off by
        default, as in :func:`step_batch`.

    Returns
    -------
    Rows
        With leading axis N: ``V (N,)``, ``psi0 (N, n)``, ``g (N, l)``, ``phi0 (N, l, n)`` ...;
        row ``i`` equals ``ctrl.evaluate(t[i], Q[i], V[i])`` to rounding (``evaluate_rows``
        at those states, to 1e-12 relative).

    Raises
    ------
    StateError
        Misshapen or non-real ``Q``, ``V`` or ``t`` (and, with ``check``, a state that is not
        finite or off the tangent bundle), naming the first offending index.
    """
    Q, V, tt = _batch_inputs(ctrl, t, Q, V, check, "evaluate_batch")
    rb = _compiled_rows(ctrl)
    if rb is not None and V.shape[0]:
        return rb.rows(tt, Q, V, lambda idx: _numpy_rows(ctrl, tt, Q, V, idx))
    return _numpy_rows(ctrl, tt, Q, V, None)


_ROW_CALLS = {"reference_at": Controller.reference_at}
"""What the numpy rows call on the controller, as shipped (replaced: numpy for every state)."""
_SHIPPED_ROWS = evaluate_rows
"""This module's numpy rows as shipped (a patch of ``batch.evaluate_rows``: numpy too)."""


def _compiled_rows(ctrl: Controller) -> Any:
    """The compiled rows of ``ctrl`` (:func:`geocbf_spec.fast.rows_batch.for_controller`), or
    None (no compiled step, a product, a replaced law piece)."""
    from .fast.rows_batch import for_controller

    cls = type(ctrl)
    if evaluate_rows is not _SHIPPED_ROWS:
        return None
    if any(getattr(cls, n) is not f for n, f in _ROW_CALLS.items()):
        return None
    return for_controller(ctrl)


def _numpy_rows(ctrl: Controller, tt: Any, Q: Array, V: Array, idx: Array | None) -> Rows:
    """``evaluate_rows`` at the states ``idx`` (all with None), with the reference sample the
    numpy step batch takes (``reference_at`` for one time, ``reference`` for many)."""
    if idx is not None:
        Q, V = Q[idx], V[idx]
        if np.ndim(tt):
            tt = tt[idx]
    ref = ctrl.reference_at(tt) if np.ndim(tt) == 0 else ctrl.reference(tt)
    with np.errstate(all="ignore"):
        return evaluate_rows(ctrl.manifold, ctrl.constraints, ctrl.clf, Q, V, ref, tt)


def _batch_inputs(
    ctrl: Controller, t: Any, Q: Any, V: Any, check: bool, who: str
) -> tuple[Array, Array, Any]:
    """``(Q, V, t)`` of a batch, validated: real arrays of the manifold's shapes (on the tangent
    bundle with ``check``) and one finite time or one per state."""
    if check:
        Q, V = check_states(ctrl, Q, V)
    else:  # real numbers of the right shapes even unchecked (no manifold test)
        Q = as_real_array(Q, "Q", "states")
        V = as_real_array(V, "V", "states")
        ps = ctrl.manifold.point_shape
        n = ctrl.manifold.input_dim
        if V.ndim != 2 or V.shape[1] != n:
            raise StateError(f"states: V: expected shape (N, {n}), got {V.shape}")
        if Q.shape != (V.shape[0], *ps):
            raise StateError(
                f"states: Q: expected shape {(V.shape[0], *ps)} on {ctrl.manifold.name} (N = "
                f"{V.shape[0]} velocities), got {Q.shape}"
            )
    tt = as_real_array(t, "t", who) if isinstance(t, list | tuple | np.ndarray) else t
    if np.ndim(tt) == 0:
        return Q, V, as_time(tt, who)
    if tt.shape != V.shape[:1] or not np.isfinite(tt).all():
        raise StateError(
            f"{who}: t: expected one finite time or {V.shape[0]} of them, got "
            f"{'shape ' + str(tt.shape) if tt.shape != V.shape[:1] else 'non-finite times'}"
        )
    return Q, V, tt


def _numpy_step_batch(ctrl: Controller, tt: Any, Q: Array, V: Array, ref: Any) -> tuple[Any, ...]:
    """The batched law on the numpy path: ``(u, fb, delta, status, active, feasible, rows)``."""
    N = V.shape[0]
    l = ctrl.constraints.size
    with np.errstate(all="ignore"):
        rows = evaluate_rows(ctrl.manifold, ctrl.constraints, ctrl.clf, Q, V, ref, tt)
        u_ff = rows.u_ff
        delta = np.zeros(N)
        active = np.zeros((N, l), dtype=bool)
        if ctrl.qp_backend is None:
            fb, feasible, sat = ctrl.closed_form(rows, Q)
            status = closed_form_status(feasible, sat)
        else:
            c, d, lower, upper, v_ref = ctrl.qp_inputs(rows, Q)
            fb = np.empty((N, u_ff.shape[-1]))
            feasible = np.empty(N, dtype=bool)
            status = np.empty(N, dtype=object)
            solve = ctrl.qp_backend.solve
            psi0, phi0 = rows.psi0, rows.phi0
            with_active = ctrl.kind != "clf_qp"
            cl = c.tolist()
            for i in range(N):
                res = solve(
                    QPData(
                        psi0=psi0[i],
                        c=cl[i],
                        phi0=phi0[i],
                        d=d[i],
                        lower=None if lower is None else lower[i],
                        upper=None if upper is None else upper[i],
                        v_ref=v_ref[i],
                    )
                )
                fb[i] = res.v
                delta[i] = res.delta
                status[i] = res.status
                feasible[i] = res.feasible
                if with_active:
                    active[i] = res.active
        u = u_ff + fb
    return u, fb, delta, status, active, feasible, rows


_LAW_CALLS = {n: getattr(Controller, n) for n in ("qp_inputs", "closed_form", "reference_at")}
"""The law pieces the numpy batch calls, as shipped (a subclass or a patch: the numpy path)."""


def _compiled_batch(ctrl: Controller) -> Any:
    """The compiled loop over states (``Controller.compiled_loop``), or None: a subclass or a
    patch replacing a law piece ``step_batch`` calls keeps the numpy path."""
    cls = type(ctrl)
    if any(getattr(cls, n) is not f for n, f in _LAW_CALLS.items()):
        return None
    return ctrl.compiled_loop()


def _compiled_step_batch(
    ctrl: Controller, loop: Any, tt: Any, Q: Array, V: Array
) -> tuple[Any, ...]:
    """The compiled step at each state (:meth:`geocbf_spec.fast.simloop.SimLoop.step_many`);
    the states it does not conclude (a point of D, non-finite data, a solve it does not
    accept) on the numpy path, as ``Controller.step`` does."""
    from .fast.simloop import STATUS_NAMES

    N = V.shape[0]
    T = np.empty(N)
    T[:] = tt
    Qf = np.ascontiguousarray(Q, dtype=float).reshape(N, -1)
    Vf = np.ascontiguousarray(V, dtype=float)
    OUT, ACT, codes = loop.step_many(T, Qf, Vf)
    fields = loop.rows_of(OUT)
    fb = np.ascontiguousarray(OUT[:, K_OUT_FB : K_OUT_FB + 3])
    u = fields["u_ff"] + fb
    qp = ctrl.qp_backend is not None
    delta = OUT[:, K_OUT_DELTA].copy() if qp else np.zeros(N)
    feasible = OUT[:, K_OUT_FEASIBLE] != 0.0
    names = np.array(STATUS_NAMES, dtype=object)
    status = names[np.maximum(codes, 0)]
    active = np.zeros((N, ctrl.constraints.size), dtype=bool)
    if qp and ctrl.kind != "clf_qp":
        active[:] = ACT
    miss = np.flatnonzero(codes < 0)
    if miss.size:
        t_miss = tt if np.ndim(tt) == 0 else tt[miss]
        ref = ctrl.reference_at(t_miss) if np.ndim(tt) == 0 else ctrl.reference(t_miss)
        mu, mfb, mdelta, mstatus, mactive, mfeas, mrows = _numpy_step_batch(
            ctrl, t_miss, Q[miss], V[miss], ref
        )
        u[miss], fb[miss], delta[miss], status[miss] = mu, mfb, mdelta, mstatus
        active[miss], feasible[miss] = mactive, mfeas
        for name, a in fields.items():
            a[miss] = getattr(mrows, name)
    return u, fb, delta, status, active, feasible, Rows(**fields)


@dataclass
class BatchSimResult:
    """Per-trajectory outcome of :func:`simulate_many` (every integration step counted).

    Attributes
    ----------
    min_g, min_h : (N, l)
        Minimum of ``g_i`` / ``h_i`` over the trajectory's steps (up to its stop).
    safe : (N,)
        Every ``min_g >= -safe_tol`` (SPEC.md ``summary.json``).
    final_tracking_error : (N,)
        ``dist(q, q_d)`` at the last step.
    max_manifold_error : (N,)
        Largest manifold error of the integrated form.
    infeasible_steps : (N,)
        Steps whose status is neither ``optimal`` nor ``saturated``.
    diverged : (N,)
        Frozen early (non-finite state or control, left the manifold, or blew up).
    stop_reason : list of str
        ``"completed"`` or ``"diverged: ..."`` (the messages of ``simulate``).
    t_stop : (N,)
        Time of the last recorded step.
    q_final, v_final
        State at the last recorded step.
    steps : (N,)
        Recorded steps.
    wall_time : float
        Seconds.
    """

    min_g: Array
    min_h: Array
    safe: Array
    final_tracking_error: Array
    max_manifold_error: Array
    infeasible_steps: Array
    diverged: Array
    stop_reason: list[str]
    t_stop: Array
    q_final: Array
    v_final: Array
    steps: Array
    wall_time: float = 0.0

    def summaries(self) -> list[dict[str, Any]]:
        """One dict per trajectory with the keys of ``SimResult.summary`` it has."""
        out = []
        for i in range(len(self.safe)):
            out.append(
                {
                    "min_g": self.min_g[i].tolist(),
                    "min_h": self.min_h[i].tolist(),
                    "safe": bool(self.safe[i]),
                    "final_tracking_error": float(self.final_tracking_error[i]),
                    "max_manifold_error": float(self.max_manifold_error[i]),
                    "infeasible_steps": int(self.infeasible_steps[i]),
                    "stop_reason": self.stop_reason[i],
                    "t_final": float(self.t_stop[i]),
                    "steps": int(self.steps[i]),
                }
            )
        return out


def _runs_of_simulate(
    ctrl: Controller,
    t_final: float,
    dt: float,
    Q: Array,
    V: Array,
    control_period: float | None,
    safe_tol: float,
) -> BatchSimResult:
    """:func:`simulate_many` as one :func:`geocbf_spec.simulate` per state (on its compiled
    loop), reduced to the batch's per-trajectory figures."""
    wall0 = time.perf_counter()
    runs = [
        simulate(ctrl, t_final=t_final, dt=dt, q0=Q[i], v0=V[i], control_period=control_period)
        for i in range(Q.shape[0])
    ]
    l = ctrl.constraints.size

    def mins(x: Array) -> Array:
        return x.min(axis=0) if x.shape[0] else np.full(l, np.inf)

    min_g = np.array([mins(r.g) for r in runs]).reshape(len(runs), l)
    min_h = np.array([mins(r.h) for r in runs]).reshape(len(runs), l)
    reason = [r.stop_reason for r in runs]
    return BatchSimResult(
        min_g=min_g,
        min_h=min_h,
        safe=np.asarray((min_g >= -safe_tol).all(axis=-1), dtype=bool),
        final_tracking_error=np.array([r.tracking_error[-1] for r in runs]),
        max_manifold_error=np.array([r.manifold_error.max() for r in runs]),
        infeasible_steps=np.array(
            [int((~np.isin(r.status.astype(str), ("optimal", "saturated"))).sum()) for r in runs],
            dtype=np.int64,
        ),
        diverged=np.array([s != "completed" for s in reason]),
        stop_reason=reason,
        t_stop=np.array([r.t[-1] for r in runs]),
        q_final=np.array([r.q[-1] for r in runs]),
        v_final=np.array([r.v[-1] for r in runs]),
        steps=np.array([len(r.t) for r in runs], dtype=np.int64),
        wall_time=time.perf_counter() - wall0,
    )


def simulate_many(
    ctrl: Controller,
    t_final: float | None = None,
    dt: float | None = None,
    Q0: Any = None,
    V0: Any = None,
    *,
    control_period: float | None = None,
    project: bool = False,
    safe_tol: float = 1e-9,
    max_steps: int | None = None,
) -> BatchSimResult:
    """Integrate the closed loop from N initial states at once (see the module doc).

    Parameters
    ----------
    ctrl
        The compiled controller.
    t_final, dt
        Horizon and RK4 step (default: the spec's ``simulation`` settings).
    Q0, V0
        ``(N, *point_shape)`` and ``(N, n)`` initial states, validated (default: the spec's
        ``initial`` state, N = 1).
    control_period
        Zero-order hold period (rounded to whole steps), as in ``simulate``.
    project
        Re-project onto the manifold after each step.
    safe_tol
        Tolerance of the ``safe`` flag.
    max_steps
        Refuse runs of more than this many steps (as ``simulate``).

    Returns
    -------
    BatchSimResult
        Trajectory i equals ``simulate(ctrl, q0=Q0[i], v0=V0[i], ...)`` (its summary figures).
    """
    man = ctrl.manifold
    if Q0 is None or V0 is None:  # the spec's initial state, as a batch of one
        Q0 = V0 = None
    t_final, dt, Q0, V0 = run_settings(
        ctrl, t_final, dt, Q0, V0, who="simulate_many", max_steps=max_steps
    )
    hold = run_options(dt, control_period, project, who="simulate_many")
    if np.ndim(V0) == 1:
        Q0, V0 = np.asarray(Q0, dtype=float)[None], np.asarray(V0, dtype=float)[None]
    Q, V = check_states(ctrl, Q0, V0)
    if compiled_loop_for(ctrl, project) is not None:
        # the compiled RK4 loop of simulate is ~12x the numpy batch below, run by run; the
        # figures are those of simulate by definition (the batch below promises the same)
        return _runs_of_simulate(ctrl, t_final, dt, Q, V, control_period, safe_tol)
    N = Q.shape[0]
    l = ctrl.constraints.size
    n_steps = round(t_final / dt)
    x, y = man.to_flow(Q, V)
    x = np.array(x, dtype=float)
    y = np.array(y, dtype=float)
    xaxes = tuple(range(1, x.ndim))
    alive = np.ones(N, dtype=bool)
    min_g = np.full((N, l), np.inf)
    min_h = np.full((N, l), np.inf)
    max_merr = np.zeros(N)
    trk = np.full(N, np.nan)
    nonopt = np.zeros(N, dtype=np.int64)
    steps = np.zeros(N, dtype=np.int64)
    t_stop = np.zeros(N)
    q_fin = np.array(Q, dtype=float)
    v_fin = np.array(V, dtype=float)
    reason = ["completed"] * N
    u_hold = np.zeros((N, man.input_dim))
    wall0 = time.perf_counter()

    def accel(qq: Array, vv: Array, u: Array) -> Array:
        return man.drift(qq, vv) + matvec(man.input_matrix(qq), u)

    def freeze(ids: Array, why: str) -> None:
        for i in ids.tolist():
            reason[i] = why
        alive[ids] = False

    for k in range(n_steps + 1):
        t = k * dt
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        xa, ya = x[idx], y[idx]
        with np.errstate(all="ignore"):
            q, v = man.from_flow(xa, ya)
            nonfin = np.asarray(
                ~(np.isfinite(xa).all(axis=xaxes) & np.isfinite(ya).all(axis=-1)), dtype=bool
            )
            merr = np.asarray(man.flow_residual(xa, ya))
            speed = np.linalg.norm(v, axis=-1)
        bad_m = ~nonfin & (merr > ctrl.tol.diverged_manifold)
        bad_s = ~nonfin & ~bad_m & (speed > ctrl.tol.diverged_speed)
        for j in np.flatnonzero(nonfin | bad_m | bad_s).tolist():
            if nonfin[j]:
                what = "non-finite state"
            elif bad_m[j]:
                what = f"manifold error {merr[j]:.3g}"
            else:
                what = f"speed {speed[j]:.3g}"
            freeze(idx[j : j + 1], f"diverged: {what} at t={t:.6g}")
        ok = ~(nonfin | bad_m | bad_s)
        if not ok.all():
            idx, xa, ya, q, v, merr = idx[ok], xa[ok], ya[ok], q[ok], v[ok], merr[ok]
            if idx.size == 0:
                break
        r = step_batch(ctrl, t, q, v)
        if not r.finite.all():
            for j in np.flatnonzero(~r.finite).tolist():
                freeze(
                    idx[j : j + 1],
                    f"diverged: non-finite control {r.u[j].tolist()} at t={t}; "
                    f"rows V={r.rows.V[j]}",
                )
            keep = r.finite
            idx, xa, ya, q, v, merr = idx[keep], xa[keep], ya[keep], q[keep], v[keep], merr[keep]
            if idx.size == 0:
                break
            u0 = r.u[keep]
            g, h, status = r.rows.g[keep], r.rows.h[keep], r.status[keep]
        else:
            u0, g, h, status = r.u, r.rows.g, r.rows.h, r.status
        # record step k (every step: the summaries of simulate with record_every = 1)
        ref = ctrl.reference_at(t)
        min_g[idx] = np.minimum(min_g[idx], g)
        min_h[idx] = np.minimum(min_h[idx], h)
        max_merr[idx] = np.maximum(max_merr[idx], merr)  # of the integrated form, as simulate
        trk[idx] = man.distance(q, ref.p)
        nonopt[idx] += ~np.isin(status.astype(str), ("optimal", "saturated"))
        steps[idx] += 1
        t_stop[idx] = t
        q_fin[idx] = q
        v_fin[idx] = v
        if hold is not None and k % hold == 0:
            u_hold[idx] = u0
        if k == n_steps:
            break
        stage_bad = np.zeros(idx.size, dtype=bool)
        uh = u_hold[idx] if hold is not None else None

        def f(tt: float, xs: Array, ys: Array, uh: Array | None = uh, sb: Array = stage_bad):
            qq, vv = man.from_flow(xs, ys)
            if uh is None:
                rs = step_batch(ctrl, tt, qq, vv)
                sb |= ~rs.finite
                u = np.where(rs.finite[:, None], rs.u, 0.0)
            else:
                u = uh
            with np.errstate(all="ignore"):
                return man.flow(xs, ys, accel(qq, vv, u))

        if hold is None:
            k1 = man.flow(xa, ya, accel(q, v, u0))
        else:
            k1 = f(t, xa, ya)
        xn, yn = rk4_step(man, f, t, xa, ya, dt, k1)
        if stage_bad.any():
            for j in np.flatnonzero(stage_bad).tolist():
                freeze(idx[j : j + 1], f"diverged: in the step from t={t:.6g}: non-finite control")
            good = ~stage_bad
            idx, xn, yn = idx[good], xn[good], yn[good]
        if project and idx.size:
            qq, vv = man.project(*man.from_flow(xn, yn))
            xn, yn = man.to_flow(qq, vv)
        x[idx] = xn
        y[idx] = yn

    safe = np.asarray((min_g >= -safe_tol).all(axis=-1), dtype=bool)
    return BatchSimResult(
        min_g=min_g,
        min_h=min_h,
        safe=safe,
        final_tracking_error=trk,
        max_manifold_error=max_merr,
        infeasible_steps=nonopt,
        diverged=np.array([s != "completed" for s in reason]),
        stop_reason=reason,
        t_stop=t_stop,
        q_final=q_fin,
        v_final=v_fin,
        steps=steps,
        wall_time=time.perf_counter() - wall0,
    )
