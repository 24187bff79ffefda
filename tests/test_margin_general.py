"""Issue 12 item 4: the exact verify margin for any input dimension n and many constraints l.

The batched simplex of :mod:`geocbf_spec.verify.margin` is compared with the independent HiGHS
LP (:func:`margin_linprog`) on random and degenerate LPs, with the closed-form enumeration where
both apply, and on the example specs; its certificates, fallbacks, blocks and refusals are checked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.errors import UsageError
from geocbf_spec.verify import limits, verify_spec
from geocbf_spec.verify import margin as M
from geocbf_spec.verify.context import VerifyContext

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.yaml"))


def _rows(rng, S, l, n, b_scale=1.0):
    a = rng.normal(size=(S, l, n))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b = rng.normal(size=(S, l)) * b_scale * rng.choice([0.1, 1.0, 5.0], size=(S, 1))
    return a, b


def _box(rng, n):
    lo = -rng.uniform(0.1, 3.0, n)
    hi = rng.uniform(0.1, 3.0, n)
    return lo, hi


def _highs(a, b, lo, hi):
    return np.array([M.margin_linprog(a[i], b[i], lo, hi) for i in range(b.shape[0])])


def _check_certificate(res, a, b, lo, hi, tol=1e-9):
    """The multipliers are in the simplex and their dual value is the margin."""
    lam = res.lam
    assert (lam >= 0).all() and np.allclose(lam.sum(-1), 1.0)
    F = M.dual_value(lam, a, b, lo, hi)
    assert np.abs(F - res.margin).max() <= tol * max(1.0, np.abs(res.margin).max())


@pytest.fixture
def force_simplex(monkeypatch):
    monkeypatch.setattr(limits, "MARGIN_ENUMERATION_MAX_ROWS", 0)


@pytest.mark.parametrize("n", [1, 2, 3, 6, 12, 24])
@pytest.mark.parametrize("l", [1, 2, 5, 20, 100])
def test_margin_matches_highs_for_any_dimension(n, l):
    rng = np.random.default_rng(1000 * n + l)
    S = 12
    a, b = _rows(rng, S, l, n)
    lo, hi = _box(rng, n)
    if l == 5:
        lo = hi - rng.uniform(0.1, 1.0, n)  # a box that does not contain 0
    got = M.box_margin(a, b, lo, hi)
    ref = _highs(a, b, lo, hi)
    assert np.abs(got.margin - ref).max() <= 1e-9 * max(1.0, np.abs(ref).max())
    _check_certificate(got, a, b, lo, hi)


def _degenerate(rng, S, l, n):
    a, b = _rows(rng, S, l, n)
    q = S // 6
    a[:q, 1] = -a[:q, 0]  # antiparallel pair
    a[q : 2 * q, 1] = a[q : 2 * q, 0]  # duplicated direction, different offsets
    a[q : 2 * q, 2] = a[q : 2 * q, 0]
    b[q : 2 * q, 2] = b[q : 2 * q, 0]  # and an exact duplicate row
    a[2 * q : 3 * q] = np.eye(n)[rng.integers(0, n, (q, l))]  # axis-aligned rows
    a[3 * q : 4 * q, ::2] = 0.0  # rows of D (a = 0): only the sign of b matters
    a[4 * q : 5 * q] = 0.0  # every row a point of D
    b[5 * q :] = 0.0  # every row through the origin of its own offset
    return a, b


@pytest.mark.parametrize("n", [2, 3, 6])
@pytest.mark.parametrize("l", [3, 5, 20])
def test_degenerate_rows_match_highs(n, l, force_simplex):
    rng = np.random.default_rng(7 * n + l)
    a, b = _degenerate(rng, 60, l, n)
    for lo, hi in [
        _box(rng, n),
        (np.zeros(n), np.ones(n)),  # 0 on a face of every dimension
        (np.r_[-1.0, np.zeros(n - 1)], np.r_[1.0, np.zeros(n - 1)]),  # flat box (lo = hi)
        (np.full(n, -1e3), np.full(n, 1e3)),  # large box
    ]:
        got = M.box_margin(a, b, lo, hi)
        ref = _highs(a, b, lo, hi)
        assert np.abs(got.margin - ref).max() <= 1e-9 * max(1.0, np.abs(ref).max())
        _check_certificate(got, a, b, lo, hi)


def test_a_box_of_one_point_and_rows_of_d():
    rng = np.random.default_rng(2)
    a, b = _rows(rng, 30, 20, 6)
    u = rng.normal(size=6)
    got = M.box_margin(a, b, u, u)  # the margin is the smallest row at u
    assert np.allclose(got.margin, (np.einsum("slj,j->sl", a, u) + b).min(-1), atol=1e-12)
    a0 = np.zeros((4, 20, 6))  # all rows are points of D
    assert np.array_equal(M.box_margin(a0, b[:4], -np.ones(6), np.ones(6)).margin, b[:4].min(-1))


@pytest.mark.parametrize("l", [1, 2, 3, 4, 5, 6, 8])
def test_simplex_agrees_with_the_enumeration(l, monkeypatch):
    rng = np.random.default_rng(40 + l)
    a, b = _rows(rng, 500, l, 3)
    if l >= 3:
        a[:100] = _degenerate(rng, 100, l, 3)[0]
    lo, hi = _box(rng, 3)
    monkeypatch.setattr(limits, "MARGIN_ENUMERATION_MAX_ROWS", 99)
    enum = M.box_margin(a, b, lo, hi)
    monkeypatch.setattr(limits, "MARGIN_ENUMERATION_MAX_ROWS", 0)
    simp = M.box_margin(a, b, lo, hi)
    assert np.abs(enum.margin - simp.margin).max() <= 1e-12 * max(1.0, np.abs(enum.margin).max())


def test_the_enumeration_is_kept_where_it_is_cheap():
    # example specs have l <= 2: their margins keep the earlier releases' bits
    assert M.uses_enumeration(2, 3) and not M.uses_enumeration(3, 3)
    assert not M.uses_enumeration(2, 6)
    assert M.margin_cost(2) == M.margin_candidates(2)


@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.stem)
def test_example_specs_same_margins_on_both_paths(path, monkeypatch):
    ctx = VerifyContext(gc.load_spec(path), 3)
    q, v = ctx.domain.states(np.arange(1000))
    a, b = ctx.scaled(ctx.analyse(q, v).rows)
    enum = M.box_margin(a, b, ctx.lo, ctx.hi)
    monkeypatch.setattr(limits, "MARGIN_ENUMERATION_MAX_ROWS", 0)
    simp = M.box_margin(a, b, ctx.lo, ctx.hi)
    scale = max(1.0, np.abs(enum.margin).max())
    assert np.abs(enum.margin - simp.margin).max() <= 1e-12 * scale
    assert np.array_equal(enum.margin < 0, simp.margin < 0)


@pytest.mark.parametrize("name", ["clean_fig2_point_mass", "fault_tight_input_bounds_near_D"])
def test_campaign_reports_unchanged_on_the_simplex(name, monkeypatch):
    from geocbf_spec.verify.campaign import compare, load_campaign

    camp, spec, source = load_campaign(ROOT / "verify" / f"{name}.yaml")
    kw = {**camp.settings.options(), "probes": 16, "lipschitz_pairs": 4, "margin_pairs": 50}
    kw.update(samples=2000, on_d_samples=50)
    base = verify_spec(spec, source=source, **kw)
    monkeypatch.setattr(limits, "MARGIN_ENUMERATION_MAX_ROWS", 0)
    simp = verify_spec(spec, source=source, **kw)
    assert compare(camp, simp, name)["matches"] and simp.verdict == base.verdict
    fb, fs = base.to_json()["feasibility"], simp.to_json()["feasibility"]
    for key in ("samples", "infeasible", "marginal"):
        assert fs[key] == fb[key]
    assert abs(fs["min_margin"] - fb["min_margin"]) <= 1e-12 * max(1.0, abs(fb["min_margin"]))
    assert len(simp.counterexamples) == len(base.counterexamples)


def test_blocks_are_exact(monkeypatch, force_simplex):
    rng = np.random.default_rng(3)
    a, b = _degenerate(rng, 300, 12, 5)
    lo, hi = _box(rng, 5)
    whole = M.box_margin(a, b, lo, hi)
    monkeypatch.setattr(M, "_simplex_block_size", lambda l, n: 7)
    blocked = M.box_margin(a, b, lo, hi)
    assert np.array_equal(whole.margin, blocked.margin)
    assert np.array_equal(whole.lam, blocked.lam)
    assert M._simplex_block_size(12, 5) < 10**6  # memory bounded


def test_blands_rule_from_the_start_gives_the_same_margins(monkeypatch, force_simplex):
    rng = np.random.default_rng(4)
    a, b = _degenerate(rng, 120, 20, 6)
    lo, hi = _box(rng, 6)
    dantzig = M.box_margin(a, b, lo, hi)
    monkeypatch.setattr(limits, "MARGIN_BLAND_AFTER", -(10**6))
    bland = M.box_margin(a, b, lo, hi)
    assert np.abs(dantzig.margin - bland.margin).max() <= 1e-12
    assert np.abs(bland.margin - _highs(a, b, lo, hi)).max() <= 1e-9


def test_uncertified_states_go_to_highs(monkeypatch, force_simplex):
    rng = np.random.default_rng(5)
    a, b = _rows(rng, 10, 8, 4)
    lo, hi = _box(rng, 4)
    ref = _highs(a, b, lo, hi)
    monkeypatch.setattr(
        M, "STATS", {"blocks": 0, "states": 0, "pivots": 0, "fallbacks": 0, "gap": 0}
    )
    monkeypatch.setattr(limits, "MARGIN_CERTIFICATE_GAP", -1.0)  # no certificate passes
    got = M.box_margin(a, b, lo, hi)
    assert M.STATS["fallbacks"] == 10
    assert np.abs(got.margin - ref).max() <= 1e-9
    _check_certificate(got, a, b, lo, hi, tol=1e-8)
    monkeypatch.setattr(limits, "MARGIN_CERTIFICATE_GAP", 1e-12)
    monkeypatch.setattr(M, "_max_pivots", lambda l, n: 0)  # out of pivots
    got = M.box_margin(a, b, lo, hi)
    assert M.STATS["fallbacks"] == 20
    assert np.abs(got.margin - ref).max() <= 1e-9


def test_badly_scaled_rows_are_certified_or_re_solved(force_simplex):
    # box_margin takes rows of any positive scaling: norms 1e-6 .. 1e6 in one state
    rng = np.random.default_rng(1)
    scale = np.array([1e-6, 1, 1e6, 1, 1, 1, 1, 1, 1, 1])[None, :, None]
    a = rng.normal(size=(50, 10, 4)) * scale
    b = rng.normal(size=(50, 10))
    lo, hi = -np.ones(4), np.ones(4)
    got = M.box_margin(a, b, lo, hi)
    ref = _highs(a, b, lo, hi)
    assert np.abs(got.margin - ref).max() <= 1e-9
    _check_certificate(got, a, b, lo, hi)


def test_the_certificate_gap_is_tiny_on_unit_rows(monkeypatch, force_simplex):
    monkeypatch.setattr(
        M, "STATS", {"blocks": 0, "states": 0, "pivots": 0, "fallbacks": 0, "gap": 0}
    )
    rng = np.random.default_rng(11)
    for n, l in [(3, 100), (24, 100), (12, 300)]:
        a, b = _rows(rng, 50, l, n)
        M.box_margin(a, b, -np.ones(n), np.ones(n))
    assert M.STATS["fallbacks"] == 0 and M.STATS["gap"] < 1e-13


@pytest.mark.parametrize("l", [2, 4])  # both paths: the enumeration returned +inf here
def test_nonfinite_rows_have_no_margin(l):
    rng = np.random.default_rng(6)
    a, b = _rows(rng, 5, l, 3)
    b[1, 1] = np.nan
    a[3, 0, 1] = np.inf
    got = M.box_margin(a, b, -np.ones(3), np.ones(3))
    assert np.isnan(got.margin[[1, 3]]).all() and (got.lam[[1, 3]] == 0).all()
    ok = [0, 2, 4]
    ref = _highs(a[ok], b[ok], -np.ones(3), np.ones(3))
    assert np.abs(got.margin[ok] - ref).max() <= 1e-9


@pytest.mark.parametrize(
    "lo, hi, what",
    [
        (np.full(3, -np.inf), np.ones(3), "finite input box"),
        (np.ones(3), -np.ones(3), "lo <= hi"),
        (-np.ones(4), np.ones(4), "shape"),
    ],
)
def test_bad_boxes_and_shapes_are_refused(lo, hi, what):
    with pytest.raises(UsageError, match=what):
        M.box_margin(np.zeros((2, 3, 3)), np.zeros((2, 3)), lo, hi)


def test_no_rows_and_no_states():
    assert np.isinf(
        M.box_margin(np.zeros((3, 0, 6)), np.zeros((3, 0)), -np.ones(6), np.ones(6)).margin
    ).all()
    got = M.box_margin(np.zeros((0, 30, 6)), np.zeros((0, 30)), -np.ones(6), np.ones(6))
    assert got.margin.shape == (0,) and got.lam.shape == (0, 30)


def test_limits_scale_polynomially():
    # the old enumeration refused 17 constraints; now thousands pass and only absurd sizes fail
    assert M.check_margin_size(500) == (504 * 5) * (500 + 7)
    assert M.check_margin_size(100, 24) > 0
    with pytest.raises(UsageError, match="MAX_MARGIN_SECONDS_PER_STATE"):
        M.check_margin_size(10**4, 24)


def test_twenty_constraints_verify(tmp_path):
    # the example: 20 constraints did not finish in 150 s
    cons = ", ".join(
        f"{{name: c{i}, center: [{20 + 3 * (i % 10)}, {3 * (i // 10)}, 0], keep: outside, "
        "radius: 1.0, gamma: 2.0, mu: 10.0}"
        for i in range(20)
    )
    p = tmp_path / "c20.yaml"
    p.write_text(
        "name: many-20\nsystem: {manifold: R3, mass: 1.0}\n"
        "reference: {kind: constant, point: [1, 0, 0]}\n"
        f"constraints: [{cons}]\n"
        "clf: {alpha: 4, eps: 1, eta: 1}\ninitial: {q: [0, 0, 0]}\n"
        "verification: {samples: 600, position_bounds: {lower: [-5, -5, -5], upper: [5, 5, 5]}}\n"
    )
    rep = verify_spec(
        gc.load_spec(p), probes=16, lipschitz_pairs=4, margin_pairs=50, on_d_samples=20
    ).to_json()
    assert rep["verdict"] in ("pass", "inconclusive")
    assert rep["feasibility"]["infeasible"] == 0 and rep["feasibility"]["min_margin"] > 0
