"""The QP layer on synthetic data: DPP, no rebuild, an independent exact solver, degenerate rows.

The independent reference is brute-force active-set enumeration: for a strictly convex QP with
a handful of rows, the optimum is the unique KKT point, so trying every active set (equality-
constrained solve, then primal and dual feasibility) finds it exactly. It shares no code with
the backends.
"""

from __future__ import annotations

import itertools
import zlib

import numpy as np
import pytest

from geocbf_spec.compiler import QPData, QPStructure, make_backend

KINDS = ("clf_qp", "clf_cbf_qp", "safety_filter")


def _canonical(structure: QPStructure, data: QPData):
    """(P, q, A, b) of ``min 1/2 z^T P z + q^T z  s.t.  A z <= b`` in z = [v, delta]."""
    clf = structure.kind != "safety_filter"
    n = 4 if clf else 3
    P = np.zeros((n, n))
    P[:3, :3] = structure.H
    q = np.zeros(n)
    A, b = [], []
    if clf:
        P[3, 3] = structure.lam
        A.append(np.r_[data.psi0, -1.0])
        b.append(-data.c)
    else:
        vref = np.zeros(3) if data.v_ref is None else data.v_ref
        q[:3] = -structure.H @ vref
    for i in range(structure.n_cbf):
        A.append(np.r_[-data.phi0[i], np.zeros(n - 3)])
        b.append(data.d[i])
    if structure.has_bounds:
        for j in range(3):
            e = np.zeros(n)
            e[j] = 1.0
            A += [e, -e]
            b += [data.upper[j], -data.lower[j]]
    return P, q, np.array(A).reshape(-1, n), np.array(b)


def brute_force_qp(P, q, A, b, tol=1e-9):
    """The exact minimiser by enumerating active sets; None if the QP is infeasible."""
    n, m = len(q), len(b)
    best = None
    for k in range(min(n, m) + 1):
        for act in itertools.combinations(range(m), k):
            act = list(act)
            Aa = A[act]
            K = np.block([[P, Aa.T], [Aa, np.zeros((k, k))]])
            rhs = np.r_[-q, b[act]]
            try:
                sol = np.linalg.solve(K, rhs)
            except np.linalg.LinAlgError:
                continue
            z, lam = sol[:n], sol[n:]
            scale = 1.0 + np.abs(b)
            if np.all(A @ z - b <= tol * scale) and np.all(lam >= -tol):
                val = 0.5 * z @ P @ z + q @ z
                if best is None or val < best[0] - 1e-12:
                    best = (val, z)
    return None if best is None else best[1]


def random_instance(rng, kind, l, bounds, degenerate=False, opposed=False):
    A = rng.normal(size=(3, 3))
    H = A @ A.T + 0.3 * np.eye(3)
    structure = QPStructure(
        kind=kind,
        H=H,
        lam=float(rng.choice([1.0, 100.0, 1000.0])),
        n_cbf=0 if kind == "clf_qp" else l,
        has_bounds=bounds,
    )
    n = structure.n_cbf
    phi0 = rng.normal(size=(n, 3)) * rng.choice([1e-2, 1.0, 10.0], size=(n, 1))
    if degenerate and n:
        phi0[0] = 0.0
    # right-hand sides as on C (h >= 0): phi1 of either sign, plus a mu h^3 >= 0 that makes
    # inactive rows as large as ~1e4
    d = rng.normal(size=n) * rng.choice([0.1, 1.0, 10.0], size=n)
    d += rng.choice([0.0, 0.0, 1e2, 1e4], size=n) * rng.random(n)
    if degenerate and n:
        d[0] = abs(d[0])  # feasible degenerate row (a point of D with d >= 0)
    if opposed and n >= 2:  # antiparallel rows asking for opposite things: infeasible
        phi0[1] = -2.0 * phi0[0]
        d[:2] = -1.0
    lower = upper = None
    if bounds:
        lower = -rng.uniform(0.5, 5.0, 3)
        upper = rng.uniform(0.5, 5.0, 3)
    data = QPData(
        psi0=rng.normal(size=3),
        c=float(rng.normal() * 10),
        phi0=phi0,
        d=d,
        lower=lower,
        upper=upper,
        v_ref=rng.normal(size=3) * 3 if kind == "safety_filter" else None,
    )
    return structure, data


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("bounds", [False, True], ids=["free", "box"])
def test_backends_match_brute_force(kind, bounds):
    """Both backends return the exact optimum when one exists, and flag infeasibility otherwise."""
    rng = np.random.default_rng(zlib.crc32(f"{kind}-{bounds}".encode()))
    n_opt = n_inf = 0
    for trial in range(150):
        l = int(rng.integers(1, 5))
        structure, data = random_instance(
            rng, kind, l, bounds, degenerate=trial % 10 == 0, opposed=trial % 7 == 3
        )
        P, q, A, b = _canonical(structure, data)
        z = brute_force_qp(P, q, A, b)
        for name in ("daqp", "cvxpy"):
            res = make_backend(name, structure).solve(data)
            if z is None:
                assert res.status == "infeasible_fallback" and not res.feasible, (name, trial)
                continue
            assert res.status == "optimal", (name, trial, res.status, res.message)
            scale = max(1.0, float(np.linalg.norm(z[:3])))
            assert np.linalg.norm(res.v - z[:3]) / scale < 1e-6, (name, trial, res.v, z)
            if structure.kind != "safety_filter":
                assert abs(res.delta - z[3]) / max(1.0, abs(z[3])) < 1e-6
            assert res.residual <= 1e-7
        n_opt += z is not None
        n_inf += z is None
    assert n_opt > 50  # the table exercises both outcomes
    if kind != "clf_qp":
        assert n_inf > 0


def test_cvxpy_problem_is_dpp_and_never_rebuilt(monkeypatch):
    """The CVXPY problem is built once; each step only sets parameter values and re-solves."""
    import cvxpy as cp

    rng = np.random.default_rng(3)
    structure, data = random_instance(rng, "clf_cbf_qp", 3, True)
    be = make_backend("cvxpy", structure)
    assert be.problem.is_dpp() and be.lp_problem.is_dpp()
    assert {p.name() for p in be.problem.parameters()} >= {"cbf_rows", "cbf_rhs", "clf_a"}
    problem, lp = be.problem, be.lp_problem
    # cvxpy canonicalises on the first solve of each problem (it builds reduced problems
    # then); warm both up, including the least-violation LP of an infeasible step
    be.solve(data)
    phi0 = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    bad = QPData(
        psi0=np.ones(3),
        c=0.0,
        phi0=phi0,
        d=np.array([-1.0, -1.0, 0.0]),
        lower=-np.ones(3),
        upper=np.ones(3),
    )
    assert be.solve(bad).status == "infeasible_fallback"
    built = []
    orig = cp.Problem.__init__

    def counting_init(self, *a, **k):
        built.append(1)
        orig(self, *a, **k)

    monkeypatch.setattr(cp.Problem, "__init__", counting_init)
    for k in range(20):
        _, data = random_instance(rng, "clf_cbf_qp", 3, True)
        be.solve(bad if k % 5 == 0 else data)
    assert built == [] and be.problem is problem and be.lp_problem is lp


def test_degenerate_row_is_point_of_D():
    """A row with phi0_i = 0 is feasible iff d_i >= 0, whatever the other rows say."""
    H = np.eye(3)
    for name in ("daqp", "cvxpy"):
        s = QPStructure(kind="clf_cbf_qp", H=H, lam=100.0, n_cbf=2)
        be = make_backend(name, s)
        phi0 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
        ok = be.solve(QPData(psi0=np.ones(3), c=1.0, phi0=phi0, d=np.array([0.5, -1.0])))
        assert ok.status == "optimal" and ok.v[0] >= 1.0 - 1e-9
        bad = be.solve(QPData(psi0=np.ones(3), c=1.0, phi0=phi0, d=np.array([-0.5, 1.0])))
        assert bad.status == "infeasible_fallback" and not bad.feasible
        assert np.all(np.isfinite(bad.v))


def test_least_violation_minimises_worst_row():
    """Antiparallel rows that cannot both hold: least_violation splits the violation evenly."""
    for name in ("daqp", "cvxpy"):
        s = QPStructure(
            kind="clf_cbf_qp", H=np.eye(3), lam=10.0, n_cbf=2, fallback="least_violation"
        )
        be = make_backend(name, s)
        # rows: v_x >= 1 and -v_x >= 1 (phi0 = +e1 and -e1, d = -1): worst violation >= 1
        phi0 = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
        res = be.solve(QPData(psi0=np.zeros(3), c=0.0, phi0=phi0, d=np.array([-1.0, -1.0])))
        assert res.status == "infeasible_fallback" and res.fallback == "least_violation"
        slack = phi0 @ res.v + np.array([-1.0, -1.0])
        assert np.min(slack) == pytest.approx(-1.0, abs=1e-6)


def test_rows_are_scaled_so_huge_rhs_do_not_hurt():
    """Inactive rows with right-hand sides ~1e4 (mu h^3) do not perturb the answer."""
    rng = np.random.default_rng(11)
    s = QPStructure(kind="clf_cbf_qp", H=np.eye(3), lam=1000.0, n_cbf=4)
    for name in ("daqp", "cvxpy"):
        be = make_backend(name, s)
        for _ in range(50):
            phi0 = rng.normal(size=(4, 3)) * 1e-3
            d = np.array([0.0, 1e4, 3e4, 1e5]) + rng.uniform(0, 1, 4)
            psi0 = rng.normal(size=3)
            c = float(abs(rng.normal()) * 5)
            res = be.solve(QPData(psi0=psi0, c=c, phi0=phi0, d=d))
            # rows 1-3 are inactive by a huge margin; row 0 (d >= 0) holds at v = 0 already.
            # Without row 0 active, the answer is the relaxed CLF closed form.
            v_cf = -1000.0 * c * psi0 / (1.0 + 1000.0 * psi0 @ psi0)
            if phi0[0] @ v_cf + d[0] >= 0:
                assert np.allclose(res.v, v_cf, atol=1e-7), (name, res.v, v_cf)


@pytest.mark.parametrize("bad", [(None, None), (np.zeros(2), np.zeros(1))], ids=["none", "shape"])
def test_optimal_claim_without_usable_arrays_is_a_flagged_fallback(bad, monkeypatch):
    """A backend saying "optimal" with missing or misshapen output is not trusted."""
    s = QPStructure(kind="clf_cbf_qp", H=np.eye(3), lam=10.0, n_cbf=1)
    be = make_backend("daqp", s)
    monkeypatch.setattr(be, "_solve_qp", lambda: (*bad, "optimal", 1, ""))
    res = be.solve(QPData(psi0=np.ones(3), c=1.0, phi0=np.ones((1, 3)), d=np.ones(1)))
    assert res.status == "solver_error_fallback" and np.all(np.isfinite(res.v))
    assert "unusable" in res.message
