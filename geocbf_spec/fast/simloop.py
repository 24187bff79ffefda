"""Compiled loops around the compiled step: the simulator's RK4 loop and a batch of states.

:func:`run_chunk` advances :func:`geocbf_spec.simulate`'s loop over a range of steps without a
Python round trip: at each step it checks the integrated state (finite, on the manifold, not
too fast), runs the compiled control step (:func:`.fused.qp_step` on the C path, or
:func:`.kernels.step_kernel` for the closed-form laws), records what ``simulate`` records, and
takes one step of the same Runge-Kutta-Munthe-Kaas scheme as :func:`geocbf_spec.integrate.rk4_step`
on the manifold's flow form (``kernels.flow``, ``flow_update``, ``flow_dexpinv``), with the
compiled step at every stage (or the held input, under zero-order hold).

It concludes only what it can conclude the same way as the Python loop: a step whose state
fails a divergence check, or at which any stage's compiled step declines or hands off (a point
of D, non-finite data, a solve the compiled acceptance does not pass), is returned to the
caller untouched (:data:`HAND_BACK`), and ``simulate`` runs that step on its Python path, which
owns every stop message, status and fallback.

:func:`step_many` runs the compiled step at N states for :func:`geocbf_spec.batch.step_batch`
(the same kernel as ``Controller.step``); a state it does not conclude is marked, and the batch
takes the numpy path for it.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from . import fused as F
from . import kernels as K
from .kernels import kernel, njit

__all__ = [
    "CHUNK_DONE", "HAND_BACK", "RUN_DONE", "STATUS_NAMES", "SimLoop", "now_ns", "run_chunk",
    "step_many",
]  # fmt: skip

CHUNK_DONE, RUN_DONE, HAND_BACK = 0, 1, 2
"""Return codes of :func:`run_chunk`: the chunk's steps are done; the last step (``n_steps``)
is recorded; step ``k`` goes to the Python loop (nothing of it was recorded)."""
STATUS_NAMES = ("optimal", "infeasible_fallback", "saturated")
"""The statuses a compiled step concludes, by code (``rec_status``)."""
EV_STATUS, EV_VIOLATION = 0, 1
"""Event kinds in ``ev_i[:, 1]``: a status change ``(k, 0, from, to)``, a newly violated
constraint ``(k, 1, i, -)`` with ``g_i`` in ``ev_f``."""
# ``st`` (int64 state carried between chunks)
ST_LAST, ST_HAS_HOLD, ST_SIZE = 0, 1, 2


def now_ns() -> int:
    """Monotonic clock in nanoseconds (``time.perf_counter_ns``; compiled: ``clock_gettime``)."""
    return time.perf_counter_ns()


try:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic, overload
except ImportError:  # pragma: no cover - numba is a declared dependency
    pass
else:
    _CLOCK = getattr(time, "CLOCK_MONOTONIC", None)

    @intrinsic
    def _clock_gettime_ns(typingctx):  # type: ignore[no-untyped-def]
        """``clock_gettime(CLOCK_MONOTONIC)`` in ns (the clock ``perf_counter`` reads on POSIX)."""
        sig = types.int64()

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            i32, i64 = ir.IntType(32), ir.IntType(64)
            ts = cgutils.alloca_once(builder, ir.ArrayType(i64, 2))
            vp = ir.IntType(8).as_pointer()
            fn = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(i32, [i32, vp]), "clock_gettime"
            )
            builder.call(fn, [ir.Constant(i32, int(_CLOCK or 0)), builder.bitcast(ts, vp)])
            zero = ir.Constant(i32, 0)
            sec = builder.load(builder.gep(ts, [zero, zero]))
            ns = builder.load(builder.gep(ts, [zero, ir.Constant(i32, 1)]))
            return builder.add(builder.mul(sec, ir.Constant(i64, 10**9)), ns)

        return sig, codegen

    @overload(now_ns)
    def _now_ns_compiled():  # type: ignore[no-untyped-def]
        def impl():  # type: ignore[no-untyped-def]
            return _clock_gettime_ns()

        return impl


AVAILABLE = K.AVAILABLE and getattr(time, "CLOCK_MONOTONIC", None) is not None
"""Whether the compiled loop can run here (numba, and a POSIX monotonic clock)."""
ENABLED = [True]
"""Whether ``simulate`` may use the compiled loop (tests switch it off: the Python loop is the
oracle)."""


@njit(cache=True)  # not @kernel: calls fused.qp_step (NRT)
def _control(  # type: ignore[no-untyped-def]
    t, q, v, out, active, qp, ib, fb, qb, qc, lb, lc, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f
):
    """One compiled step at ``(t, q, v)`` into ``out``: its status code, or -1 (not concluded)."""
    if qp:
        if F.qp_step(t, q, v, out, active, ib, fb, qb, qc, lb, lc) != K.OK:
            return -1
        return int(out[K.OUT_STATUS])  # fused.ST_OPTIMAL / ST_INFEASIBLE: STATUS_NAMES[0 / 1]
    if K.step_kernel(t, q, v, out, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f) != K.OK:
        return -1
    # the closed forms' statuses (fast._STATUS, controller.closed_form_status)
    if out[K.OUT_FEASIBLE] == 0.0:
        return 1
    return 2 if out[K.OUT_SATURATED] != 0.0 else 0


@kernel
def _put(a, vals, n):  # type: ignore[no-untyped-def]
    for i in range(n):
        a[i] = vals[i]


@njit(cache=True)  # not @kernel: calls fused.qp_step (NRT)
def run_chunk(  # type: ignore[no-untyped-def]
    k0, k_end, n_steps, dt, hold, record_every, tol_manifold, tol_speed,
    x_in, y_in, u_hold, st, violated,
    qp, ib, fb, qb, qc, lb, lc, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f,
    out1, out2, act1, act2, qs, vs,
    r_t, r_q, r_v, r_u, r_V, r_g, r_h, r_status, r_delta, r_merr, r_time, r_qref, ev_i, ev_f,
):  # fmt: skip
    """Steps ``k0 .. k_end - 1`` of ``simulate``'s loop (see the module docstring).

    ``x_in`` (9) and ``y_in`` (3) hold the flow state at step ``k0`` and are advanced in place;
    ``u_hold`` (3) the held input (``st[ST_HAS_HOLD]``: whether one is held), ``st[ST_LAST]`` the
    last status code (-1: one the compiled step does not conclude), ``violated`` (l) the
    constraints seen violated. Records go to ``r_*`` rows from 0, events to ``ev_i`` / ``ev_f``.

    Returns
    -------
    (k, n_records, n_events, code)
        ``k`` the next step to run and ``code`` one of :data:`CHUNK_DONE`, :data:`RUN_DONE`,
        :data:`HAND_BACK` (step ``k`` goes to the Python loop; its state is in ``x_in, y_in``).
    """
    mc = ip[K.IP_MANIFOLD]
    l = ip[K.IP_L]
    lie = K.lie_flow(mc, mp)
    small = gp[K.GP_SMALL_ANGLE]
    rc = ip[K.IP_REFERENCE]
    npt = 9 if mc == K.SO3 else 3
    h2 = 0.5 * dt
    x = K.mat9(x_in, 0)
    y = (y_in[0], y_in[1], y_in[2])
    j = 0
    ne = 0
    k = k0
    while k < k_end:
        t = k * dt
        q, xi = K.from_flow(mc, x, y)
        # the integrated state's checks (simulate): the Python loop words a stop
        merr = K.flow_residual(mc, x, y)
        if not (merr <= tol_manifold and math.sqrt(K.dot3(xi, xi)) <= tol_speed):
            return k, j, ne, HAND_BACK
        _put(qs, q, 9)
        _put(vs, xi, 3)
        c0 = now_ns()
        s1 = _control(t, qs, vs, out1, act1, qp, ib, fb, qb, qc, lb, lc, ip, mp, rp, given,
                      sc, spar, cpar, gp, A, b, f)  # fmt: skip
        c1 = now_ns()
        if s1 < 0:
            return k, j, ne, HAND_BACK
        u1 = (out1[K.OUT_U], out1[K.OUT_U + 1], out1[K.OUT_U + 2])
        held = st[ST_HAS_HOLD] != 0
        if hold > 0 and k % hold == 0:
            held = True
            uh = u1
        elif held:
            uh = (u_hold[0], u_hold[1], u_hold[2])
        else:
            uh = u1
        last = k == n_steps
        if not last:
            # RK4 (RKMK4 on SO3) as integrate.rk4_step; the first stage reuses the step above
            k1x, k1y = K.flow(mc, lie, x, y, K.accel(mc, mp, q, xi, uh if hold > 0 else u1))
            a1, b1 = k1x, k1y
            th = K.scale9(h2, a1)
            xs = K.flow_update(lie, x, th, small)
            ys = K.add3(y, K.scale3(h2, b1))
            ok = True
            sl = (a1, a1, a1)  # the stage slopes a2, a3, a4 (filled below)
            sb = (b1, b1, b1)
            for stage in range(3):
                ts = t + (h2 if stage < 2 else dt)
                qq, vv = K.from_flow(mc, xs, ys)
                if hold > 0:
                    acc = K.accel(mc, mp, qq, vv, uh)
                else:
                    _put(qs, qq, 9)
                    _put(vs, vv, 3)
                    if _control(ts, qs, vs, out2, act2, qp, ib, fb, qb, qc, lb, lc, ip, mp, rp,
                                given, sc, spar, cpar, gp, A, b, f) < 0:  # fmt: skip
                        ok = False
                        break
                    acc = K.accel(
                        mc, mp, qq, vv, (out2[K.OUT_U], out2[K.OUT_U + 1], out2[K.OUT_U + 2])
                    )
                ak, bk = K.flow(mc, lie, xs, ys, acc)
                ak = K.flow_dexpinv(lie, th, ak)
                if stage == 0:
                    sl = (ak, sl[1], sl[2])
                    sb = (bk, sb[1], sb[2])
                    th = K.scale9(h2, ak)
                    ys = K.add3(y, K.scale3(h2, bk))
                elif stage == 1:
                    sl = (sl[0], ak, sl[2])
                    sb = (sb[0], bk, sb[2])
                    th = K.scale9(dt, ak)
                    ys = K.add3(y, K.scale3(dt, bk))
                else:
                    sl = (sl[0], sl[1], ak)
                    sb = (sb[0], sb[1], bk)
                if stage < 2:
                    xs = K.flow_update(lie, x, th, small)
            if not ok:
                return k, j, ne, HAND_BACK
            a2, a3, a4 = sl
            b2, b3, b4 = sb
            c6 = dt / 6.0
            dx = (
                c6 * (a1[0] + 2.0 * a2[0] + 2.0 * a3[0] + a4[0]),
                c6 * (a1[1] + 2.0 * a2[1] + 2.0 * a3[1] + a4[1]),
                c6 * (a1[2] + 2.0 * a2[2] + 2.0 * a3[2] + a4[2]),
                c6 * (a1[3] + 2.0 * a2[3] + 2.0 * a3[3] + a4[3]),
                c6 * (a1[4] + 2.0 * a2[4] + 2.0 * a3[4] + a4[4]),
                c6 * (a1[5] + 2.0 * a2[5] + 2.0 * a3[5] + a4[5]),
                c6 * (a1[6] + 2.0 * a2[6] + 2.0 * a3[6] + a4[6]),
                c6 * (a1[7] + 2.0 * a2[7] + 2.0 * a3[7] + a4[7]),
                c6 * (a1[8] + 2.0 * a2[8] + 2.0 * a3[8] + a4[8]),
            )
            x_new = K.flow_update(lie, x, dx, small)
            y_new = (
                y[0] + c6 * (b1[0] + 2.0 * b2[0] + 2.0 * b3[0] + b4[0]),
                y[1] + c6 * (b1[1] + 2.0 * b2[1] + 2.0 * b3[1] + b4[1]),
                y[2] + c6 * (b1[2] + 2.0 * b2[2] + 2.0 * b3[2] + b4[2]),
            )
        else:
            x_new, y_new = x, y
        # the step is concluded: its events and record (simulate's order)
        if s1 != st[ST_LAST]:
            ev_i[ne, 0], ev_i[ne, 1], ev_i[ne, 2], ev_i[ne, 3] = k, EV_STATUS, st[ST_LAST], s1
            ne += 1
            st[ST_LAST] = s1
        og = K.OUT_G
        for i in range(l):
            g = out1[og + i]
            if g < 0.0:
                if not violated[i]:
                    ev_i[ne, 0], ev_i[ne, 1], ev_i[ne, 2], ev_i[ne, 3] = k, EV_VIOLATION, i, 0
                    ev_f[ne] = g
                    ne += 1
                violated[i] = True
        if held:
            st[ST_HAS_HOLD] = 1
            u_hold[0], u_hold[1], u_hold[2] = uh
        if k % record_every == 0 or last:
            r_t[j] = t
            for e in range(npt):
                r_q[j, e] = q[e]
            for e in range(3):
                r_v[j, e] = xi[e]
                r_u[j, e] = uh[e] if held else u1[e]
            r_V[j] = out1[K.OUT_V]
            for i in range(l):
                r_g[j, i] = out1[og + i]
                r_h[j, i] = out1[og + l + i]
            r_status[j] = s1
            r_delta[j] = out1[K.OUT_DELTA] if qp else 0.0
            r_merr[j] = merr
            r_time[j] = (c1 - c0) * 1e-9
            p = K.reference_kernel(rc, rp, given, t, mc, small)[0]
            for e in range(npt):
                r_qref[j, e] = p[e]
            j += 1
        if last:
            return k, j, ne, RUN_DONE
        x, y = x_new, y_new
        _put(x_in, x, 9)
        _put(y_in, y, 3)
        k += 1
    return k, j, ne, CHUNK_DONE


@njit(cache=True)  # not @kernel: calls fused.qp_step (NRT)
def step_many(  # type: ignore[no-untyped-def]
    T, Q, V, OUT, ACT, codes,
    qp, ib, fb, qb, qc, lb, lc, ip, mp, rp, given, sc, spar, cpar, gp, A, b, f, qs, vs,
):  # fmt: skip
    """The compiled step at N states (``batch.step_batch``): rows buffer ``OUT[i]``, active set
    ``ACT[i]`` and ``codes[i]``, the status code (``STATUS_NAMES``) or -1 where the compiled
    step does not conclude (the caller takes the numpy path for those states)."""
    npt = Q.shape[1]
    for i in range(Q.shape[0]):
        for e in range(npt):
            qs[e] = Q[i, e]
        for e in range(3):
            vs[e] = V[i, e]
        codes[i] = _control(T[i], qs, vs, OUT[i], ACT[i], qp, ib, fb, qb, qc, lb, lc, ip, mp,
                            rp, given, sc, spar, cpar, gp, A, b, f)  # fmt: skip


def new_records(n: int, l: int, npt: int) -> dict[str, np.ndarray]:
    """Record arrays for ``n`` rows (``run_chunk``'s ``r_*``)."""
    return {
        "t": np.empty(n),
        "q": np.empty((n, npt)),
        "v": np.empty((n, 3)),
        "u": np.empty((n, 3)),
        "V": np.empty(n),
        "g": np.empty((n, l)),
        "h": np.empty((n, l)),
        "status": np.empty(n, dtype=np.int64),
        "delta": np.empty(n),
        "merr": np.empty(n),
        "time": np.empty(n),
        "qref": np.empty((n, npt)),
    }


class SimLoop:
    """The fixed arguments of :func:`run_chunk` for one compiled step (``FastStep``)."""

    def __init__(self, fast: Any) -> None:
        self.fast = fast
        self.qp = not fast.closed_form
        l = fast.l
        u8 = np.zeros(0, dtype=np.uint8)
        if self.qp:
            self.solve = (True, *fast.c_arrays())
            n_act = fast.l_qp
        else:
            self.solve = (False, np.zeros(F.I_SIZE, dtype=np.int64), np.zeros(1), u8, u8, u8, u8)
            n_act = 0
        self.kern = (fast.ip_nocheck, fast.mp, fast.rp, fast.sample, fast.sc, fast.spar,
                     fast.cpar, fast.gp, fast.A, fast.b, fast.f)  # fmt: skip
        self.work = (
            np.zeros(fast.nout), np.zeros(fast.nout), np.zeros(n_act, dtype=bool),
            np.zeros(n_act, dtype=bool), np.zeros(9), np.zeros(3),
        )  # fmt: skip
        self.l = l
        self.npt = 9 if fast.mcode == K.SO3 else 3

    def step_many(
        self, T: np.ndarray, Q: np.ndarray, V: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`step_many` at ``(T[i], Q[i], V[i])`` (float64; ``Q`` flat ``(N, 3 or 9)``):
        ``(OUT (N, nout), ACT (N, l), codes (N,))``."""
        self._clear_dropped()
        N = Q.shape[0]
        OUT = np.empty((N, self.fast.nout))
        ACT = np.zeros((N, self.work[2].size), dtype=bool)
        codes = np.empty(N, dtype=np.int64)
        qs, vs = self.work[4], self.work[5]
        kernel: Any = step_many  # a numba dispatcher (its signature is the kernel's)
        kernel(T, Q, V, OUT, ACT, codes, *self.solve, *self.kern, qs, vs)
        return OUT, ACT, codes

    def rows_of(self, OUT: np.ndarray) -> dict[str, np.ndarray]:
        """The batched :class:`~geocbf_spec.rows.Rows` fields of rows buffers ``OUT (N, nout)``
        (fresh arrays, as ``evaluate_rows`` gives them)."""
        l, N, o = self.l, OUT.shape[0], K.OUT_G

        def cols(a: int, w: int) -> np.ndarray:
            return np.ascontiguousarray(OUT[:, a : a + w])

        return {
            "V": OUT[:, K.OUT_V].copy(),
            "psi0": cols(K.OUT_PSI0, 3),
            "psi1": OUT[:, K.OUT_PSI1].copy(),
            "u_ff": cols(K.OUT_UFF, 3),
            "g": cols(o, l),
            "h": cols(o + l, l),
            "phi0": cols(o + 3 * l, 3 * l).reshape(N, l, 3),
            "phi1": cols(o + 2 * l, l),
            "e_q": cols(K.OUT_EQ, 3),
            "e_v": cols(K.OUT_EV, 3),
            "psi": OUT[:, K.OUT_PSI].copy(),
        }

    def _clear_dropped(self) -> None:
        ws = getattr(self.fast, "ws", None)
        if ws is not None and ws.any_dropped:  # a degenerate step's flags (as FastStep.run)
            ws.dropped.fill(False)
            ws.any_dropped = False

    def run(
        self, k0: int, k_end: int, n_steps: int, dt: float, hold: int, record_every: int,
        tols: tuple[float, float], x: np.ndarray, y: np.ndarray, u_hold: np.ndarray,
        st: np.ndarray, violated: np.ndarray,
    ) -> tuple[int, dict[str, np.ndarray], np.ndarray, np.ndarray, int]:  # fmt: skip
        """:func:`run_chunk` over ``k0 .. k_end - 1``: ``(k, records, ev_i, ev_f, code)``."""
        self._clear_dropped()
        n = k_end - k0
        rec = new_records(n // record_every + 2, self.l, self.npt)
        ev_i = np.empty((n + self.l + 1, 4), dtype=np.int64)  # rows [:n_events] are written
        ev_f = np.empty(n + self.l + 1)
        kernel: Any = run_chunk  # a numba dispatcher (its signature is the kernel's)
        k, j, ne, code = kernel(
            k0, k_end, n_steps, dt, hold, record_every, tols[0], tols[1],
            x, y, u_hold, st, violated, *self.solve, *self.kern, *self.work,
            rec["t"], rec["q"], rec["v"], rec["u"], rec["V"], rec["g"], rec["h"],
            rec["status"], rec["delta"], rec["merr"], rec["time"], rec["qref"], ev_i, ev_f,
        )  # fmt: skip
        return int(k), {name: a[:j] for name, a in rec.items()}, ev_i[:ne], ev_f[:ne], int(code)
