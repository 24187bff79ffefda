"""Issue 18: the cvxpy backend's retry on every declared cvxpy; log_so3 accurate near pi.

1. After Clarabel fails, the cvxpy backend retries without equilibration. cvxpy caches the
   Clarabel solver per problem and updates its settings in place on the next solve; under
   cvxpy 1.7 changing the (immutable) equilibration setting raised, so the retry never ran. The
   retry now runs on a twin problem that is always solved with the same options.
2. ``log_so3`` (and ``matrix_to_quaternion``) against 50-digit mpmath references, at angles
   down to 1e-12 from 0 and from pi.
"""

from __future__ import annotations

import zlib
from typing import Any

import cvxpy as cp
import mpmath as mp
import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.compiler import QPData, QPStructure, make_backend
from geocbf_spec.lie import exp_so3, log_so3, matrix_to_quaternion, quaternion_to_matrix

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
EPS = np.finfo(float).eps


# ---------------------------------------------------------------------------- 1. cvxpy retry
def _structure_and_data(seed: int, kind: str = "safety_filter", l: int = 2, bounds: bool = True):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    structure = QPStructure(
        kind=kind, H=A @ A.T + 0.3 * np.eye(3), lam=100.0, n_cbf=l, has_bounds=bounds
    )
    data = QPData(
        psi0=rng.normal(size=3),
        c=float(rng.normal()),
        phi0=rng.normal(size=(l, 3)),
        d=rng.normal(size=l),
        lower=-np.full(3, 5.0) if bounds else None,
        upper=np.full(3, 5.0) if bounds else None,
        v_ref=rng.normal(size=3) * 3 if kind == "safety_filter" else None,
    )
    return structure, data


def _fail_after_solving(problem: cp.Problem, state: dict[str, Any]) -> None:
    """Make ``problem.solve`` run Clarabel for real (so cvxpy caches the solver, with its
    settings) and then raise as Clarabel's "InsufficientProgress" does, while armed."""
    real = problem.solve

    def solve(*args: Any, **kwargs: Any) -> Any:
        out = real(*args, **kwargs)
        if state["armed"]:
            state["failed"] += 1
            raise cp.error.SolverError("injected: Solver 'CLARABEL' failed")
        return out

    problem.solve = solve  # type: ignore[method-assign]


def _spy_options(monkeypatch: pytest.MonkeyPatch) -> dict[int, list[tuple]]:
    """Record the options every ``cp.Problem`` is solved with, per problem object."""
    seen: dict[int, list[tuple]] = {}
    real = cp.Problem.solve

    def solve(self: cp.Problem, *args: Any, **kwargs: Any) -> Any:
        seen.setdefault(id(self), []).append(tuple(sorted(kwargs.items(), key=str)))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", solve)
    return seen


@pytest.mark.parametrize("kind", ["safety_filter", "clf_cbf_qp"])
def test_cvxpy_retry_solves_after_a_failure(kind):
    """A Clarabel failure after earlier solves of the same problem: the retry solves the QP and
    the step is reported optimal, matching daqp (under cvxpy 1.7 the retry raised
    'Attempt to modify immutable setting "equilibrate_enable"' -> solver_error_fallback)."""
    structure, data = _structure_and_data(zlib.crc32(kind.encode()), kind)
    be = make_backend("cvxpy", structure)
    ref = make_backend("daqp", structure)
    state = {"armed": False, "failed": 0}
    _fail_after_solving(be.problem, state)
    assert be.solve(data).status == "optimal"  # a normal solve first: the solver is cached
    for k in range(3):
        state["armed"] = k != 1  # fail, pass, fail: the retry twin is re-used, both ways
        res, want = be.solve(data), ref.solve(data)
        assert want.status == "optimal"
        assert res.status == "optimal" and res.message == "", (k, res.status, res.message)
        assert res.iterations > 0  # the retry's iterations are counted
        assert np.allclose(res.v, want.v, atol=1e-7), (res.v, want.v)
        assert abs(res.delta - want.delta) <= 1e-6 * max(1.0, abs(want.delta))
    assert state["failed"] == 2
    assert be.retry_problem.status == cp.OPTIMAL


def test_cvxpy_lp_retry_solves_after_a_failure():
    """The least-violation LP (infeasible rows) has the same retry."""
    structure, _ = _structure_and_data(1, "clf_cbf_qp", l=2, bounds=True)
    phi0 = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    bad = QPData(psi0=np.ones(3), c=0.0, phi0=phi0, d=np.array([-1.0, -1.0]),
                 lower=-np.ones(3), upper=np.ones(3))  # fmt: skip
    be = make_backend("cvxpy", structure)
    first = be.solve(bad)
    assert first.status == "infeasible_fallback" and "t* = 1" in first.message
    state = {"armed": True, "failed": 0}
    _fail_after_solving(be.lp_problem, state)
    res = be.solve(bad)
    assert state["failed"] == 1 and be.lp_retry_problem.status == cp.OPTIMAL
    assert res.status == "infeasible_fallback" and not res.feasible
    assert res.message == first.message, res.message  # the same verified LP value t* = 1


def test_cvxpy_every_problem_is_always_solved_with_the_same_options(monkeypatch):
    """The invariant behind the fix, on any cvxpy: a problem's cached Clarabel solver never
    sees a settings change (cvxpy 1.7 refuses one for immutable settings)."""
    seen = _spy_options(monkeypatch)
    structure, data = _structure_and_data(7, "clf_cbf_qp", l=2, bounds=True)
    be = make_backend("cvxpy", structure)
    state = {"armed": False, "failed": 0}
    _fail_after_solving(be.problem, state)
    _fail_after_solving(be.lp_problem, state)
    bad = QPData(psi0=np.ones(3), c=0.0, phi0=np.array([[1.0, 0, 0], [-1.0, 0, 0]]),
                 d=np.array([-1.0, -1.0]), lower=-np.ones(3), upper=np.ones(3))  # fmt: skip
    for k in range(8):
        state["armed"] = k % 3 == 1
        be.solve(bad if k % 2 else data)
    assert state["failed"] >= 2
    ids = {id(be.problem), id(be.retry_problem), id(be.lp_problem), id(be.lp_retry_problem)}
    assert ids <= set(seen)  # all four were solved ...
    for options in seen.values():
        assert len(set(options)) == 1, options  # ... each with one set of options only


def test_cvxpy_retry_failing_too_is_reported():
    """Both attempts fail: a flagged solver_error_fallback naming both attempts."""
    structure, data = _structure_and_data(3)
    be = make_backend("cvxpy", structure)
    state = {"armed": True, "failed": 0}
    _fail_after_solving(be.problem, state)
    _fail_after_solving(be.retry_problem, state)
    res = be.solve(data)
    assert res.status == "solver_error_fallback" and res.fallback is not None
    assert "Clarabel failed with and without equilibration" in res.message, res.message
    assert np.all(np.isfinite(res.v))


def test_cvxpy_real_clarabel_failure_point_mass():
    """The peer benchmark's case without injection: a point-mass safety filter (l = 1, no
    bounds) on the reference backend; after one earlier step, Clarabel (reusing the cached
    solver's equilibration) stops with InsufficientProgress on these states. Every step is
    optimal and matches the daqp controller."""
    spec = gc.load_spec(ROOT / "specs" / "paper_fig2_point_mass.yaml")
    d = spec.model_dump()
    d["constraints"] = d["constraints"][:1]
    d["controller"]["kind"] = "safety_filter"
    spec = type(spec).model_validate(d)
    ref = gc.compile_spec(spec)
    # the state before (the one the cached solver's equilibration was computed for)
    warm = (6.066357757671799, [0.25146044, -0.26420973, 1.2808453],
            [0.31470035, -1.60700812, 1.08478516])  # fmt: skip
    states = [
        (3.8515232422627244, [-0.3368197455071722, -2.5985197402615574, 2.531086185192322],
         [1.4315357337417958, -7.549019145010653, -0.9395703165896325]),
        (9.692220822489471, [-0.1819090858328268, -5.413195088594307, -2.887464484449378],
         [-1.9625245976874064, -5.037720738054647, -0.1654176046055717]),
        (2.267194280175114, [3.2111005264621997, -1.5004430124756545, -2.596551258874811],
         [-2.4254938610839276, 1.74851255552534, -7.544677759851105]),
    ]  # fmt: skip
    for t, q, v in states:
        ctrl = gc.compile_spec(spec, backend="cvxpy")
        ctrl.step(warm[0], np.array(warm[1]), np.array(warm[2]))
        res, want = ctrl.step(t, np.array(q), np.array(v)), ref.step(t, np.array(q), np.array(v))
        assert res.status == "optimal" and want.status == "optimal", (t, res.status)
        assert np.allclose(res.u, want.u, atol=1e-7), (res.u, want.u)


# ---------------------------------------------------------------------------- 2. log on SO(3)
mp.mp.dps = 50
_DIST = [10.0**-k for k in range(1, 13)] + [3e-2, 3e-3, 3e-4, 3e-5]  # 3e-4: the worst before
ANGLES = (
    [mp.mpf(x) for x in _DIST]  # from 0
    + [mp.pi - mp.mpf(x) for x in _DIST]  # from pi
    + [mp.mpf(x) for x in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)]
)


def _axes(seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    special = [np.eye(3)[i] for i in range(3)] + [
        np.array([1.0, 1e-9, 0.0]),  # two diagonal entries almost tied near pi
        np.array([1.0, 1.0, 1.0]),  # all three tied
        np.array([0.0, -1.0, 1.0 + 1e-12]),
    ]
    return special + [rng.normal(size=3) for _ in range(n)]


def _reference(theta: mp.mpf, axis: np.ndarray):
    """(R rounded to float64, 50-digit log, 50-digit quaternion with w >= 0)."""
    a = [mp.mpf(float(x)) for x in axis]
    norm = mp.sqrt(sum(x * x for x in a))
    x, y, z = (e / norm for e in a)
    c, s = mp.cos(theta), mp.sin(theta)
    C = 1 - c
    R = [
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ]
    w = [theta * e for e in (x, y, z)]
    h = theta / 2
    q = [mp.cos(h)] + [mp.sin(h) * e for e in (x, y, z)]
    return np.array([[float(e) for e in row] for row in R]), w, q


def _cases(seed: int, n_axes: int):
    Rs, logs, quats = [], [], []
    for theta in ANGLES:
        for axis in _axes(seed, n_axes):
            R, w, q = _reference(theta, axis)
            Rs.append(R)
            logs.append(w)
            quats.append(q)
    return np.array(Rs), logs, quats


def _err(got: np.ndarray, ref: list) -> tuple[float, float]:
    """(max abs error, norm of the reference), both in 50 digits then rounded."""
    e = max(abs(mp.mpf(float(g)) - r) for g, r in zip(got, ref, strict=True))
    return float(e), float(mp.sqrt(sum(r * r for r in ref)))


def test_log_so3_matches_50_digit_mpmath_near_0_and_pi():
    """Relative error <= 1e-15 (4.5 ulp) at every angle, batched and one matrix at a time
    (before: 4.4e-13 relative, 1.4e-12 absolute, at 3e-4 from pi; scipy gets ~2e-16)."""
    Rs, logs, _ = _cases(18, 6)
    batch = log_so3(Rs)
    worst = 0.0
    for R, got, ref in zip(Rs, batch, logs, strict=True):
        one = log_so3(R)
        assert np.allclose(one, got, rtol=4 * EPS, atol=0.0)  # one matrix == batch, to ulps
        e, n = _err(got, ref)
        assert e <= 1e-15 * n, (float(mp.norm(ref)), e / n)
        worst = max(worst, e / n)
    assert worst > 0.0  # the comparison is real (not float == float)


def test_matrix_to_quaternion_matches_50_digit_mpmath():
    """Absolute error <= 5e-16 on q, and <= 1e-15 relative on its vector part (small near 0);
    before: 8e-13 at 3e-4 from pi."""
    Rs, _, quats = _cases(181, 4)
    got = matrix_to_quaternion(Rs)
    for R, g, ref in zip(Rs, got, quats, strict=True):
        assert np.allclose(matrix_to_quaternion(R), g, rtol=0.0, atol=2 * EPS)  # == batch
        e, _ = _err(g, ref)
        assert e <= 5e-16, e
        ev, nv = _err(g[1:], ref[1:])
        assert ev <= 1e-15 * nv, ev / nv
        assert g[0] >= 0.0


@pytest.mark.parametrize("seed", range(3))
def test_log_so3_pi_sheet(seed):
    """Angle exactly pi (R symmetric, no skew part to fix a sign): |log R| = pi, exp(log R) = R,
    the axis' largest component is positive, and the quaternion is [0, axis]."""
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    R = 2.0 * axes[:, :, None] * axes[:, None, :] - np.eye(3)  # rotation by pi, exactly symmetric
    w = log_so3(R)
    q = matrix_to_quaternion(R)
    assert np.allclose(np.linalg.norm(w, axis=-1), np.pi, rtol=0, atol=4e-15)
    assert np.allclose(exp_so3(w), R, rtol=0, atol=4e-15)
    k = np.argmax(np.abs(w), axis=-1)
    assert np.all(np.take_along_axis(w, k[:, None], -1) > 0)
    assert np.all(q[:, 0] == 0.0) and np.allclose(q[:, 1:] * np.pi, w, atol=4e-15)
    assert np.allclose(quaternion_to_matrix(q), R, atol=4e-15)
    for i in range(5):  # one matrix at a time: the same sign convention
        assert np.allclose(log_so3(R[i]), w[i], atol=4e-15)


def test_log_so3_identity_nan_and_shapes():
    assert np.array_equal(log_so3(np.eye(3)), np.zeros(3))
    assert np.array_equal(matrix_to_quaternion(np.eye(3)), [1.0, 0.0, 0.0, 0.0])
    assert np.all(np.isnan(log_so3(np.full((3, 3), np.nan))))
    bad = np.eye(3)
    bad[0, 1] = np.nan
    assert np.all(np.isnan(log_so3(bad))) and np.all(np.isnan(log_so3(bad[None])))
    bad[0, 1] = np.inf  # before: [-0, 0, nan], a partial answer
    assert np.all(np.isnan(log_so3(bad))) and np.all(np.isnan(log_so3(bad[None])))
    assert np.all(np.isnan(matrix_to_quaternion(bad)))
    assert log_so3(np.zeros((0, 3, 3))).shape == (0, 3)
    assert log_so3(np.broadcast_to(np.eye(3), (2, 4, 3, 3))).shape == (2, 4, 3)
    assert matrix_to_quaternion(np.broadcast_to(np.eye(3), (5, 3, 3))).shape == (5, 4)
