"""The interval type: enclosures contain the point values, for every operation and end to end
for the constraint rows (the production code run on intervals) on R3 and S2."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geocbf_spec.rows import cbf_rows
from geocbf_spec.spec import load_spec
from geocbf_spec.verify import certify as C
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.interval import Interval, seed_affine

SPECS = Path(__file__).resolve().parents[1] / "specs"

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
width = st.floats(0.0, 10.0, allow_nan=False, allow_infinity=False)
frac = st.floats(0.0, 1.0)


def _iv(c: float, w: float) -> Interval:
    return Interval(np.array([c - w]), np.array([c + w]))


def _pt(iv: Interval, t: float) -> float:
    return float(iv.lo[0] + t * (iv.hi[0] - iv.lo[0]))


BINARY = [np.add, np.subtract, np.multiply, np.maximum, np.minimum]


@settings(max_examples=300, deadline=None)
@given(finite, width, finite, width, frac, frac, st.sampled_from(BINARY))
def test_binary_ops_enclose(a: float, wa: float, b: float, wb: float, s: float, t: float, op):
    x, y = _iv(a, wa), _iv(b, wb)
    px, py = _pt(x, s), _pt(y, t)
    r = op(x, y)
    assert r.lo[0] <= op(px, py) <= r.hi[0]


@settings(max_examples=300, deadline=None)
@given(finite, width, finite, width, frac, frac)
def test_division_encloses(a: float, wa: float, b: float, wb: float, s: float, t: float):
    x, y = _iv(a, wa), _iv(b, wb)
    px, py = _pt(x, s), _pt(y, t)
    r = x / y
    if py != 0.0:
        assert r.lo[0] <= px / py <= r.hi[0]
    if y.lo[0] <= 0.0 <= y.hi[0]:
        assert r.hi[0] == math.inf


UNARY = [
    (np.negative, lambda v: -v, -1e3),
    (np.square, lambda v: v * v, -1e3),
    (np.absolute, abs, -1e3),
    (np.sqrt, math.sqrt, 0.0),
    (np.sin, math.sin, -1e3),
    (np.cos, math.cos, -1e3),
    (lambda v: v**3, lambda v: v**3, -1e3),
    (lambda v: v**4, lambda v: v**4, -1e3),
]


@settings(max_examples=400, deadline=None)
@given(st.floats(0.0, 1e3), width, frac, st.sampled_from(range(len(UNARY))))
def test_unary_ops_enclose(c: float, w: float, s: float, k: int):
    op, ref, least = UNARY[k]
    x = Interval(np.array([max(least, c - 500.0 - w)]), np.array([c - 500.0 + w]))
    if x.lo[0] > x.hi[0]:
        return
    p = _pt(x, s)
    if p < least:
        return
    r = op(x)
    assert r.lo[0] <= ref(p) <= r.hi[0]


def test_trig_extrema_are_exact():
    s = np.sin(Interval(np.array([1.0]), np.array([2.0])))
    assert s.hi[0] == 1.0 and s.lo[0] < math.sin(1.0)
    c = np.cos(Interval(np.array([3.0]), np.array([3.5])))
    assert c.lo[0] == -1.0
    full = np.sin(Interval(np.array([0.0]), np.array([7.0])))
    assert (full.lo[0], full.hi[0]) == (-1.0, 1.0)


def test_outward_rounding_is_strict():
    # 0.1 + 0.2 is not a float: the enclosure must straddle the rounded sum
    r = Interval(np.array([0.1])) + Interval(np.array([0.2]))
    assert r.lo[0] < 0.1 + 0.2 < r.hi[0]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_matmul_vecdot_sum_enclose(seed: int):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(4, 2, 3))
    B = rng.normal(size=(4, 3, 3))
    w = rng.uniform(0, 0.1, size=A.shape)
    AI = Interval(A - w, A + w)
    BI = Interval(B - 0.05, B + 0.05)
    Ap = A + w * rng.uniform(-1, 1, size=A.shape)
    Bp = B + 0.05 * rng.uniform(-1, 1, size=B.shape)
    assert np.matmul(AI, BI).contains(np.matmul(Ap, Bp)).all()
    assert np.vecdot(AI, AI).contains(np.vecdot(Ap, Ap)).all()
    assert np.vecdot(AI, BI[:, :2]).contains(np.vecdot(Ap, Bp[:, :2])).all()
    assert AI.sum(axis=(1, 2)).contains(Ap.sum(axis=(1, 2))).all()
    assert np.stack([AI, AI], -1).contains(np.stack([Ap, Ap], -1)).all()


def test_conversion_to_floats_refuses():
    x = Interval(np.zeros(3), np.ones(3))
    with pytest.raises(TypeError):
        np.asarray(x)
    with pytest.raises(TypeError):
        float(x[0])
    with pytest.raises(TypeError):
        bool(x[0])
    with pytest.raises(TypeError):
        np.exp(x)  # not supported: refused, never silently wrong


ROW_SPECS = [
    "paper_fig2_point_mass.yaml",
    "paper_fig3_spherical_pendulum.yaml",
    "drone_room.yaml",
]


def _static_spec(name: str):
    """The spec without its moving constraints (the cells have no time axis)."""
    import yaml

    from geocbf_spec.spec import validate_spec_data

    data = yaml.safe_load((SPECS / name).read_text())
    data["constraints"] = [c for c in data["constraints"] if not isinstance(c.get("center"), dict)]
    return validate_spec_data(data)


@pytest.mark.parametrize("name", ROW_SPECS)
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-4, 1e-2, 0.2]))
def test_rows_enclosures_contain_point_rows(name: str, seed: int, scale: float):
    """The production rows (cbf_rows, the shapes, the manifold) run on the chart cells' interval
    states enclose the float rows at states sampled in the cells, on every chart."""
    ctx = VerifyContext(_static_spec(name), 0)
    charts = C.charts_for(ctx)
    assert not isinstance(charts, str), charts
    rng = np.random.default_rng(seed)
    man, cs = ctx.manifold, ctx.constraints
    vb = float(ctx.domain.velocity_bound)
    for ch in charts:
        x = ch.lo + (ch.hi - ch.lo) * rng.random((6, ch.lo.shape[0]))
        w = scale * (ch.hi - ch.lo)
        lo, hi = np.maximum(ch.lo, x - w), np.minimum(ch.hi, x + w)
        ev = C._evaluate(ctx, ch, lo, hi, vb)
        for _ in range(4):
            xp = lo + (hi - lo) * rng.random(lo.shape)
            q, v0 = ch.state(xp)
            v = C._into_ball(v0, vb)
            g, h, phi0, phi1 = cbf_rows(man, cs, q, v, man.drift(q, v), man.input_matrix(q), 0.0)
            assert ev["g"].contains(g).all()
            assert ev["h"].contains(h).all()
            assert ev["phi0"].contains(phi0).all()
            d = phi1 + cs.mu * np.maximum(h, 0.0) ** 3
            assert ev["d"].contains(d).all()
            assert ev["q"].contains(q).all()
            # the mean-value lower bound of phi0 . u + d (intersected with the natural one) is
            # below the row at every state of the cell, for any input u of the box
            u = ctx.lo + (ctx.hi - ctx.lo) * rng.random((lo.shape[0], ctx.lo.shape[0]))
            row = np.einsum("sln,sn->sl", phi0, u) + d
            assert (ev["lower"](u) <= row).all()


# ---------------------------------------------------------------- affine forms (verify --certify)
AFFINE_UNARY = [
    (np.square, lambda v: v * v, -1e3),
    (np.absolute, np.abs, -1e3),
    (np.sqrt, np.sqrt, 0.0),
    (np.sin, np.sin, -1e3),
    (np.cos, np.cos, -1e3),
    (lambda v: v**3, lambda v: v**3, -1e3),
    (lambda v: 1.0 / v, lambda v: 1.0 / v, -1e3),
    (lambda v: np.maximum(v, 0.0), lambda v: np.maximum(v, 0.0), -1e3),
    (lambda v: np.minimum(v, 1.0), lambda v: np.minimum(v, 1.0), -1e3),
]


def _affine_cell(c: Any, w: Any):
    """A 2-D cell ``[c - w, c + w]`` seeded as affine forms, and a function giving the point of
    the cell at normalised coordinates ``t in [0, 1]^2``."""
    lo, hi = (
        np.asarray(c, float) - np.asarray(w, float),
        np.asarray(c, float) + np.asarray(w, float),
    )
    A, _, _ = seed_affine(lo[None], hi[None])
    return A, lambda t: lo + np.asarray(t) * (hi - lo)


@settings(max_examples=400, deadline=None)
@given(finite, finite, width, width, frac, frac, st.sampled_from(range(len(AFFINE_UNARY))))
def test_affine_unary_ops_enclose(a: float, b: float, wa: float, wb: float, s: float, t: float,
                                  k: int):  # fmt: skip
    """``f(x0 + 0.3 x1 - x0 x1 / 50)`` on an affine cell contains the float value at a point."""
    op, ref, least = AFFINE_UNARY[k]
    A, point = _affine_cell([a / 100.0, b / 100.0], [wa / 10.0, wb / 10.0])
    x0, x1 = A[:, 0], A[:, 1]
    z = x0 + 0.3 * x1 - x0 * x1 / 50.0
    p = point([s, t])
    pz = p[0] + 0.3 * p[1] - p[0] * p[1] / 50.0
    if pz < least or (k == 6 and pz == 0.0):
        return
    enc = op(z).hull()
    with np.errstate(all="ignore"):
        val = ref(np.array([pz]))
    assert enc.lo[0] <= val[0] <= enc.hi[0]


@settings(max_examples=300, deadline=None)
@given(finite, finite, width, width, frac, frac, st.sampled_from(BINARY))
def test_affine_binary_ops_enclose(a: float, b: float, wa: float, wb: float, s: float, t: float,
                                   op):  # fmt: skip
    A, point = _affine_cell([a, b], [wa, wb])
    p = point([s, t])
    x, y = A[:, 0] * A[:, 1] - A[:, 1], A[:, 0] + A[:, 1] * 0.5
    px, py = p[0] * p[1] - p[1], p[0] + p[1] * 0.5
    enc = op(x, y).hull()
    assert enc.lo[0] <= op(px, py) <= enc.hi[0]


@pytest.mark.parametrize("name", ROW_SPECS)
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-4, 1e-2, 0.2]))
def test_affine_rows_contain_point_rows(name: str, seed: int, scale: float):
    """The production rows run on affine forms of the chart cells enclose the float rows at
    states sampled in the cells, on every chart (g, h, phi0, d and the speed)."""
    ctx = VerifyContext(_static_spec(name), 0)
    charts = C.charts_for(ctx)
    assert not isinstance(charts, str), charts
    rng = np.random.default_rng(seed)
    vb = float(ctx.domain.velocity_bound)
    for ch in charts:
        x = ch.lo + (ch.hi - ch.lo) * rng.random((6, ch.lo.shape[0]))
        w = scale * (ch.hi - ch.lo)
        lo, hi = np.maximum(ch.lo, x - w), np.minimum(ch.hi, x + w)
        A, _, _ = seed_affine(lo, hi)
        with np.errstate(all="ignore"):
            _, v0A, gA, hA, p0A, dA = C._rows_at(ctx, ch, A, vb)
        encs = [v.hull() for v in (gA, hA, p0A, dA)]
        for _ in range(4):
            xp = lo + (hi - lo) * rng.random(lo.shape)
            _, v0, g, h, p0, d = C._rows_at(ctx, ch, xp, vb)
            for enc, val in zip(encs, (g, h, p0, d), strict=True):
                assert enc.contains(val).all()
            assert np.vecdot(v0A, v0A).hull().contains(np.vecdot(v0, v0)).all()


@pytest.mark.parametrize(
    "name", ["paper_fig2_point_mass.yaml", "paper_fig3_spherical_pendulum.yaml"]
)
def test_affine_policy_certified_cells_hold_feasible_states(name: str):
    """Cells that the affine input policy certifies: the policy's input (inside the box) meets
    every row at states of C sampled in them -- the bound the certificate used is a real bound."""
    ctx = VerifyContext(load_spec(SPECS / name), 0)
    vb = float(ctx.domain.velocity_bound)
    rng = np.random.default_rng(5)
    hits = 0
    for ch in C.charts_for(ctx):  # type: ignore[union-attr]
        x = ch.lo + (ch.hi - ch.lo) * rng.random((4000, ch.lo.shape[0]))
        q, v0 = ch.state(x)
        keep = ctx.analyse(np.asarray(q), np.asarray(C._into_ball(v0, vb))).in_c
        x = x[keep & (np.linalg.norm(np.asarray(v0), axis=-1) < vb)][:100]  # cells about C
        w = 0.006 * (ch.hi - ch.lo)
        lo, hi = np.maximum(ch.lo, x - w), np.minimum(ch.hi, x + w)
        qc, vc0 = ch.state(0.5 * lo + 0.5 * hi)
        an = ctx.analyse(np.asarray(qc), np.asarray(C._into_ball(vc0, vb)))
        a, b = ctx.scaled(an.rows)
        A, m, half = seed_affine(lo, hi)
        with np.errstate(all="ignore"):
            _, _, _, _, p0A, dA = C._rows_at(ctx, ch, A, vb)
        for u0 in C._centre_input(a, b, an.margin.margin, an.margin.lam, ctx.lo, ctx.hi):
            with np.errstate(all="ignore"):
                ok, _, Ub, _ = C._policy_for(ctx, A, p0A, dA, lo, u0)
            hits += int(ok.sum())
            for _ in range(4):
                xp = lo + (hi - lo) * rng.random(lo.shape)
                u = u0 + np.einsum("snd,sd->sn", Ub, (xp - m) / half)
                _, _, g, h, p0, d = C._rows_at(ctx, ch, xp, vb)
                row = np.einsum("sln,sn->sl", p0, u) + d
                inc = (g >= 0).all(-1) & (h >= 0).all(-1)
                assert (row[ok & inc] >= -1e-9).all()
                assert ((u[ok] >= ctx.lo) & (u[ok] <= ctx.hi)).all()
    assert hits > 50


@pytest.mark.parametrize(
    "name", ["paper_fig2_point_mass.yaml", "paper_fig3_spherical_pendulum.yaml"]
)
@pytest.mark.parametrize("scale", [0.004, 0.05, 0.3])
def test_tangent_minorant_of_d_is_below_d_at_every_sampled_state(name: str, scale: float):
    """certify's second lower bound of ``d = phi1 + mu max(h, 0)^3`` (the tangent of the cube
    at the cell's lowest h): at sampled states of the cell, the form's lower end at that
    state's own coordinates is below the exact d -- a pointwise check, stronger than the hull."""
    ctx = VerifyContext(load_spec(SPECS / name), 0)
    vb = float(ctx.domain.velocity_bound)
    rng = np.random.default_rng(11)
    for ch in C.charts_for(ctx):  # type: ignore[union-attr]
        x = ch.lo + (ch.hi - ch.lo) * rng.random((60, ch.lo.shape[0]))
        w = scale * (ch.hi - ch.lo)
        lo, hi = np.maximum(ch.lo, x - w), np.minimum(ch.hi, x + w)
        A, m, half = seed_affine(lo, hi)
        with np.errstate(all="ignore"):
            _, _, _, hA, _, phi1A = C._parts_at(ctx, ch, A, vb)
            dm = C._d_minorant(ctx.constraints.mu, hA, phi1A)
        for _ in range(6):
            xp = lo + (hi - lo) * rng.random(lo.shape)
            eps = (xp - m) / half  # (S, D) in [-1, 1]
            e = eps.T[:, :, None]  # (D, S, 1)
            lin = np.minimum(dm.lin.lo * e, dm.lin.hi * e).sum(axis=0)
            low = dm.c.lo + lin - dm.rad
            d = C._rows_at(ctx, ch, xp, vb)[5]
            slack = d - low
            assert (slack >= -1e-9 * (1.0 + np.abs(d))).all(), float(slack.min())
