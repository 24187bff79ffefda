"""The compiled exact margin of the verify chunk (``fast/verify_chunk.py: margin_state``) against
``verify.margin.box_margin``, its numpy oracle, for any number of rows ``l`` and any input
dimension ``n`` (issue 12 item 4).

The compiled margin takes the path ``box_margin`` takes (the closed form for ``n = 3, l <= 2``,
else the certified simplex with the same tableau, start corner and pivot rules), one state at a
time: the margins and the multipliers agree to rounding (the sums run in another order), and
both are checked against HiGHS, an independent LP solver.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from geocbf_spec.errors import UsageError
from geocbf_spec.fast import kernels as K
from geocbf_spec.fast import verify_chunk as V
from geocbf_spec.verify import limits
from geocbf_spec.verify import margin as M

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-12
"""Agreement of the two paths' margins and multipliers (absolute on unit rows, relative to the
size of the terms of ``F`` otherwise)."""

pytestmark = pytest.mark.skipif(not K.AVAILABLE, reason="numba is a declared dependency")

DIMS = (1, 2, 3, 6, 24)
ROWS = (1, 2, 3, 5, 20, 100)


def _rows(rng: np.random.Generator, S: int, l: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows with offsets of both signs, shifted per state by up to the reach of a unit row
    in the box or by the depth of the lowest of ``l`` offsets (feasible and infeasible states
    for every ``l`` and ``n``)."""
    a = rng.normal(size=(S, l, n))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    shift = rng.uniform(-1.5 * np.sqrt(2.0 * np.log(l + 1.0)) - 1.0, 2.0 * np.sqrt(n), (S, 1))
    return a, rng.normal(size=(S, l)) * 1.5 + 0.3 - shift


def _scale(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``1 + max_i (|b_i| + |a_i| . max(|lo|, |hi|))`` per state: the size of F's terms."""
    return 1.0 + (np.abs(b) + np.abs(a) @ np.maximum(np.abs(lo), np.abs(hi))).max(axis=1)


def _assert_same(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Any:
    ref = M.box_margin(a, b, lo, hi)
    got = M.compiled_box_margin(a, b, lo, hi)
    scale = _scale(a, b, lo, hi)
    fin = np.isfinite(ref.margin)
    assert np.array_equal(np.isfinite(got.margin), fin)
    assert np.all(np.abs(got.margin[fin] - ref.margin[fin]) <= TOL * scale[fin])
    assert np.all(np.abs(got.lam - ref.lam) <= TOL)
    return got


@pytest.mark.parametrize("n", DIMS)
@pytest.mark.parametrize("l", ROWS)
def test_compiled_margin_is_box_margin(n, l):
    rng = np.random.default_rng(100 * n + l)
    S = 200 if l * n < 500 else 60
    a, b = _rows(rng, S, l, n)
    lo = -rng.uniform(0.5, 3.0, n)
    hi = rng.uniform(0.5, 3.0, n)
    got = _assert_same(a, b, lo, hi)
    assert (got.margin < 0).any() and (got.margin > 0).any()  # both verdicts are exercised
    # the multipliers are a certificate: in the simplex, and F(lambda) is the margin
    assert np.all(got.lam >= 0) and np.allclose(got.lam.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    F = M.dual_value(got.lam, a, b, lo, hi)
    assert np.all(np.abs(F - got.margin) <= TOL * _scale(a, b, lo, hi))
    # and HiGHS (an independent LP) agrees on a few states
    for s in range(0, S, max(1, S // 6)):
        assert abs(M.margin_linprog(a[s], b[s], lo, hi) - got.margin[s]) <= 1e-8


@pytest.mark.parametrize("n", (1, 3, 24))
def test_zero_rows_are_points_of_d(n):
    """A row ``a_i = 0`` (a point of D, kept unscaled by ``scaled_rows``) only counts by its
    sign: ``b_i < 0`` caps the margin at ``b_i`` whatever the input."""
    rng = np.random.default_rng(n)
    for l in (1, 2, 3, 7, 20):
        a, b = _rows(rng, 150, l, n)
        a[:50, 0] = 0.0  # one zero row
        a[50:100] = 0.0  # every row zero: the margin is min_i b_i
        lo, hi = np.full(n, -1.0), np.full(n, 2.0)
        got = _assert_same(a, b, lo, hi)
        assert np.allclose(got.margin[50:100], b[50:100].min(axis=1), rtol=0, atol=1e-15)
        scale = _scale(a, b, lo, hi)
        assert np.all(got.margin[:50] <= b[:50, 0] + TOL * scale[:50])  # to rounding


@pytest.mark.parametrize("n", (2, 3, 6))
def test_infeasible_states(n):
    """Offsets far below zero: every margin is negative (the hard rows are infeasible in the
    box), binding rows carry the multipliers."""
    rng = np.random.default_rng(7 + n)
    for l in (1, 3, 10, 40):
        a, b = _rows(rng, 100, l, n)
        b -= 10.0
        got = _assert_same(a, b, np.full(n, -1.0), np.full(n, 1.0))
        assert np.all(got.margin < 0)


@pytest.mark.parametrize("n", (2, 3, 5))
def test_ties(n):
    """Duplicated, antiparallel and axis-aligned rows, equal offsets, a symmetric box and a box
    of zero width in one coordinate: the optimum is degenerate (several bases, several
    multipliers), and both paths choose the same one (the same pivot rules)."""
    rng = np.random.default_rng(n)
    l, S = 6, 240
    a, b = _rows(rng, S, l, n)
    a[:, 1] = a[:, 0]  # duplicated row
    a[:, 2] = -a[:, 0]  # antiparallel
    a[:60, 3] = 0.0
    a[:60, 3, 0] = 1.0  # axis-aligned
    a[:60, 4] = 0.0
    a[:60, 4, 0] = -1.0
    b[:, 1] = b[:, 0]
    b[60:120] = 0.5  # equal offsets
    boxes = [(np.full(n, -1.0), np.full(n, 1.0))]
    lo, hi = np.full(n, -1.0), np.full(n, 1.0)
    lo[0] = hi[0] = 0.25  # zero width
    boxes.append((lo, hi))
    for lo, hi in boxes:
        _assert_same(a, b, lo, hi)
        _assert_same(np.round(a, 1), np.round(b, 1), lo, hi)  # many exact ties


def test_rows_that_are_not_finite_have_no_margin():
    rng = np.random.default_rng(3)
    for l, n in ((2, 3), (5, 3), (4, 6)):
        a, b = _rows(rng, 20, l, n)
        a[3, 0, 0] = np.nan
        b[5, 1] = np.inf
        with np.errstate(invalid="ignore"):  # the numpy oracle's inf * 0
            got = _assert_same(a, b, np.full(n, -1.0), np.full(n, 1.0))
        assert np.isnan(got.margin[[3, 5]]).all() and not got.lam[[3, 5]].any()
        assert np.isfinite(np.delete(got.margin, [3, 5])).all()


def test_a_failed_certificate_goes_to_highs(monkeypatch):
    """A planted certificate failure (a negative gap: no state can pass) flags every simplex
    state; each one is re-solved by HiGHS, as on the numpy path."""
    rng = np.random.default_rng(11)
    a, b = _rows(rng, 30, 6, 3)
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    params = M.compiled_params(6, 3)
    assert params is not None
    mi, mf = params
    m, lam, ok = np.zeros(30), np.zeros((30, 6)), np.ones(30, dtype=bool)
    V.margins(a, b, lo, hi, mi, mf, m, lam, ok)
    assert ok.all()  # certified as configured
    monkeypatch.setattr(limits, "MARGIN_CERTIFICATE_GAP", -1.0)
    mi, mf = M.compiled_params(6, 3)  # type: ignore[misc]
    V.margins(a, b, lo, hi, mi, mf, m, lam, ok)
    assert not ok.any()
    before = M.STATS["fallbacks"]
    got = M.compiled_box_margin(a, b, lo, hi)
    assert M.STATS["fallbacks"] - before == 30
    highs = np.array([M.margin_linprog(a[s], b[s], lo, hi) for s in range(30)])
    assert np.allclose(got.margin, highs, rtol=0, atol=1e-9)
    ref = M.box_margin(a, b, lo, hi)  # the numpy path falls back the same way
    assert np.array_equal(got.margin, ref.margin) and np.array_equal(got.lam, ref.lam)


def _fallback_states(monkeypatch: Any, fn: Any, a: Any, b: Any, lo: Any, hi: Any) -> set[int]:
    """The states that ``fn`` re-solves by HiGHS (recorded by their row offsets)."""
    seen: set[int] = set()
    solve = M._linprog_state
    index = {b[s].tobytes(): s for s in range(b.shape[0])}

    def record(a1: Any, b1: Any, lo1: Any, hi1: Any) -> Any:
        seen.add(index[np.ascontiguousarray(b1).tobytes()])
        return solve(a1, b1, lo1, hi1)

    monkeypatch.setattr(M, "_linprog_state", record)
    fn(a, b, lo, hi)
    monkeypatch.setattr(M, "_linprog_state", solve)
    return seen


def test_blands_rule_and_the_pivot_budget_are_the_numpy_paths(monkeypatch):
    """The same pivots, state by state: with Bland's rule from pivot 20 on
    (``MARGIN_BLAND_AFTER = 0``) and a budget of 50 pivots (``MARGIN_PIVOTS_PER_ROW = 0``),
    the states that run out of pivots (and go to HiGHS) are the very same on both paths, and
    the margins and multipliers agree."""
    rng = np.random.default_rng(5)
    a, b = _rows(rng, 300, 20, 24)
    lo, hi = np.full(24, -2.0), np.full(24, 2.0)
    monkeypatch.setattr(limits, "MARGIN_BLAND_AFTER", 0)
    M.STATS["pivots"] = M.STATS["blocks"] = 0
    _assert_same(a, b, lo, hi)
    assert M.STATS["pivots"] > 20  # Bland's rule was reached
    monkeypatch.setattr(limits, "MARGIN_PIVOTS_PER_ROW", 0)
    ref = _fallback_states(monkeypatch, M.box_margin, a, b, lo, hi)
    got = _fallback_states(monkeypatch, M.compiled_box_margin, a, b, lo, hi)
    assert 10 < len(ref) < 290  # some states ran out, most did not
    assert got == ref
    _assert_same(a, b, lo, hi)


def test_the_compiled_margin_refuses_what_box_margin_refuses():
    with pytest.raises(UsageError, match="compiled_box_margin: expected a of shape"):
        M.compiled_box_margin(np.zeros((2, 3, 4)), np.zeros((2, 3)), np.zeros(3), np.ones(3))
    with pytest.raises(UsageError, match="lo <= hi"):
        M.compiled_box_margin(np.zeros((2, 3, 3)), np.zeros((2, 3)), np.ones(3), np.zeros(3))
    with pytest.raises(UsageError, match="MARGIN_BLOCK_BYTES"):
        M.compiled_box_margin(np.zeros((1, 10**6, 3)), np.zeros((1, 10**6)), -np.ones(3),
                              np.ones(3))  # fmt: skip
    out = M.compiled_box_margin(np.zeros((4, 0, 3)), np.zeros((4, 0)), -np.ones(3), np.ones(3))
    assert np.all(out.margin == np.inf) and out.lam.shape == (4, 0)


def test_the_workspace_is_one_state_and_bounded():
    """Memory of the compiled margin: one tableau ``(l + n + 1) x (n + 2)`` whatever the number
    of states (the issue's 139 GiB came from a state-by-candidate array)."""
    T, labels, vec = V.workspace(500, 3)
    assert T.shape == (504, 5) and labels.shape == (2, 503) and vec.shape == (6, 504)


def test_numba_disable_jit_runs_the_same_source():
    """``NUMBA_DISABLE_JIT=1``: the same functions run as plain Python, with the same numbers."""
    code = (
        "import sys, numpy as np; from geocbf_spec.verify import margin as M;"
        "rng = np.random.default_rng(2); out = [];"
        "exec('for l, n in ((2, 3), (4, 3), (7, 6)):\\n"
        " a = rng.normal(size=(12, l, n)); a /= np.linalg.norm(a, axis=-1, keepdims=True);"
        " b = rng.normal(size=(12, l)); lo, hi = -np.ones(n), np.ones(n);"
        " g = M.compiled_box_margin(a, b, lo, hi); r = M.box_margin(a, b, lo, hi);"
        " out.append(float(np.abs(g.margin - r.margin).max() + np.abs(g.lam - r.lam).max()))');"
        "import numba; print(numba.config.DISABLE_JIT, max(out))"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(ROOT))
    out = subprocess.check_output([sys.executable, "-c", code], cwd=ROOT, env=env, text=True)
    out = out.split()
    assert out[0] in ("1", "True") and float(out[1]) <= TOL
