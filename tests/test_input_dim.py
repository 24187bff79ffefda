"""The input dimension ``n`` is the manifold's (issue 12 item 4): rows, both QP backends, the
controller, the batch and the closed loop on a toy manifold with ``input_dim = 2`` and ``4``.

The toy is a point mass in R^n (``m q'' = u + m g``), a minimal :class:`Manifold` subclass
written here, not registered (it is no spec manifold). What runs on it, generic in ``n``:

* ``rows.evaluate_rows`` (the CLF row and the paper's fixed-centre ``ball`` rows);
* the QP layer (``QPStructure``/``QPData``/``QPWorkspace``: n + 1 variables, 2n box rows, the
  least-violation LP over n + 1 variables), the DAQP backend and the CVXPY backend (its problem
  built once, DPP checked), ``hard_rows_feasibility``;
* ``Controller`` (settings, ``H`` in every ``qp.H`` form for n inputs, bounds, ``validate_states``,
  ``step`` for every kind), ``batch.step_batch``, ``simulate``, ``batch.simulate_many``,
  ``reference.constant_reference``.

Not yet generic (each declines or refuses explicitly rather than computing something wrong):

* the compiled step (``geocbf_spec.fast``): kernels for R3/S2/SO3 only, so a toy controller runs
  on the numpy path (``fast_reason`` says so); ``step_into``'s ``StepOutput`` holds a 3-vector,
  so ``step_into`` refuses an ``n != 3`` controller with a UsageError (use ``step``);
* the spec layer (``spec/``: a system is R3/S2/SO3, ``qp.H``/``input_bounds`` are 3-D), hence
  ``load_spec``/``compile_spec`` and the CLI; ``verify/``, ``testing/`` and ``plots.py``; the
  shapes other than ``ball`` (``shapes/``); the manifold-specific reference families.
"""

from __future__ import annotations

import itertools
from typing import ClassVar

import numpy as np
import pytest

from geocbf_spec.batch import simulate_many, step_batch
from geocbf_spec.compiler import QPData, QPStructure, make_backend
from geocbf_spec.compiler.feasibility import hard_rows_feasibility
from geocbf_spec.controller import CONTROLLER_KINDS, Controller, validate_states
from geocbf_spec.errors import StateError, UsageError
from geocbf_spec.manifolds.base import Array, Manifold, dot, matvec
from geocbf_spec.reference import constant_reference
from geocbf_spec.rows import CLFParams, ConstraintSet, evaluate_rows
from geocbf_spec.simulate import simulate


class _PointMass(Manifold):
    """R^n point mass with metric ``m I`` and a constant gravity vector (``n = input_dim``)."""

    name: ClassVar[str] = "Rn"
    point_shape: ClassVar[tuple[int, ...]] = ()
    dim: ClassVar[int] = 0
    input_dim: ClassVar[int] = 0
    cube_dim: ClassVar[int] = 0

    def __init__(self, mass: float, gravity: Array | None = None) -> None:
        n = self.input_dim
        self.mass = float(mass)
        self.gravity = np.zeros(n) if gravity is None else np.asarray(gravity, float).reshape(n)
        self.M = self.mass * np.eye(n)
        self.M_inv = np.eye(n) / self.mass

    def psi(self, q, p):
        d = q - p
        return 0.5 * dot(d, d)

    def error(self, q, p):
        return q - p

    def error_rate(self, q, xi, p, xi_p):
        return xi - xi_p

    def transport(self, q, p, xi_p):
        return np.broadcast_to(xi_p, np.broadcast_shapes(np.shape(q), np.shape(xi_p)))

    def transport_rate(self, q, xi, p, xi_p, a_p):
        return np.broadcast_to(a_p, np.broadcast_shapes(np.shape(q), np.shape(a_p)))

    def drift(self, q, xi):
        return np.broadcast_to(self.gravity, np.shape(xi))

    def input_matrix(self, q):
        n = self.input_dim
        return np.broadcast_to(np.eye(n) / self.mass, (*np.shape(q)[:-1], n, n))

    def input_pinv(self, q):
        n = self.input_dim
        return np.broadcast_to(self.mass * np.eye(n), (*np.shape(q)[:-1], n, n))

    def ambient_velocity(self, q, xi):
        return xi

    def ambient_drift(self, q, xi, a0):
        return a0

    def covector(self, q, G):
        return G

    def residual(self, q, xi):
        ok = np.isfinite(q).all(axis=-1) & np.isfinite(xi).all(axis=-1)
        return np.where(ok, 0.0, np.inf)

    def project(self, q, xi):
        return q, xi

    def retract(self, q, dq):
        return q + dq

    def distance(self, q1, q2):
        return np.linalg.norm(q1 - q2, axis=-1)

    def pairwise_sq_distance(self, q1, q2):
        return ((q1[:, None, :] - q2[None, :, :]) ** 2).sum(-1)

    def tangent_project(self, q, xi):
        return xi

    def point_from_cube(self, U, box=None):
        lo, hi = (np.asarray(b, dtype=float) for b in box)
        return lo + (hi - lo) * U[..., : self.input_dim]

    def tangent_basis(self, q):
        n = self.input_dim
        return np.broadcast_to(np.eye(n), (*np.shape(q)[:-1], n, n))

    def critical_points(self, p, U):
        return np.broadcast_to(p, (U.shape[0], self.input_dim)).copy()

    def to_flow(self, q, xi):
        return q, xi

    def from_flow(self, x, y):
        return x, y

    def flow(self, x, y, a):
        return y, a

    def flow_residual(self, x, y):
        return self.residual(x, y)


def point_mass(n: int) -> type[_PointMass]:
    """The toy manifold class of R^n (name ``f"R{n}"``: not a registered manifold)."""
    return type(
        f"R{n}PointMass",
        (_PointMass,),
        {"name": f"R{n}", "point_shape": (n,), "dim": n, "input_dim": n, "cube_dim": n},
    )


DIMS = (2, 4)


def _toy(n: int, rng: np.random.Generator, l: int = 3):
    man = point_mass(n)(1.7, rng.normal(size=n))
    centers = rng.normal(size=(l, n)) * 3.0
    cs = ConstraintSet(
        names=[f"c{i}" for i in range(l)],
        centers=centers,
        b=np.full(l, 0.5),
        sign=-np.ones(l),  # keep outside the balls of radius 1
        gamma=np.full(l, 2.0),
        mu=np.full(l, 0.3),
    )
    return man, cs, CLFParams(1.0, 0.2, 0.5)


def _states_outside(man, cs, rng, N: int):
    Q, V = [], []
    while len(Q) < N:
        q = rng.normal(size=man.input_dim) * 4.0
        v = rng.normal(size=man.input_dim)
        if np.all(np.linalg.norm(q - cs.centers, axis=-1) > 1.3):
            Q.append(q)
            V.append(v)
    return np.array(Q), np.array(V)


# ---------------------------------------------------------------------------------- rows
@pytest.mark.parametrize("n", DIMS)
def test_rows_on_the_toy_match_their_derivatives(n):
    """psi0/phi0 have n columns, and ``dV/dt``, ``dh/dt`` along ``xi' = a0 + B u`` equal
    ``psi0.u + psi1`` and ``phi0.u + phi1`` (central differences of an exact quadratic path)."""
    rng = np.random.default_rng(100 + n)
    man, cs, clf = _toy(n, rng)
    ref = constant_reference(rng.normal(size=n), n)(0.0)
    Q, V = _states_outside(man, cs, rng, 20)
    R = evaluate_rows(man, cs, clf, Q, V, ref)
    assert R.psi0.shape == (20, n) and R.u_ff.shape == (20, n) and R.e_v.shape == (20, n)
    assert R.phi0.shape == (20, cs.size, n) and R.h.shape == (20, cs.size)
    u = rng.normal(size=(20, n)) * 5.0
    acc = man.drift(Q, V) + matvec(man.input_matrix(Q), u)  # constant along the path
    eps = 1e-4

    def rows_at(s):
        return evaluate_rows(man, cs, clf, Q + s * V + 0.5 * s * s * acc, V + s * acc, ref)

    Rp, Rm = rows_at(eps), rows_at(-eps)
    dV = (Rp.V - Rm.V) / (2 * eps)
    dh = (Rp.h - Rm.h) / (2 * eps)
    assert np.allclose(dV, dot(R.psi0, u) + R.psi1, rtol=1e-6, atol=1e-6)
    assert np.allclose(dh, dot(R.phi0, u[:, None, :]) + R.phi1, rtol=1e-6, atol=1e-6)
    # u_ff holds the (constant) reference: the velocity error's rate is zero under u = u_ff
    a_ff = man.drift(Q, V) + matvec(man.input_matrix(Q), R.u_ff)
    assert np.allclose(a_ff, 0.0, atol=1e-12)
    # one state is the batch of one
    R1 = evaluate_rows(man, cs, clf, Q[3], V[3], ref)
    assert np.allclose(R1.phi0, R.phi0[3], rtol=1e-14, atol=0) and R1.psi0.shape == (n,)


# ---------------------------------------------------------------------------------- the QP
def _brute_force(P, f, A, b, tol=1e-9):
    """Exact minimiser of ``1/2 z'Pz + f'z s.t. Az <= b`` by active-set enumeration (any size)."""
    nz, m = len(f), len(b)
    best = None
    for k in range(min(nz, m) + 1):
        for act in itertools.combinations(range(m), k):
            Aa = A[list(act)]
            K = np.block([[P, Aa.T], [Aa, np.zeros((k, k))]])
            try:
                sol = np.linalg.solve(K, np.r_[-f, b[list(act)]])
            except np.linalg.LinAlgError:
                continue
            z, lam = sol[:nz], sol[nz:]
            if np.all(A @ z - b <= tol * (1 + np.abs(b))) and np.all(lam >= -tol):
                val = 0.5 * z @ P @ z + f @ z
                if best is None or val < best[0] - 1e-12:
                    best = (val, z)
    return None if best is None else best[1]


def _random_qp(rng, n, kind, l, bounds):
    G = rng.normal(size=(n, n))
    H = G @ G.T + 0.3 * np.eye(n)
    s = QPStructure(
        kind=kind, H=H, lam=100.0, n_cbf=l, has_bounds=bounds, fallback="least_violation",
        input_dim=n,
    )  # fmt: skip
    data = QPData(
        psi0=rng.normal(size=n),
        c=float(rng.normal() * 5),
        phi0=rng.normal(size=(l, n)),
        d=rng.normal(size=l),
        lower=-rng.uniform(0.5, 3.0, n) if bounds else None,
        upper=rng.uniform(0.5, 3.0, n) if bounds else None,
        v_ref=rng.normal(size=n) * 2 if kind == "safety_filter" else None,
    )
    return s, data


def _canonical(s, data, n):
    """The problem in z = [v, delta] (or v), built independently of the QP layer."""
    clf = s.kind != "safety_filter"
    nz = n + 1 if clf else n
    P = np.zeros((nz, nz))
    P[:n, :n] = s.H
    f = np.zeros(nz)
    A, b = [], []
    if clf:
        P[n, n] = s.lam
        A.append(np.r_[data.psi0, -1.0])
        b.append(-data.c)
    else:
        f[:n] = -s.H @ data.v_ref
    for i in range(s.n_cbf):
        A.append(np.r_[-data.phi0[i], np.zeros(nz - n)])
        b.append(data.d[i])
    if s.has_bounds:
        for j in range(n):
            e = np.zeros(nz)
            e[j] = 1.0
            A += [e, -e]
            b += [data.upper[j], -data.lower[j]]
    return P, f, np.array(A).reshape(-1, nz), np.array(b)


@pytest.mark.parametrize("n", DIMS)
@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter"])
def test_both_backends_solve_the_n_input_qp_exactly(n, kind):
    """DAQP and CVXPY return the exact optimum (brute force) of random n-input QPs, v in R^n;
    infeasible rows give the least-violation fallback in R^n on both."""
    rng = np.random.default_rng(7 * n + len(kind))
    n_opt = n_inf = 0
    for trial in range(25):
        s, data = _random_qp(rng, n, kind, l=int(rng.integers(2, 4)), bounds=trial % 2 == 0)
        if trial % 5 == 4:  # antiparallel rows asking for opposite things: infeasible
            data.phi0[1] = -2.0 * data.phi0[0]
            data.d[:2] = -1.0
        data.validate(s)
        z_ref = _brute_force(*_canonical(s, data, n))
        for name in ("daqp", "cvxpy"):
            res = make_backend(name, s).solve(data)
            assert res.v.shape == (n,) and res.active.shape == (s.n_cbf,), name
            if z_ref is None:
                assert res.status == "infeasible_fallback", (name, res.message)
                assert res.fallback == "least_violation" and np.all(np.isfinite(res.v))
                n_inf += name == "daqp"
            else:
                assert res.status == "optimal", (name, res.message)
                assert np.allclose(res.v, z_ref[:n], atol=1e-6, rtol=1e-6), (name, res.v, z_ref)
                n_opt += name == "daqp"
    assert n_opt >= 5 and n_inf >= 1, (n_opt, n_inf)


def test_cvxpy_problem_is_built_once_with_n_variables():
    """The CVXPY problem has an n-vector v (and delta), is DPP, and is not rebuilt per step."""
    rng = np.random.default_rng(3)
    for n in DIMS:
        s, _ = _random_qp(rng, n, "clf_cbf_qp", l=2, bounds=True)
        be = make_backend("cvxpy", s)
        assert be.v.shape == (n,) and be.p_G.shape == (2, n) and be.lv.shape == (n,)
        assert be.problem.is_dpp() and be.lp_problem.is_dpp()
        problem = be.problem
        for _ in range(3):
            be.solve(_random_qp(rng, n, "clf_cbf_qp", l=2, bounds=True)[1])
        assert be.problem is problem
        assert be.ws.P.shape == (n + 1, n + 1) and be.ws.A.shape == (2 * n + 1 + 2, n + 1)


@pytest.mark.parametrize("n", DIMS)
def test_n_input_qp_embeds_the_three_input_qp(n):
    """A QP whose data do not involve the coordinates beyond min(n, 3) has the solution of the
    smaller one, padded with zeros: the n-input path agrees with the (unchanged) 3-input one."""
    rng = np.random.default_rng(50 + n)
    k = min(n, 3)
    big = max(n, 3)
    for trial in range(20):
        s_k, d_k = _random_qp(rng, k, "clf_cbf_qp", l=3, bounds=trial % 2 == 1)
        H = np.eye(big)
        H[:k, :k] = s_k.H
        pad = np.zeros((3, big - k))
        s_big = QPStructure(
            kind="clf_cbf_qp", H=H, lam=s_k.lam, n_cbf=3, has_bounds=s_k.has_bounds,
            fallback="least_violation",
        )  # fmt: skip
        assert s_big.input_dim == big  # taken from H
        d_big = QPData(
            psi0=np.r_[d_k.psi0, np.zeros(big - k)],
            c=d_k.c,
            phi0=np.hstack([d_k.phi0, pad]),
            d=d_k.d,
            lower=None if d_k.lower is None else np.r_[d_k.lower, -np.ones(big - k)],
            upper=None if d_k.upper is None else np.r_[d_k.upper, np.ones(big - k)],
        )
        for name in ("daqp", "cvxpy"):
            r_k = make_backend(name, s_k).solve(d_k)
            r_big = make_backend(name, s_big).solve(d_big)
            tol = 1e-9 if name == "daqp" else 1e-6  # an exact solver / an interior point one
            assert r_k.status == r_big.status, (name, r_k.message, r_big.message)
            assert np.allclose(r_big.v[:k], r_k.v, atol=tol, rtol=tol), (name, r_big.v, r_k.v)
            assert np.allclose(r_big.v[k:], 0.0, atol=tol)
            assert r_big.delta == pytest.approx(r_k.delta, abs=tol, rel=tol)


def test_structure_and_data_check_the_input_dimension():
    """H must be input_dim x input_dim; QPData shapes are checked against n."""
    with pytest.raises(ValueError, match=r"QPStructure.H: expected a finite 2x2 matrix"):
        QPStructure(kind="clf_qp", H=np.eye(3), input_dim=2)
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match=r"QPStructure\.input_dim"):
            QPStructure(kind="clf_qp", H=np.eye(2), input_dim=bad)
    for bad in (np.ones(3), np.ones((2, 3)), np.zeros((0, 0)), np.full((2, 2), np.nan)):
        with pytest.raises(ValueError, match=r"QPStructure\.H: expected a finite square"):
            QPStructure(kind="clf_qp", H=bad)
    s = QPStructure(kind="clf_cbf_qp", H=np.eye(4), n_cbf=1, input_dim=4)
    with pytest.raises(ValueError, match=r"QPData.phi0: expected shape \(1, 4\)"):
        QPData(psi0=np.ones(4), c=0.0, phi0=np.ones((1, 3)), d=np.ones(1)).validate(s)
    be = make_backend("daqp", s)
    with pytest.raises(ValueError, match=r"QPData.psi0: expected shape \(4,\), got \(3,\)"):
        be.solve(QPData(psi0=np.ones(3), c=0.0, phi0=np.ones((1, 4)), d=np.ones(1)))


@pytest.mark.parametrize("n", DIMS)
def test_feasibility_of_n_input_rows(n):
    """hard_rows_feasibility decides in R^n: opposite rows are certified infeasible, and a box
    that excludes the only feasible region too."""
    e = np.eye(n)[n - 1]
    ok, _ = hard_rows_feasibility(np.array([e, -e]), np.array([1.0, 1.0]), input_dim=n)
    assert ok is True
    ok, why = hard_rows_feasibility(np.array([e, -e]), np.array([-1.0, -1.0]))
    assert ok is False and "t* = 1" in why
    box = (-0.5 * np.ones(n), 0.5 * np.ones(n))  # u_n >= 1 is outside the box
    ok, _ = hard_rows_feasibility(np.array([e]), np.array([-1.0]), box, input_dim=n)
    assert ok is False


# ---------------------------------------------------------------------------------- controller
def _controller(n, rng, **kw):
    man, cs, clf = _toy(n, rng)
    Q, V = _states_outside(man, cs, rng, 1)
    ref = constant_reference(np.zeros(n), n)
    return Controller(man, cs, clf, ref, **kw), Q[0], V[0]


@pytest.mark.parametrize("n", DIMS)
def test_controller_steps_every_kind_on_the_toy(n):
    """Every kind steps on the toy (numpy path, said so), u in R^n; step_batch equals step;
    the QP kinds' hard rows hold at optimal steps; both backends agree."""
    rng = np.random.default_rng(200 + n)
    bounds = (-50.0 * np.ones(n), 50.0 * np.ones(n))
    for kind in CONTROLLER_KINDS:
        ctrl, _, _ = _controller(n, rng, kind=kind, bounds=bounds)
        assert ctrl.fast_reason is not None  # no compiled kernels for the toy: the numpy path
        Q, V = _states_outside(ctrl.manifold, ctrl.constraints, rng, 12)
        bs = step_batch(ctrl, 0.3, Q, V, check=True)
        assert bs.u.shape == (12, n)
        for i in range(12):
            r = ctrl.step(0.3, Q[i], V[i])
            assert r.u.shape == (n,) and r.status == bs.status[i]
            assert np.allclose(r.u, bs.u[i], rtol=1e-9, atol=1e-9)
            assert np.all(r.u >= bounds[0] - 1e-9) and np.all(r.u <= bounds[1] + 1e-9)
            if kind in ("clf_cbf_qp", "safety_filter") and r.status == "optimal":
                rows = r.rows
                slack = dot(rows.phi0, r.u) + rows.phi1 + ctrl.constraints.mu * rows.h**3
                assert np.all(slack >= -1e-6 * (1 + np.linalg.norm(rows.phi0, axis=-1))), slack
        if kind in ("clf_qp", "clf_cbf_qp", "safety_filter"):
            other = ctrl.replace(backend="cvxpy")
            for i in range(4):
                a, b = ctrl.step(0.3, Q[i], V[i]), other.step(0.3, Q[i], V[i])
                assert a.status == b.status and np.allclose(a.u, b.u, atol=1e-5, rtol=1e-6)


@pytest.mark.parametrize("n", DIMS)
def test_controller_settings_take_n_from_the_manifold(n):
    """H in every qp.H form for n inputs; a 3-input H or bounds, or v of the wrong size, refused
    with a message naming the argument and n."""
    rng = np.random.default_rng(300 + n)
    diag = np.arange(1.0, n + 1.0)
    for H, expect in (
        (None, np.eye(n)),
        ("identity", np.eye(n)),
        (2.5, 2.5 * np.eye(n)),
        (np.array(2.5), 2.5 * np.eye(n)),  # a 0-d array is its number
        (diag.tolist(), np.diag(diag)),
        (np.diag(diag) + 0.1, np.diag(diag) + 0.1),
    ):
        ctrl, q, v = _controller(n, rng, H=H)
        assert np.array_equal(ctrl.H, expect) and ctrl.qp_backend.structure.input_dim == n
    for bad in (np.eye(3), [1.0] * 3, -1.0, "eye", np.ones((n, n)), [1.0] * (n - 1) + [0.0]):
        with pytest.raises(UsageError, match=rf"Controller: H: expected .* {n}x{n} matrix"):
            _controller(n, rng, H=bad)
    with pytest.raises(UsageError, match=r"Controller: H: .*; kp: "):
        _controller(n, rng, H=np.eye(3), kp=-1.0)  # every problem in one message
    with pytest.raises(UsageError, match=rf"two finite {n}-vectors"):
        _controller(n, rng, bounds=(-np.ones(3), np.ones(3)))
    ctrl, q, v = _controller(n, rng)
    with pytest.raises(StateError, match=rf"\({n},\) and \({n},\)"):
        ctrl.step(0.0, q, np.zeros(3))
    with pytest.raises(StateError, match=rf"\(N, {n}\) and \(N, {n}\)"):
        validate_states(ctrl.manifold, q[None], np.zeros((1, 3)), 1e-9, batch=True)
    with pytest.raises(StateError, match=rf"expected shape \(N, {n}\)"):
        step_batch(ctrl, 0.0, q[None], np.zeros((1, n + 1)))
    with pytest.raises(UsageError, match="step_into"):
        ctrl.step_into(ctrl.step_output(), 0.0, q, v)


# ---------------------------------------------------------------------------------- closed loop
@pytest.mark.parametrize("n", DIMS)
def test_short_closed_loop_on_the_toy(n):
    """simulate on the toy: safe, converging to the reference, u in R^n recorded; simulate_many
    gives the same summary figures."""
    man = point_mass(n)(1.3, np.r_[np.zeros(n - 1), -9.81])
    e1, e2 = np.eye(n)[0], np.eye(n)[1]
    # the straight path from q0 = 4 e1 to the reference 0 passes 0.6 from the centre of the
    # first ball (radius 1): the CBF must steer around it
    cs = ConstraintSet(
        names=["near", "far"],
        centers=np.array([2.0 * e1 + 0.6 * e2, -3.0 * e2]),
        b=np.full(2, 0.5),
        sign=-np.ones(2),
        gamma=np.full(2, 2.0),
        mu=np.full(2, 0.3),
    )
    ref = constant_reference(np.zeros(n), n)
    bounds = (-60.0 * np.ones(n), 60.0 * np.ones(n))
    ctrl = Controller(man, cs, CLFParams(1.0, 0.5, 1.0), ref, kind="clf_cbf_qp", bounds=bounds)
    q0 = 4.0 * e1
    run = simulate(ctrl, t_final=5.0, dt=0.01, q0=q0, v0=np.zeros(n))
    assert run.stop_reason == "completed" and run.u.shape == (501, n) and run.q.shape == (501, n)
    assert set(run.status) == {"optimal"}
    assert run.g.min() >= 0.0  # safe (the straight line would enter the first ball)
    assert run.tracking_error[-1] < 0.3 * run.tracking_error[0] and run.V[-1] < 0.1 * run.V[0]
    assert np.all(run.u >= bounds[0] - 1e-9) and np.all(run.u <= bounds[1] + 1e-9)
    many = simulate_many(ctrl, 5.0, 0.01, q0[None], np.zeros((1, n)))
    assert many.safe[0] and many.stop_reason[0] == "completed"
    assert np.allclose(many.min_g[0], run.g.min(axis=0), rtol=1e-9, atol=1e-12)
    assert many.final_tracking_error[0] == pytest.approx(run.tracking_error[-1], rel=1e-9)
    # zero-order hold: the held input is an n-vector too
    held = simulate(ctrl, t_final=0.5, dt=0.01, q0=q0, v0=np.zeros(n), control_period=0.05)
    many = simulate_many(ctrl, 0.5, 0.01, q0[None], np.zeros((1, n)), control_period=0.05)
    assert held.stop_reason == "completed" and many.stop_reason[0] == "completed"
    assert np.allclose(many.min_g[0], held.g.min(axis=0), rtol=1e-9, atol=1e-12)
    assert np.array_equal(held.u[1], held.u[4])  # held between control instants
