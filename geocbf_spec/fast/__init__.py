"""The compiled real-time path of :meth:`geocbf_spec.Controller.step` (see :mod:`.kernels`).

:func:`make_fast_step` packs a controller's numerical objects into flat arrays once;
:meth:`FastStep.c_step` then does a step in one compiled call of five arguments
(:func:`.fused.step_entry` around :func:`.fused.qp_step`: state check, rows, QP data, DAQP's C
solver through :mod:`.cdaqp`, the acceptance test and, for an infeasible QP, the fallback),
into one fresh buffer that the controller's ``StepResult`` reads lazily; :meth:`FastStep.run`
is the general compiled path (closed-form laws, inputs the entry does not take). Where the C
path is off (:func:`.cdaqp.state` says why) it does today's two compiled
calls around the backend's ``daqp.solve``. Before the solve it declines (returns None) on
anything unusual -- the controller then takes the reference numpy path, which owns every error
message; after the solve, anything the compiled code does not conclude is concluded by the
backend's own recovery code. So the two paths cannot disagree on anything but rounding
(``tests/test_fast_step.py``, ``tests/test_fast_cdaqp.py``).
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from ..compiler.daqp_backend import DaqpBackend
from ..compiler.qp import OPTIMAL, QPData, QPResult
from ..manifolds import R3, S2, SO3, Manifold
from ..manifolds.product import ProductManifold
from ..reference import ReferenceTrajectory, SignalFn
from ..rows import Reference, Rows
from ..tolerances import DEFAULT
from . import cdaqp
from . import kernels as K

__all__ = [
    "FastStep",
    "StepOutput",
    "fast_support",
    "make_fast_step",
    "manifold_support",
    "motion_params",
]

KINDS = {
    "clf_qp": K.KIND_CLF_QP,
    "clf_cbf_qp": K.KIND_CLF_CBF_QP,
    "safety_filter": K.KIND_SAFETY_FILTER,
    "geometric_pd": K.KIND_PD,
    "clf_min_norm": K.KIND_MIN_NORM,
}
_STATUS = ("infeasible_fallback", "infeasible_fallback", "optimal", "saturated")  # closed form
_QP_STATUS = ("optimal", "infeasible_fallback")  # fused.ST_* (QP steps concluded compiled)
_F64 = np.dtype(np.float64)
_new = object.__new__
_empty = np.empty
_clock = time.perf_counter


def manifold_params(man: Manifold) -> tuple[int, np.ndarray] | None:
    # exact types: a subclass may override a primitive the kernel would not see
    if type(man) is R3:
        return K.R3, np.array([man.mass, *man.gravity], dtype=float)
    if type(man) is S2:
        return K.S2, np.array([man.mass, man.length, man.gravity], dtype=float)
    if type(man) is SO3:
        flow = [1.0 if man.lie_group_flow else 0.0]  # kernels.MP_LIE_FLOW
        return K.SO3, np.concatenate([man.J.ravel(), man.J_inv.ravel(), man.mgrho, flow])
    return None


def _signal(s: SignalFn) -> list[float]:
    out = [s.offset, s.rate, float(len(s.amplitudes))]
    for A, w, p in zip(s.amplitudes, s.frequencies, s.phases, strict=True):
        out += [A, w, p]
    return out


def _flat(x: Any) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


def _reference_params(ref: ReferenceTrajectory) -> tuple[int, np.ndarray]:
    fam = ref.family
    name, parts = fam if fam is not None else ("given", ())
    if name == "constant":
        code, vals = K.REF_CONSTANT, _flat(parts[0])
    elif name == "sines":
        code, vals = K.REF_SINES, [x for s in parts for x in _signal(s)]
    elif name == "spherical":
        code, vals = K.REF_SPHERICAL, _signal(parts[0]) + _signal(parts[1]) + _flat(parts[2])
    elif name == "zyx":
        code, vals = K.REF_ZYX, [x for s in parts[:3] for x in _signal(s)] + _flat(parts[3])
    elif name == "spin":
        code, vals = K.REF_SPIN, _flat(parts[0]) + _flat(parts[1])
    else:
        code, vals = K.REF_GIVEN, []
    return code, np.array(vals + [0.0] * 12, dtype=float)  # padding: reads never run off


def motion_params(traj: Any) -> list[float] | None:
    """``[reference code, *parameters]`` of a moving centre's or direction's trajectory for a
    shape's kernel row (``Shape.kernel_params``); None for a user-made trajectory (no family:
    the kernel cannot evaluate it)."""
    if getattr(traj, "family", None) is None:
        return None
    code, rp = _reference_params(traj)
    if code == K.REF_GIVEN:  # a family the kernel does not know
        return None
    return [float(code), *rp.tolist()]


def shape_rows(cs: Any) -> tuple[np.ndarray, np.ndarray] | list[str]:
    """``(sc (l,), spar (l, w))`` of a constraint set from its shapes' ``kernel_params``, in the
    user's order; or the descriptions of the blocks the kernel does not compute."""
    l = cs.size
    parts, missing = [], []
    for blk in cs.blocks:
        kp = blk.shape.kernel_params()
        if kp is None:
            missing.append(blk.shape.name + (" (moving)" if blk.shape.moving else ""))
            continue
        codes, rows = np.asarray(kp[0], dtype=np.int64), np.asarray(kp[1], dtype=float)
        k = blk.shape.size
        if (
            codes.shape != (k,)
            or rows.ndim != 2
            or rows.shape[0] != k
            or not ((codes >= 0) & (codes < len(K.SHAPE_WIDTHS))).all()
            or rows.shape[1] < max((K.SHAPE_WIDTHS[c] for c in codes), default=0)
            or not np.isfinite(rows).all()
        ):
            missing.append(blk.shape.name + " (malformed kernel parameters)")
            continue
        parts.append((blk.index, codes, rows))
    if missing:
        return sorted(set(missing))
    w = max([r.shape[1] for _, _, r in parts] + [1])
    sc = np.zeros(l, dtype=np.int64)
    spar = np.zeros((l, w))
    for idx, codes, rows in parts:
        sc[idx] = codes
        spar[idx, : rows.shape[1]] = rows
    return sc, spar


class FastStep:
    """Flat arrays of one controller and the compiled step around its DAQP workspace.

    Build it with :func:`make_fast_step`; see :mod:`geocbf_spec.fast.kernels` for the layouts.
    """

    def __init__(self, ctrl: Any, mcode: int, mp: np.ndarray) -> None:
        # ctrl is a geocbf_spec.Controller (not imported: the controller builds this module's
        # objects, never the other way round)
        manifold, constraints, clf = ctrl.manifold, ctrl.constraints, ctrl.clf
        reference, bounds, tol, backend = ctrl.reference, ctrl.bounds, ctrl.tol, ctrl.qp_backend
        self.point_shape = manifold.point_shape
        self.bounds = bounds
        self.reference = reference
        self.l = l = constraints.size
        rcode, self.rp = _reference_params(reference)
        self.given = rcode == K.REF_GIVEN
        self.rcode, self.mcode = rcode, mcode
        self.sample = np.zeros(15)
        self.mp = mp
        ip = np.zeros(K.IP_SIZE, dtype=np.int64)
        ip[K.IP_MANIFOLD] = mcode
        ip[K.IP_REFERENCE] = rcode
        ip[K.IP_KIND] = KINDS[ctrl.kind]
        ip[K.IP_BOUNDS] = bounds is not None
        ip[K.IP_L] = l
        self.ip_check = ip.copy()
        self.ip_check[K.IP_CHECK] = 1
        self.ip_nocheck = ip
        gp = np.zeros(K.GP_SIZE)
        gp[K.GP_ALPHA], gp[K.GP_EPS], gp[K.GP_ETA] = clf.alpha, clf.eps, clf.eta
        gp[K.GP_KP], gp[K.GP_KD] = ctrl.kp, ctrl.kd
        gp[K.GP_STATE_TOL] = tol.state_manifold
        gp[K.GP_DEGENERATE] = tol.degenerate_row
        gp[K.GP_SMALL_ANGLE] = DEFAULT.small_angle  # what lie.exp_so3 (the reference) uses
        self._small = float(DEFAULT.small_angle)
        if bounds is not None:
            gp[K.GP_LOWER : K.GP_LOWER + 3] = bounds[0]
            gp[K.GP_UPPER : K.GP_UPPER + 3] = bounds[1]
        gp[K.GP_NEG_H : K.GP_NEG_H + 9] = (-ctrl.H).ravel()
        self.gp = gp
        packed = shape_rows(constraints)
        assert not isinstance(packed, list)  # make_fast_step asked fast_support first
        self.sc, self.spar = packed
        self.sw = int(np.shape(self.spar)[-1])  # width of a shape parameter row
        cpar = np.zeros((l, 2))
        cpar[:, 0], cpar[:, 1] = constraints.gamma, constraints.mu
        self.cpar = cpar
        gp[K.GP_H_INV : K.GP_H_INV + 9] = ctrl.H_inv.ravel()
        gp[K.GP_CLF_DEGENERATE] = DEFAULT.clf_degenerate  # what min_norm_feedback uses
        self.closed_form = backend is None
        self.c_path = False  # set by _pack_c (QP kinds, the C path available)
        self.no_active = np.zeros(l, dtype=bool)
        self.nout = K.out_size(l)
        self.spans = (K.OUT_U, K.OUT_FB, manifold.input_dim, K.OUT_DELTA, K.OUT_FEASIBLE)
        """Where a one-call step's buffer holds ``u`` and ``v`` (offsets, length), ``delta``
        and ``feasible`` (what a lean :class:`~geocbf_spec.controller.StepResult` reads)."""
        o = K.OUT_G
        self._sl = (
            slice(K.OUT_PSI0, K.OUT_PSI0 + 3),
            slice(K.OUT_UFF, K.OUT_UFF + 3),
            slice(o, o + l),
            slice(o + l, o + 2 * l),
            slice(o + 3 * l, o + 6 * l),
            slice(o + 2 * l, o + 3 * l),
            slice(K.OUT_EQ, K.OUT_EQ + 3),
            slice(K.OUT_EV, K.OUT_EV + 3),
        )
        if backend is None:  # closed-form law: no QP arrays
            self.A, self.b, self.f = np.zeros((0, 4)), np.zeros(0), np.zeros(0)
            self._bind()
            return
        self.backend = backend
        ws = backend.ws
        self.ws = ws
        self.A, self.b, self.f = ws.A, ws.b, ws.f
        self.l_qp = ws.l
        self.has_clf = bool(ws.has_clf)
        ap = np.zeros(K.AP_SIZE)
        ap[K.AP_SF] = float(ws.sf)
        ap[K.AP_LAM_MAX] = ws.lam_max
        ap[K.AP_I_CBF] = ws.i_cbf
        ap[K.AP_L] = ws.l
        ap[K.AP_NEG_ACTIVE] = -ws.qtol.active
        ap[K.AP_RES_TOL] = tol.qp_residual
        ap[K.AP_KKT_TOL] = tol.qp_optimality
        self.ap = ap
        fns = cdaqp.state()[0] if C_PATH[0] else None
        if fns is not None:
            self._pack_c(ws, backend, ctrl.fallback, fns)
        self._bind()

    def _pack_c(self, ws: Any, backend: DaqpBackend, fallback: str, fns: dict[str, int]) -> None:
        """Everything :func:`.fused.qp_step` reads, in one int64 and one float64 array."""
        from . import fused as F

        qt = ws.qtol
        ap = np.concatenate([self.ap, [qt.feasible, qt.lv_margin, qt.active]])
        n, M, mlp = ws.n, ws.M, ws.lp_A.shape[0]
        blocks = {
            "mp": self.mp, "rp": self.rp, "given": self.sample, "spar": self.spar.ravel(),
            "cpar": self.cpar.ravel(), "gp": self.gp, "ap": ap, "xq": np.zeros(n),
            "lamq": np.zeros(M), "xl": np.zeros(4), "laml": np.zeros(mlp),
            "resq": np.zeros(F.RES_SLOTS), "resl": np.zeros(F.RES_SLOTS), "first": np.zeros(2),
            "gs": np.zeros(4), "qs": np.zeros(12),
        }  # fmt: skip
        offs, o = {}, 0
        for name, a in blocks.items():
            offs[name] = o
            o += a.size
        fb = np.zeros(o)
        views = {}
        for name, a in blocks.items():
            views[name] = fb[offs[name] : offs[name] + a.size]
            views[name][:] = a
        # the kernels' fixed arrays become views of fb (what both paths read)
        self.mp, self.rp, self.sample, self.gp = (
            views["mp"],
            views["rp"],
            views["given"],
            views["gp"],
        )
        self.spar = views["spar"].reshape(self.spar.shape)
        self.cpar = views["cpar"].reshape(self.cpar.shape)
        settings = cdaqp.make_settings(fns, backend.primal_tol, backend.iter_limit)
        fn = fns["daqp_quadprog"]
        (qb, qc, q_args), (lb, lc, l_args) = ws.solver_buffers()
        self._cq = cdaqp.CSolver(
            fn, settings, q_args, views["xq"], views["lamq"], views["resq"].view(np.int64),
            workspace=fns,
        )  # fmt: skip
        self._cl = cdaqp.CSolver(
            fn, settings, l_args, views["xl"], views["laml"], views["resl"].view(np.int64),
            workspace=fns,
        )  # fmt: skip
        self._first = views["first"]
        ib = np.zeros(F.I_SIZE + self.l, dtype=np.int64)
        ib[: K.IP_SIZE] = self.ip_nocheck
        ib[F.I_SIZE :] = self.sc
        ib[F.I_SW] = self.sw
        for i, name in (
            (F.I_MP, "mp"), (F.I_RP, "rp"), (F.I_GIVEN, "given"), (F.I_SPAR, "spar"),
            (F.I_CPAR, "cpar"), (F.I_GP, "gp"), (F.I_AP, "ap"), (F.I_XQ, "xq"),
            (F.I_LAMQ, "lamq"), (F.I_XL, "xl"), (F.I_LAML, "laml"), (F.I_RESQ, "resq"),
            (F.I_RESL, "resl"), (F.I_FIRST, "first"), (F.I_GS, "gs"), (F.I_QS, "qs"),
        ):  # fmt: skip
            ib[i] = offs[name]
        for i, buf, a in (
            (F.I_P, qb, ws.P), (F.I_F, qb, ws.f), (F.I_A, qb, ws.A), (F.I_B, qb, ws.b),
            (F.I_LPA, lb, ws.lp_A), (F.I_LPB, lb, ws.lp_b), (F.I_LPF, lb, ws.lp_f),
        ):  # fmt: skip
            off = a.ctypes.data - buf.ctypes.data
            if not (0 <= off and off + a.nbytes <= buf.nbytes and a.flags.c_contiguous):
                return  # not the workspace layout this was written for: today's path
            ib[i] = off
        ib[F.I_N], ib[F.I_M], ib[F.I_MLP], ib[F.I_L] = n, M, mlp, ws.l
        ib[F.I_ICBF], ib[F.I_MB], ib[F.I_CLF] = ws.i_cbf, ws.mb, ws.has_clf
        ib[F.I_LV] = fallback == "least_violation"
        ib[F.I_LPICBF] = ws.lp_i_cbf
        ib[F.I_NMP], ib[F.I_NRP] = self.mp.size, self.rp.size
        ib[F.I_CQ : F.I_CQ + cdaqp.ADDR_SIZE] = self._cq.waddr
        ib[F.I_CL : F.I_CL + cdaqp.ADDR_SIZE] = self._cl.waddr
        # the entry points rebuild fb and the workspace buffers from these (this object keeps
        # them alive: self._fb, self._bufs)
        for k, a in enumerate((fb, qb, qc, lb, lc)):
            if not (a.flags.carray and a.dtype in (np.float64, np.uint8)):
                return  # not the layout the entry points were written for: today's path
            ib[F.I_ADDR + k] = a.ctypes.data
            ib[F.I_ADDR + 5 + k] = a.size
        ps = self.point_shape
        ib[F.I_QNDIM], ib[F.I_Q0], ib[F.I_Q1] = len(ps), ps[0], ps[-1]
        ib[F.I_NOUT] = self.nout
        ib[F.I_BODY] = F.body_address()  # the compiled body the entries call (0: not yet)
        ib[F.I_INF] = F.infeasible_address(make=False)  # 0 until an infeasible step needs it
        self._act = np.zeros(max(ws.l, 1), dtype=bool)  # step_entry's scratch active set
        ib[F.I_ACT] = self._act.ctypes.data
        self._ib_nocheck = ib
        self._ib_check = ib.copy()
        self._ib_check[K.IP_CHECK] = 1
        # the entries take ``ib`` by address (this object keeps both arrays alive)
        self._iba_nocheck = int(ib.ctypes.data)
        self._iba_check = int(self._ib_check.ctypes.data)
        self._fb = fb
        self._bufs = (qb, qc, lb, lc)
        self._qp_kernel = F.qp_step
        self._handoff = F.HANDOFF
        # the entries (read at each call): the compiled one once it is prepared, else the
        # first call's, which compiles it (fused.prepare: not for a controller never stepped)
        ready = ib[F.I_BODY] != 0
        self.step_entry = F.step_entry if ready else self._first_entry
        self.into_entry = F.into_entry if ready else self._first_entry
        self._any_layouts = F.any_layouts
        self._i_inf = F.I_INF
        self._ok_infeasible = F.OK_INFEASIBLE
        # rows buffer, then the active set as bools (float64 slots viewed as bytes)
        self.n_res = self.nout + (self.l + 7) // 8
        self.c_path = True

    def sim_loop(self) -> Any:
        """The compiled closed loop of :func:`geocbf_spec.simulate` on this step
        (:class:`.simloop.SimLoop`), or None where it does not apply: a user-made reference
        (sampled in Python), a QP kind off the C path, no compiled loop here."""
        from . import simloop

        if not (simloop.AVAILABLE and simloop.ENABLED[0]) or self.given:
            return None
        if not self.closed_form and not (self.c_path and self.backend.solves_through_daqp()):
            return None
        loop = self.__dict__.get("_sim_loop")
        if loop is None:
            loop = self._sim_loop = simloop.SimLoop(self)
        return loop

    def c_arrays(self) -> tuple[np.ndarray, ...]:
        """``(ib, fb, qb, qc, lb, lc)`` of :func:`.fused.qp_step` without the state check (the
        C path only): what a compiled loop passes to it at each step."""
        return (self._ib_nocheck, self._fb, *self._bufs)

    def reference_sample(self, t: float) -> Reference | None:
        """The compiled reference sample at ``t`` (None for a user-made reference)."""
        if self.given:
            return None
        p, xi, a = K.reference_kernel(self.rcode, self.rp, self.sample, t, self.mcode, self._small)
        P = np.array(p).reshape(3, 3) if self.mcode == K.SO3 else np.array(p[:3])
        return Reference(P, np.array(xi), np.array(a))

    def acceleration(self, q: Any, v: Any, u: Any) -> np.ndarray | None:
        """Compiled ``a0(q, v) + B(q) u`` (None unless float64 arrays of the right shapes)."""
        if (
            type(q) is not np.ndarray
            or type(v) is not np.ndarray
            or type(u) is not np.ndarray
            or q.dtype != _F64
            or v.dtype != _F64
            or u.dtype != _F64
            or q.shape != self.point_shape
            or v.shape != (3,)
            or u.shape != (3,)
        ):
            return None
        # one compiled specialisation: C-contiguous, aligned, writable (see ``run``)
        if not q.flags.carray:
            q = q.copy()
        if not v.flags.carray:
            v = v.copy()
        if not u.flags.carray:
            u = u.copy()
        return K.accel_kernel(q.reshape(9) if q.ndim == 2 else q, v, u, self.ip_check, self.mp)

    def _bind(self) -> None:
        # the kernel's fixed arguments, bound once (14 attribute lookups per step otherwise)
        fixed = (self.mp, self.rp, self.sample, self.sc, self.spar, self.cpar, self.gp)
        qp = (self.A, self.b, self.f)
        self._args_check = (self.ip_check, *fixed, *qp)
        self._args_nocheck = (self.ip_nocheck, *fixed, *qp)
        self._kernel = K.step_kernel
        self._alloc = np.empty  # a fresh rows buffer per step (tests poison it with NaN)

    def _kernel_inputs(self, t: float, q: Any, v: Any) -> tuple[Any, Any] | None:
        """``(q, v)`` as the kernels take them (flat, C-contiguous float64), with a user-made
        reference sampled into ``self.sample``; None when the shapes do not fit the kernel."""
        if q.shape != self.point_shape or v.shape != (3,):
            return None
        # One compiled specialisation, not one per layout: numba types read-only, unaligned
        # and non-contiguous arrays apart (each a new compilation on first use); ``carray`` is
        # C-contiguous + aligned + writable. A copy of 3 or 9 numbers costs ~0.2 us.
        if not q.flags.carray:
            q = q.copy()
        if not v.flags.carray:
            v = v.copy()
        if q.ndim == 2:
            q = q.reshape(9)
        if self.given:
            self._sample_given(t)
        return q, v

    def run(self, t: float, q: Any, v: Any, check: bool, t0: float) -> tuple[Any, ...] | None:
        """One step: ``(rows, v_feedback, delta, status, feasible, active)``, or None.

        ``q`` and ``v`` are float64 arrays (:meth:`Controller.step
        <geocbf_spec.controller.Controller.step>` converts lists, tuples and other real dtypes).
        None means "take the reference path" (nothing was solved yet): a misshapen input, a
        state off the manifold (``check``), a degenerate CBF row or non-finite data. A solve
        the compiled acceptance test does not pass is handed to the backend's
        :meth:`~geocbf_spec.compiler.qp.QPBackendBase.conclude` (statuses and fallbacks live
        there only).
        """
        if self.c_path and self.backend.solves_through_daqp() and self._any_layouts(q, v):
            return self._entry_run(t, q, v, check, t0)  # the entry takes this layout from now
        qv = self._kernel_inputs(t, q, v)
        if qv is None:
            return None
        q, v = qv
        out = self._alloc(self.nout)
        if self.c_path and self.backend.solves_through_daqp():
            ws = self.ws
            if ws.any_dropped:  # flags of a degenerate step on the reference path: none here
                ws.dropped.fill(False)
                ws.any_dropped = False
            return self._run_c(t, q, v, check, t0, out, np.empty(self.l_qp, dtype=bool))
        code = self._kernel(t, q, v, out, *(self._args_check if check else self._args_nocheck))
        if code != K.OK:
            return None
        if self.closed_form:
            feasible = out[K.OUT_FEASIBLE] != 0.0
            status = _STATUS[2 * feasible + (out[K.OUT_SATURATED] != 0.0)]
            fb = out[K.OUT_FB : K.OUT_FB + 3]
            return self._rows(out), fb, 0.0, status, bool(feasible), self.no_active
        ws = self.ws
        if ws.any_dropped:  # flags of a degenerate step on the reference path: none here
            ws.dropped.fill(False)
            ws.any_dropped = False
        rows = self._rows(out)
        backend = self.backend
        try:
            solved = backend.solve_loaded()  # through the backend: one place talks to the solver
        except Exception as exc:
            ws.data = self.qp_data(out)
            return self._concluded(rows, backend.conclude_exception(exc, t0))
        if type(solved) is tuple and len(solved) == 5:
            x: Any = solved[0]
            mu, outcome = solved[1], solved[2]
        else:  # not even the backend's tuple: conclude() says so
            x = mu = outcome = None
        active = np.empty(self.l_qp, dtype=bool)
        if outcome != OPTIMAL or not self._accept(x, mu, active):
            ws.data = self.qp_data(out)  # what the recovery reads (delta of a fallback v)
            return self._concluded(rows, backend.conclude(solved, t0))
        if self.l_qp == 0:
            active = self.no_active
        return rows, x[:3], float(x[3]) if self.has_clf else 0.0, "optimal", True, active

    def _run_c(
        self, t: float, q: np.ndarray, v: np.ndarray, check: bool, t0: float, out: np.ndarray,
        active: np.ndarray,
    ) -> tuple[Any, ...] | None:  # fmt: skip
        """``run`` on the C path: one compiled call; a HANDOFF goes to ``backend.conclude``."""
        ib = self._ib_check if check else self._ib_nocheck
        code = self._qp_kernel(t, q, v, out, active, ib, self._fb, *self._bufs)
        if code == K.OK:
            return self._from_buffer(out, self._rows(out), active if self.l_qp else self.no_active)
        if code != self._handoff:
            return None  # declined before solving: the reference path decides
        return self._handed_over(out, t0)

    @property
    def lean(self) -> Any:
        """:meth:`c_step` where the C path is on (the controller's one-call step), else None."""
        return self.c_step if self.c_path else None

    @property
    def direct(self) -> tuple[FastStep, int, int, Any] | None:
        """What :meth:`c_step` uses, bound once for the controller's hot paths (``step``,
        ``step_into``): ``(self, ib_nocheck, ib_check, solves_through_daqp)``, the ``ib``
        arrays by address and the backend's bound method, asked before every call (a replaced
        solver solves instead); None where the one-call step needs Python per step (a
        user-made reference is sampled first) or the C path is off. The caller does what
        :meth:`c_step` does: ask ``solves_through_daqp``, then call :attr:`step_entry` or
        :attr:`into_entry` (read at each call) with the address; -1 for a TypeError."""
        if not self.c_path or self.given:
            return None
        return (self, self._iba_nocheck, self._iba_check, self.backend.solves_through_daqp)

    def c_step(
        self, t: float, q: np.ndarray, v: np.ndarray, out: np.ndarray, check: bool,
        into: bool = False,
    ) -> int:  # fmt: skip
        """:meth:`Controller.step <geocbf_spec.controller.Controller.step>` on the C path: one
        compiled call of five arguments (:func:`.fused.step_entry`) into ``out`` (``n_res``
        entries: the rows buffer, then the active set as bools, :meth:`active_of`).

        Returns ``kernels.OK`` (concluded optimal), ``fused.OK_INFEASIBLE`` (a fallback
        concluded in compiled code), ``fused.HANDOFF`` (solved; :meth:`handed_over` concludes),
        or any other code: nothing was solved, the general path decides (the C path off or a
        replaced solver: -1; a declined state or shape). ``q`` and ``v`` are float64 arrays of
        any layout (the entry copies what is not C-contiguous writable; another ndim is a
        TypeError of the entry, never a new compilation: -1). With ``into``, ``out`` is a
        ``StepOutput``'s buffer: the rows buffer, then its ``active`` array as bytes
        (:func:`.fused.into_entry`).
        """
        if not self.backend.solves_through_daqp():  # a replaced solver: it solves instead
            return -1
        if self.given:
            self._sample_given(t)
        ib = self._iba_check if check else self._iba_nocheck
        entry = self.into_entry if into else self.step_entry
        try:
            return entry(t, q, v, out, ib)  # type: ignore[no-any-return]
        except TypeError:  # not a float64 array of 1 or 2 dimensions: the general path decides
            if not self._any_layouts(q, v):  # or of a layout the entry now compiles (once)
                return -1
        try:
            return entry(t, q, v, out, ib)  # type: ignore[no-any-return]
        except TypeError:
            return -1

    def _first_entry(self, t: float, q: Any, v: Any, out: np.ndarray, iba: int) -> int:
        """:attr:`step_entry` and :attr:`into_entry` until the first call: compile the entry
        and its body (``fused.prepare``, or load them from numba's cache), give the body's
        address to both ``ib`` arrays, become the compiled entry and call it."""
        from . import fused as F

        addr = F.prepare()
        self._ib_nocheck[F.I_BODY] = self._ib_check[F.I_BODY] = addr
        if self.step_entry == self._first_entry:
            self.step_entry = F.step_entry
        if self.into_entry == self._first_entry:
            self.into_entry = F.into_entry
        return F.step_entry(t, q, v, out, iba)  # type: ignore[no-any-return]

    def _entry_run(
        self, t: float, q: Any, v: Any, check: bool, t0: float
    ) -> tuple[Any, ...] | None:
        """:meth:`run` through the one-call entry (:meth:`c_step`), as the controller's direct
        path concludes it: the first input of a layout the entry compiles on first use
        (:func:`.fused.any_layouts`) declined there, and is taken here."""
        out = np.empty(self.n_res)
        code = self.c_step(t, q, v, out, check)
        if code == K.OK or code == self._ok_infeasible:
            return self._from_buffer(out, self.rows_of(out), self.active_of(out))
        if code == self._handoff:
            return self.handed_over(out, t0)
        return None  # declined before solving: the reference path decides

    def handed_over(self, out: np.ndarray, t0: float) -> tuple[Any, ...]:
        """The backend's conclusion of a HANDOFF of the compiled call (``out`` its buffer):
        ``(rows, v_feedback, delta, status, feasible, active)``."""
        ws = self.ws
        if ws.any_dropped:  # flags of a degenerate step on the reference path: none here
            ws.dropped.fill(False)
            ws.any_dropped = False
        if self._first[0] == -1 and self._ib_nocheck[self._i_inf] == 0:
            done = self._first_infeasible(out)
            if done is not None:
                return done
        return self._handed_over(out, t0)

    def _first_infeasible(self, out: np.ndarray) -> tuple[Any, ...] | None:
        """The first infeasible QP of the one-call entry: its compiled body hands it over
        while the infeasible conclusion is not compiled (``fused.infeasible_address``: ~2 s
        of a cold first step, compiled when first needed). Compile it now, give its address
        to both ``ib`` arrays (every later step concludes in the body) and conclude this step
        with it, from the buffers the step left (the workspace holds its QP): what the body
        would have returned, or None (a HANDOFF of the conclusion: the backend decides)."""
        from . import fused as F

        addr = F.infeasible_address()
        if addr == 0:
            return None
        self._ib_nocheck[self._i_inf] = self._ib_check[self._i_inf] = addr
        oa = int(out.ctypes.data)
        if F.conclude_infeasible(oa, oa + 8 * self.nout, self._iba_nocheck) != K.OK:
            return None
        active = self.active_of(out)
        active[self.ws.l :] = False  # rows the QP has none of (clf_qp), as the entry writes
        return self._from_buffer(out, self._rows(out), active)

    @staticmethod
    def _from_buffer(out: np.ndarray, rows: Any, active: np.ndarray) -> tuple[Any, ...]:
        """``(rows, v_feedback, delta, status, feasible, active)`` of a step the compiled
        code concluded, read from its buffer ``out``."""
        return (
            rows,
            out[K.OUT_FB : K.OUT_FB + 3],
            float(out[K.OUT_DELTA]),
            _QP_STATUS[int(out[K.OUT_STATUS])],
            bool(out[K.OUT_FEASIBLE] != 0.0),
            active,
        )

    def _handed_over(self, out: np.ndarray, t0: float) -> tuple[Any, ...]:
        rows = self._rows(out)
        self.ws.data = self.qp_data(out)  # what the recovery reads (delta of a fallback v)
        flag, iters = int(self._first[0]), int(self._first[1])
        solved = self.backend.answer(self._cq.x.copy(), self._cq.lam.copy(), flag, iters)
        return self._concluded(rows, self.backend.conclude(solved, t0))

    def solves_through_daqp(self) -> bool:
        """Whether the C call may stand in for the backend's solve (C path packed, and the
        backend's ``solves_through_daqp``: no replaced solver)."""
        return self.c_path and self.backend.solves_through_daqp()

    def _sample_given(self, t: float) -> None:
        ref = self.reference(t)
        s = self.sample
        s[: ref.p.size] = ref.p.ravel()
        s[9:12] = ref.xi
        s[12:15] = ref.a

    def run_into(self, res: StepOutput, t: float, q: Any, v: Any, check: bool, t0: float) -> bool:
        """:meth:`run` writing into ``res`` (no arrays allocated); False: use ``step`` instead.

        True only for a step concluded in compiled code (C path, or a closed-form law); anything
        else (a declined input, a HANDOFF, the C path off) returns False before writing, and
        :meth:`Controller.step_into <geocbf_spec.controller.Controller.step_into>` copies the
        result of ``step``.
        """
        if res.owner is not self:
            return False
        out = res.buffer
        if self.closed_form:
            qv = self._kernel_inputs(t, q, v)
            if qv is None:
                return False
            q, v = qv
            code = self._kernel(t, q, v, out, *(self._args_check if check else self._args_nocheck))
            if code != K.OK:
                return False
            feasible = out[K.OUT_FEASIBLE] != 0.0
            res.status = _STATUS[2 * feasible + (out[K.OUT_SATURATED] != 0.0)]
            res.delta = 0.0
            res.feasible = bool(feasible)
            res.solve_time = time.perf_counter() - t0
            return True
        if not self.c_path:
            return False
        code = self.c_step(t, q, v, out, check, into=True)
        if code == 0:  # kernels.OK: optimal
            res.status = "optimal"
        elif code == self._ok_infeasible:
            res.status = "infeasible_fallback"
        else:
            return False  # declined, or a HANDOFF: step() concludes (nothing was written out)
        res.delta = float(out[K.OUT_DELTA])
        res.feasible = code == 0
        res.solve_time = _clock() - t0
        return True

    def _accept(self, x: Any, mu: Any, active: np.ndarray) -> bool:
        ws = self.ws
        # the kernel does not bounds-check: a solver answer of the wrong shape is not accepted
        if type(x) is not np.ndarray or x.shape != (ws.n,) or x.dtype != _F64:
            return False
        if type(mu) is not np.ndarray or mu.shape != (ws.M,) or mu.dtype != _F64:
            return False
        try:
            return bool(K.accept_kernel(x, mu, ws.P, ws.A, ws.b, ws.f, self.ap, active))
        except Exception:  # not float arrays of the right shape: the backend's checks decide
            return False

    def active_of(self, out: np.ndarray) -> np.ndarray:
        """The ``(l,)`` bool active set of a one-call step's buffer (a view of it)."""
        return out[self.nout : self.nout + (self.l + 7) // 8].view(np.bool_)[: self.l]

    def rows_of(self, out: np.ndarray) -> Rows:
        """The :class:`~geocbf_spec.rows.Rows` of a rows buffer (views of it)."""
        return self._rows(out)

    def _rows(self, out: np.ndarray) -> Rows:
        sl = self._sl
        # Rows is frozen: its __init__ costs ~1.9 us through object.__setattr__; filling the
        # instance dict directly gives the same object in ~0.6 us
        rows = _new(Rows)
        d = rows.__dict__
        d["V"] = out[K.OUT_V]
        d["psi0"] = out[sl[0]]
        d["psi1"] = out[K.OUT_PSI1]
        d["u_ff"] = out[sl[1]]
        d["g"] = out[sl[2]]
        d["h"] = out[sl[3]]
        d["phi0"] = out[sl[4]].reshape(self.l, 3)
        d["phi1"] = out[sl[5]]
        d["e_q"] = out[sl[6]]
        d["e_v"] = out[sl[7]]
        d["psi"] = out[K.OUT_PSI]
        return rows

    def _concluded(self, rows: Rows, res: QPResult) -> tuple[Any, ...]:
        active = res.active if self.l_qp else self.no_active
        return rows, res.v, float(res.delta), res.status, res.feasible, active

    def qp_data(self, out: np.ndarray) -> QPData:
        """The :class:`QPData` of a rows buffer (what the reference path would hand the QP)."""
        l = self.l
        u_ff = out[K.OUT_UFF : K.OUT_UFF + 3]
        lower = upper = None
        if self.bounds is not None:
            lower, upper = self.bounds[0] - u_ff, self.bounds[1] - u_ff
        o = K.OUT_G
        return QPData(
            psi0=out[K.OUT_PSI0 : K.OUT_PSI0 + 3],
            c=float(out[K.OUT_C]),
            phi0=out[o + 3 * l : o + 6 * l].reshape(l, 3),
            d=out[o + 6 * l : o + 7 * l],
            lower=lower,
            upper=upper,
            v_ref=out[K.OUT_VREF : K.OUT_VREF + 3],
        )


def manifold_support(man: Manifold) -> str | None:
    """Why the compiled step has no kernel for the manifold ``man`` (None: it has one).

    The kernels cover R3, S2 and SO3 (exact types), and products of them (SE3 included) through
    :mod:`.product`; any other manifold runs on the reference numpy path."""
    if manifold_params(man) is not None:
        return None
    if isinstance(man, ProductManifold):  # issue 14: products have their own step (product.py)
        from .product import manifold_reason

        return manifold_reason(man)
    return (
        f"the compiled step has kernels for R3, S2 and SO3 only, not for {man!r} (input "
        f"dimension {man.input_dim}): this controller runs on the numpy path"
    )


def is_product_set(cs: Any) -> bool:
    """Whether a constraint set holds product blocks (``OnBody``, ``Separation``). Here rather
    than in :mod:`.product`, so that a single body's controller never imports that module (its
    entry point compiles when the module is imported: 13 s of a cold first step)."""
    from ..shapes.product import OnBody, Separation

    return any(type(b.shape) in (OnBody, Separation) for b in cs.blocks)


def fast_support(cs: Any) -> str | None:
    """Why the compiled step does not take the constraint set ``cs`` (None: it does).

    The kernel computes the rows of every shape whose :meth:`Shape.kernel_params
    <geocbf_spec.shapes.base.Shape.kernel_params>` gives its parameters (the built-in shapes,
    fixed or moving along a built-in reference family); any other block (a user-made shape or
    trajectory, a subclass) runs on the reference numpy path, which is generic over shapes.
    """
    if is_product_set(cs):  # issue 14: constraints of a product (product.py)
        from .product import constraints_reason  # imported (and compiled) for products only

        return constraints_reason(cs)
    packed = shape_rows(cs)
    if not isinstance(packed, list):
        return None
    return (
        "the compiled step does not compute "
        f"{', '.join(packed)} constraints (a user-made shape, subclass or trajectory): "
        "this constraint set runs on the numpy path"
    )


class StepOutput:
    """Preallocated result of :meth:`Controller.step_into <geocbf_spec.Controller.step_into>`.

    Make it once with :meth:`Controller.step_output <geocbf_spec.Controller.step_output>`;
    every ``step_into`` overwrites it. ``u``, ``v`` (3,) and ``active`` (l,) are arrays that
    keep their identity (``u`` and ``v`` are views of ``buffer``, the compiled step's rows
    buffer); ``delta``, ``status``, ``feasible`` and ``solve_time`` are as in
    :class:`~geocbf_spec.controller.StepResult`. Copy what you keep: the next step overwrites it.
    """

    __slots__ = ("_active", "_buffer", "_owner", "_u", "_v", "delta", "feasible", "solve_time",
                 "status")  # fmt: skip

    def __init__(self, owner: FastStep | None, n_active: int, nout: int) -> None:
        self._owner = owner
        # the rows buffer, then the active set as bools (``fused.into_entry`` writes both)
        nb = (n_active + 7) // 8
        self._buffer = np.zeros(nout + nb)
        self._u = self._buffer[K.OUT_U : K.OUT_U + 3]
        self._v = self._buffer[K.OUT_FB : K.OUT_FB + 3]
        self._active = self._buffer[nout : nout + nb].view(np.bool_)[:n_active]
        self.delta = 0.0
        self.status = ""
        self.feasible = False
        self.solve_time = 0.0

    # the arrays are fixed (read-only attributes): the compiled step writes into these objects
    @property
    def u(self) -> np.ndarray:
        """(3,) total input ``u_ff + v``."""
        return self._u

    @property
    def v(self) -> np.ndarray:
        """(3,) feedback part."""
        return self._v

    @property
    def active(self) -> np.ndarray:
        """(l,) bool, CBF rows active at the solution."""
        return self._active

    @property
    def buffer(self) -> np.ndarray:
        """The compiled step's rows buffer (``kernels.OUT_*`` layout)."""
        return self._buffer

    @property
    def owner(self) -> FastStep | None:
        """The compiled step this output belongs to (None without one)."""
        return self._owner

    def __repr__(self) -> str:
        return (
            f"StepOutput(u={self.u.tolist()}, v={self.v.tolist()}, delta={self.delta!r}, "
            f"status={self.status!r}, feasible={self.feasible!r})"
        )


C_PATH = [True]
"""Whether new compiled steps may use the C path (tests switch it off to compare the paths)."""


def kernels_cached(
    wanted: tuple[str, ...] = ("kernels.step_kernel-", "simloop.run_chunk-"),
) -> bool:
    """Whether numba's on-disk cache holds the compiled step and simulation loop (their index
    files next to this package, or under ``NUMBA_CACHE_DIR``). False means the first compiled
    step or simulation compiles them (tens of seconds, once); the CLI says so before it waits.
    ``wanted``: the index-file prefixes to look for (``verify_chunk.chunk_kernel-`` for verify's
    compiled chunk)."""
    from pathlib import Path

    if not K.AVAILABLE:
        return True  # nothing compiles
    here = Path(__file__).resolve().parent
    env = os.environ.get("NUMBA_CACHE_DIR")  # numba then caches there instead
    roots = [Path(env)] if env else [here / "__pycache__"]
    for root in roots:
        if root.is_dir():
            names = [p.name for p in root.rglob("*.nbi")]
            if all(any(n.startswith(w) for n in names) for w in wanted):
                return True
    return False


def make_fast_step(ctrl: Any) -> FastStep | None:
    """The compiled step for a :class:`geocbf_spec.Controller`, or None where it does not apply.

    It applies to the three built-in manifolds and their products (:mod:`.product`) with the
    closed-form laws (no QP backend) or the QP kinds on the DAQP backend; other controllers
    keep the reference path.
    """
    backend = ctrl.qp_backend
    if not K.AVAILABLE or ctrl.kind not in KINDS:
        return None
    if backend is not None and type(backend) is not DaqpBackend:
        return None
    if isinstance(ctrl.manifold, ProductManifold):  # issue 14: the compiled product step
        from .product import make_product_step

        return make_product_step(ctrl)  # type: ignore[return-value]
    mpar = manifold_params(ctrl.manifold)
    if mpar is None or fast_support(ctrl.constraints) is not None:
        return None
    return FastStep(ctrl, *mpar)
