"""The interval type: enclosures contain the point values, for every operation and end to end
for the constraint rows (the production code run on intervals) on R3 and S2."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geocbf_spec.rows import cbf_rows
from geocbf_spec.verify import certify as C
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.interval import Interval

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
