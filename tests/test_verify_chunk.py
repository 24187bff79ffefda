"""The compiled verify chunk (``fast/verify_chunk.py``) against the numpy pipeline, its oracle.

What is the same arithmetic is compared bit for bit (the R-sequence cube points, the exact
margin of given rows); what is not (the rows kernels' last bits, the covering-probe dot
products, which numpy takes from BLAS) to 1e-12 relative, and every count, index and verdict
exactly, on the summaries of chunks and on whole ``verify`` reports.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.fast import kernels as K
from geocbf_spec.fast import verify_chunk as V
from geocbf_spec.tolerances import DEFAULT
from geocbf_spec.verify import feasibility as F
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.campaign import load_campaign
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.margin import box_margin, compiled_params
from geocbf_spec.verify.sampling import Proposal

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(probes=64, lipschitz_pairs=12, margin_pairs=200, on_d_samples=300)
KW = dict(taus=(1e-1, 1e-2, 1e-3), keep=64, tail=64, tau_away=0.1, margin_tol=1e-9)
REL = 1e-12
"""The agreement of numbers the two paths compute in a different order (module doc)."""

pytestmark = pytest.mark.skipif(not K.AVAILABLE, reason="numba is a declared dependency")


def _spec(name: str) -> Any:
    if name.startswith("verify/"):
        return load_campaign(ROOT / name)[1]
    return gc.load_spec(ROOT / name)


# one spec per compiled draw mode and manifold, with and without infeasible states
CASES = [
    "specs/paper_fig3_spherical_pendulum.yaml",  # S2 cap + sphere (Fig. 3)
    "specs/paper_fig2_point_mass.yaml",  # R3 shell + box (Fig. 2)
    "specs/so3_rigid_body_cones.yaml",  # SO3: numpy annulus draws + Haar
    "verify/fault_unequal_gamma_cones.yaml",  # S2, infeasible states
    "verify/fault_unequal_gamma_spheres.yaml",  # R3, infeasible states (distances to D)
    "verify/fault_pointing_keepout_small_torque.yaml",  # SO3 pointing shape, infeasible
    "verify/fault_thin_pocket_keepout.yaml",  # R3 box, one map (no proposal)
    "verify/control_pointing_keepout_speed_limit.yaml",  # speed shape
    "specs/pendulum_rotating_keepout.yaml",  # S2, a moving cone: states with a time
    "verify/fault_moving_obstacle_overtakes.yaml",  # R3, moving, infeasible states at t
]


def _rel(x: Any, y: Any) -> float:
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    assert x.shape == y.shape
    fin = np.isfinite(y)
    assert np.array_equal(np.isfinite(x), fin) and np.array_equal(x[~fin], y[~fin])
    if not fin.any():
        return 0.0
    return float(np.max(np.abs(x[fin] - y[fin]) / np.maximum(np.abs(y[fin]), 1e-300)))


def _probes(ctx: VerifyContext) -> tuple[Any, ...]:
    """Covering probes as verify makes them: with their times when a constraint moves."""
    rng = np.random.default_rng(5)
    q, v, t = ctx.domain.timed_states(rng.integers(10**6, 2 * 10**6, 64))
    return (q, v, t) if ctx.moving else (q, v)


def _assert_same_summary(a: F.ChunkSummary, b: F.ChunkSummary) -> None:
    for f in ("drawn", "accepted", "infeasible", "marginal"):
        assert getattr(a, f) == getattr(b, f), f
    for f in ("worst_idx", "near_d_counts", "binding", "cluster"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and np.array_equal(x, y), f
    for f in ("worst_m", "tail_phi0", "tail_psi0", "min_margin_away", "dist_d_min", "dist_d_max"):
        assert _rel(getattr(a, f), getattr(b, f)) <= REL, f
    if b.probe_nn is None:
        assert a.probe_nn is None
    else:  # a distance ~0 is sqrt(rounding) through arccos: compared absolutely there
        x, y = a.probe_nn, b.probe_nn
        big = y > 1e-6
        assert _rel(x[big], y[big]) <= REL
        assert np.all(np.abs(x[~big] - y[~big]) <= 1e-7)


@pytest.mark.parametrize("name", CASES)
def test_chunk_summary_is_the_numpy_summary(name):
    ctx = VerifyContext(_spec(name), 3)
    plan = F.chunk_plan(ctx)
    assert plan is not None, F.chunk_support(ctx)
    probes = _probes(ctx)
    for n0, n1 in ((0, 4096), (4096, 4133), (10, 40), (7, 8)):  # short chunks: short buffers
        a = plan.run(n0, n1, probes, **KW)
        assert a is not None
        _assert_same_summary(a, F.numpy_chunk(ctx, n0, n1, probes, **KW))
    # and the dispatch takes the compiled path
    a = F.run_chunk(ctx, 0, 512, probes, **KW)
    _assert_same_summary(a, F.numpy_chunk(ctx, 0, 512, probes, **KW))


def test_infeasible_chunks_exercise_every_statistic():
    ctx = VerifyContext(_spec("verify/fault_unequal_gamma_spheres.yaml"), 0)
    s = F.chunk_plan(ctx).run(0, 8192, _probes(ctx), **KW)  # type: ignore[union-attr]
    assert s is not None and s.infeasible > 100 and s.binding.sum() > 0
    assert s.cluster.sum() == s.infeasible and 0.0 < s.dist_d_min <= s.dist_d_max < np.inf
    assert s.worst_m[0] < 0 and np.all(np.diff(s.worst_m) >= 0)


def _draw_modes(ctx: VerifyContext) -> list[tuple[Any, int, np.ndarray, float]]:
    """(domain, mode, parameters, radius) of the maps the chunk compiles for ``ctx``."""
    plan = F.chunk_plan(ctx)
    assert plan is not None
    dom = ctx.domain
    out = []
    if plan.ii[V.II_MODE_K] >= 0:
        out.append((plan.plain_domain, int(plan.ii[V.II_MODE_K]), plan.dpk, dom.velocity_bound))
    if plan.ii[V.II_MODE_A] != V.DRAW_GIVEN:
        rad = plan.ff[V.FF_RADIUS_A]
        out.append((dom, int(plan.ii[V.II_MODE_A]), plan.dpa, rad))
    return out


@pytest.mark.parametrize("name", [*CASES[:3], CASES[6], CASES[8]])
def test_compiled_draws_are_the_sampler_stream(name):
    """The RNG stream is unchanged: the cube points are Domain.cube's bit for bit, and the
    states the compiled maps make are the numpy maps' to rounding (the same formulas in the same
    order; libm's sin/cos against numpy's may differ by an ulp)."""
    ctx = VerifyContext(_spec(name), 11)
    man = ctx.manifold
    mc = F.chunk_plan(ctx).ii[V.II_MC]  # type: ignore[union-attr]
    modes = _draw_modes(ctx)
    assert modes
    n0, n1 = 123_456, 123_456 + 3000
    idx = np.arange(n0, n1)
    npt = int(np.prod(man.point_shape))
    for dom, mode, dp, rad in modes:
        S = n1 - n0
        uo, qo, vo = np.zeros((S, dom.dim)), np.zeros((S, 9)), np.zeros((S, 3))
        alpha = np.asarray(F.ChunkPlan(ctx).alpha)
        V.draw_chunk(n0, n1, mc, mode, dp, dom.shift, alpha, man.cube_dim, man.dim, rad, uo, qo, vo)
        assert np.array_equal(uo, dom.cube(idx))
        q, v, _ = dom.timed_states(idx)
        assert np.max(np.abs(qo[:, :npt] - q.reshape(S, npt))) <= 1e-14
        assert np.max(np.abs(vo - v)) <= 1e-14 * max(1.0, rad)
        assert np.mean(qo[:, :npt] == q.reshape(S, npt)) > 0.5  # mostly the very same bits


def test_compiled_margin_is_box_margin_bit_for_bit():
    """The loop's margin is verify.margin's enumeration for l <= 2, in its order: the same
    numbers, also on hostile rows (antiparallel, parallel, axis-aligned, duplicated, tiny)."""
    rng = np.random.default_rng(0)
    S = 4000
    for l in (1, 2):
        a = rng.normal(size=(S, l, 3))
        a /= np.linalg.norm(a, axis=-1, keepdims=True)
        b = rng.normal(size=(S, l)) * rng.choice([1e-6, 0.1, 1.0, 50.0], size=(S, 1))
        if l == 2:
            k = S // 5
            a[:k, 1] = -a[:k, 0]  # antiparallel
            a[k : 2 * k, 1] = a[k : 2 * k, 0]  # duplicated direction
            a[2 * k : 3 * k] = 0.0
            a[2 * k : 3 * k, :, 0] = [1.0, -1.0]  # axis-aligned, opposite
            a[3 * k : 3 * k + 50, 1] = a[3 * k : 3 * k + 50, 0] * (1 + 1e-14)  # near-parallel
        boxes = (
            (np.full(3, -1.0), np.full(3, 1.0)),
            (np.array([-2.0, 0, -1]), np.array([0.5, 3, 1])),
        )
        for lo, hi in boxes:
            ref = box_margin(a, b, lo, hi)
            m, lam, ok = np.zeros(S), np.zeros((S, l)), np.zeros(S, dtype=bool)
            V.margins(a, b, lo, hi, *compiled_params(l, 3), m, lam, ok)  # type: ignore[misc]
            assert ok.all()
            assert np.array_equal(m, ref.margin)
            assert np.array_equal(lam, ref.lam)


def test_a_chunk_the_loop_declines_goes_to_numpy():
    """A degenerate row in C (here: every row, by a huge degenerate_row tolerance) stops the
    compiled loop; run_chunk then returns the numpy chunk itself."""
    spec = _spec("specs/paper_fig3_spherical_pendulum.yaml")
    ctx = VerifyContext(spec, 0, tolerances=dataclasses.replace(DEFAULT, degenerate_row=1e9))
    plan = F.chunk_plan(ctx)
    assert plan is not None
    probes = _probes(ctx)
    assert plan.run(0, 2000, probes, **KW) is None
    a = F.run_chunk(ctx, 0, 2000, probes, **KW)
    b = F.numpy_chunk(ctx, 0, 2000, probes, **KW)
    assert a.accepted == b.accepted > 0
    assert np.array_equal(a.worst_m, b.worst_m) and np.array_equal(a.probe_nn, b.probe_nn)


@pytest.mark.parametrize("name", ["specs/drone_room.yaml", "specs/spacecraft_sun_avoidance.yaml"])
def test_the_chunk_covers_many_rows(name):
    """10 rows (R3: halfspaces, ellipsoid, cylinders, moving balls, speed) and 3 pointing cones
    (SO3): the compiled chunk with its simplex margin (issue 12 item 4)."""
    ctx = VerifyContext(_spec(name), 0)
    assert ctx.constraints.size >= 3
    assert F.chunk_support(ctx) is None
    assert F.chunk_plan(ctx) is not None


def _r3_spec(l: int, fault: bool = False) -> Any:
    """Fig. 2 (R3) with ``l - 2`` more spherical obstacles, spread over the sphere of radius 2
    (a golden spiral, away from the initial state); ``fault``: the unequal-gamma thin shell of
    ``verify/fault_unequal_gamma_spheres.yaml`` (infeasible states) with the obstacles in it."""
    from geocbf_spec.build import initial_state_problems
    from geocbf_spec.spec import parse_yaml, validate_spec_data
    from geocbf_spec.verify.campaign import deep_merge

    data, _ = parse_yaml((ROOT / "specs/paper_fig2_point_mass.yaml").read_bytes())
    r_in, r_out, rad = (1.0, 1.2, 0.04) if fault else (1.0, 3.0, 0.15)
    g_in, g_out, mu = (4.0, 1.0, 1.0) if fault else (2.0, 2.0, 10.0)
    cons = [
        {"name": "inner", "center": [0, 0, 0], "keep": "outside", "radius": r_in,
         "gamma": g_in, "mu": mu},
        {"name": "outer", "center": [0, 0, 0], "keep": "inside", "radius": r_out,
         "gamma": g_out, "mu": mu},
    ]  # fmt: skip
    q0 = np.array([0.5 * (r_in + r_out), 0.0, 0.0])
    k, i = l - 2, 0
    while len(cons) < l:
        z = 1.0 - (2.0 * i + 1.0) / (2.0 * k + 2.0)
        th = np.pi * (3.0 - np.sqrt(5.0)) * i
        c = 0.5 * (r_in + r_out) * np.array([np.sqrt(1 - z * z) * np.cos(th),
                                             np.sqrt(1 - z * z) * np.sin(th), z])  # fmt: skip
        i += 1
        if np.linalg.norm(c - q0) > 4 * rad:
            cons.append({"name": f"obs{i}", "center": c.tolist(), "keep": "outside",
                         "radius": rad, "gamma": 2.0, "mu": mu})  # fmt: skip
    data = deep_merge(data, {"constraints": cons, "initial": {"q": q0.tolist()}})
    return validate_spec_data(data, validators=(initial_state_problems,))


@pytest.mark.parametrize("l", [3, 5, 10, 20, 100])
@pytest.mark.parametrize("fault", [False, True])
def test_chunk_summary_with_many_rows(l, fault):
    """l = 3..10 rows: the compiled chunk (its simplex margin) is the numpy chunk's summary;
    with the thin shell, infeasible states and their binding rows too."""
    ctx = VerifyContext(_r3_spec(l, fault), 4)
    assert ctx.constraints.size == l
    plan = F.chunk_plan(ctx)
    assert plan is not None, F.chunk_support(ctx)
    probes = _probes(ctx)
    for n0, n1 in ((0, 4096), (4096, 4133), (7, 8)):
        a = plan.run(n0, n1, probes, **KW)
        assert a is not None
        _assert_same_summary(a, F.numpy_chunk(ctx, n0, n1, probes, **KW))
    if fault:
        assert a is not None
        s = plan.run(0, 8192, probes, **KW)
        assert s is not None and s.infeasible > 0 and s.binding.sum() > 0


@pytest.mark.parametrize("name", ["specs/drone_room.yaml", "specs/spacecraft_sun_avoidance.yaml"])
def test_chunk_summary_of_the_many_row_specs(name):
    ctx = VerifyContext(_spec(name), 3)
    plan = F.chunk_plan(ctx)
    assert plan is not None
    probes = _probes(ctx)
    for n0, n1 in ((0, 4096), (10, 40)):
        a = plan.run(n0, n1, probes, **KW)
        assert a is not None
        _assert_same_summary(a, F.numpy_chunk(ctx, n0, n1, probes, **KW))


def test_a_failed_certificate_sends_the_chunk_to_numpy(monkeypatch):
    """A planted certificate failure (a negative gap) stops the compiled loop at the first
    simplex margin; run_chunk then returns the numpy chunk, which re-solves by HiGHS."""
    from geocbf_spec.verify import limits

    ctx = VerifyContext(_r3_spec(4, fault=True), 0)
    plan = F.chunk_plan(ctx)
    assert plan is not None
    probes = _probes(ctx)
    assert plan.run(0, 600, probes, **KW) is not None
    monkeypatch.setattr(limits, "MARGIN_CERTIFICATE_GAP", -1.0)
    assert plan.run(0, 600, probes, **KW) is None
    a = F.run_chunk(ctx, 0, 600, probes, **KW)
    b = F.numpy_chunk(ctx, 0, 600, probes, **KW)
    assert a.accepted == b.accepted > 0
    assert np.array_equal(a.worst_m, b.worst_m) and np.array_equal(a.binding, b.binding)


def test_the_chunk_says_why_it_does_not_apply(monkeypatch):
    """The compiled margin has the closed form for 1-2 rows only: with the enumeration raised to
    three rows (a 3-row spec would take it in numpy) the chunk declines and says why."""
    from geocbf_spec.verify import limits

    monkeypatch.setattr(limits, "MARGIN_ENUMERATION_MAX_ROWS", 3)
    ctx = VerifyContext(_spec("specs/spacecraft_sun_avoidance.yaml"), 0)
    reason = F.chunk_support(ctx)
    assert reason is not None and "3 constraint rows on the enumeration path" in reason
    assert F.chunk_plan(ctx) is None


def test_chunk_support_of_the_figures():
    for name in CASES[:3]:
        ctx = VerifyContext(_spec(name), 0)
        assert F.chunk_support(ctx) is None
    ctx = VerifyContext(_spec(CASES[0]), 0)
    assert isinstance(ctx.domain.proposal, Proposal)


NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def _float_agrees(x: float, y: float) -> bool:
    return x == y or abs(x - y) <= REL * max(abs(y), 1e-300)


def _numbers_agree(x: Any, y: Any, path: str = "") -> None:
    """The same JSON structure, ints and bools; floats to REL, also inside strings (a text
    that quotes a float at full precision); the rest of every string the same."""
    if isinstance(y, dict):
        assert isinstance(x, dict) and sorted(x) == sorted(y), path
        for k in y:
            _numbers_agree(x[k], y[k], f"{path}.{k}")
    elif isinstance(y, list):
        assert isinstance(x, list) and len(x) == len(y), path
        for i, (u, w) in enumerate(zip(x, y, strict=True)):
            _numbers_agree(u, w, f"{path}[{i}]")
    elif isinstance(y, float) and not isinstance(y, bool):
        assert isinstance(x, float), path
        assert _float_agrees(x, y), (path, x, y)
    elif isinstance(y, str):
        assert isinstance(x, str) and NUMBER.split(x) == NUMBER.split(y), (path, x, y)
        for u, w in zip(NUMBER.findall(x), NUMBER.findall(y), strict=True):
            assert u == w or _float_agrees(float(u), float(w)), (path, u, w)
    else:
        assert x == y and type(x) is type(y), (path, x, y)


def _report(spec: Any, monkeypatch: Any, compiled: bool, **opts: Any) -> dict[str, Any]:
    monkeypatch.setattr(F, "COMPILED", [compiled])
    rep = verify_spec(spec, **opts).to_json()
    rep.pop("run")
    return json.loads(json.dumps(rep))


@pytest.mark.parametrize(
    "name",
    [
        "specs/paper_fig3_spherical_pendulum.yaml",
        "verify/fault_unequal_gamma_spheres.yaml",
        "verify/fault_moving_obstacle_overtakes.yaml",
    ],
)
def test_the_verify_report_is_unchanged(name, monkeypatch):
    spec = _spec(name)
    opts = dict(SMALL, samples=2 * 8192 + 77, seed=2)
    a = _report(spec, monkeypatch, True, **opts)
    b = _report(spec, monkeypatch, False, **opts)
    assert a["verdict"] == b["verdict"]
    _numbers_agree(a, b)


@pytest.mark.parametrize("l, fault", [(3, True), (6, False), (10, True)])
def test_the_verify_report_with_many_rows_is_unchanged(l, fault, monkeypatch):
    """Whole reports of R3 specs with 3-10 constraints (the compiled simplex margin): counts
    and verdicts identical, floats to 1e-12."""
    spec = _r3_spec(l, fault)
    opts = dict(SMALL, samples=8192 + 77, seed=1)
    a = _report(spec, monkeypatch, True, **opts)
    b = _report(spec, monkeypatch, False, **opts)
    assert a["verdict"] == b["verdict"]
    _numbers_agree(a, b)


def test_numba_disable_jit_runs_the_numpy_chunk():
    """NUMBA_DISABLE_JIT=1: verify runs (the numpy chunk: the interpreted loop would be slow),
    with the report of the compiled path."""
    code = (
        "import json, sys; import geocbf_spec as gc; from geocbf_spec.verify import verify_spec;"
        "from geocbf_spec.verify import feasibility as F; from geocbf_spec.verify.context import "
        "VerifyContext; spec = gc.load_spec(sys.argv[1]);"
        "print(F.chunk_support(VerifyContext(spec, 2)));"
        f"r = verify_spec(spec, samples=3000, seed=2, **{SMALL!r}).to_json(); r.pop('run');"
        "print(json.dumps(r))"
    )
    spec_path = ROOT / "specs/paper_fig3_spherical_pendulum.yaml"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    out = subprocess.run(
        [sys.executable, "-c", code, str(spec_path)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    ).stdout.splitlines()
    assert "NUMBA_DISABLE_JIT" in out[0]
    compiled = verify_spec(gc.load_spec(spec_path), samples=3000, seed=2, **SMALL).to_json()
    plain = json.loads(out[1])
    # the sampled feasibility is this chunk's; other sections run other compiled code (the
    # Lipschitz audit's fitted slope differs at 1e-9 with the interpreted controller kernels)
    assert compiled["verdict"] == plain["verdict"]
    _numbers_agree(json.loads(json.dumps(compiled["feasibility"])), plain["feasibility"])


# ------------------------------------------------------- the rows-only kernels = step_kernel's
@K.njit(cache=False)
def _both_rows(ts, qs, vs, ip, mp, rp, given, sc, spar, cpar, gp, small, p, xi_p, eps, out, a, b):  # type: ignore[no-untyped-def]
    """Rows of every state by step_kernel (into ``a``) and by rows_frame/cbf_row/clf_psi0
    (into ``b``), in the layout ``[g, h, phi1, phi0 (3)] * l + psi0 (3)``."""
    mc, l = ip[K.IP_MANIFOLD], ip[K.IP_L]
    A0, b0, f0 = np.zeros((0, 4)), np.zeros(0), np.zeros(0)
    for s in range(qs.shape[0]):
        K.step_kernel(ts[s], qs[s], vs[s], out, ip, mp, rp, given, sc, spar, cpar, gp, A0, b0, f0)
        o = K.OUT_G
        for i in range(l):
            a[s, 6 * i] = out[o + i]
            a[s, 6 * i + 1] = out[o + l + i]
            a[s, 6 * i + 2] = out[o + 2 * l + i]
            for k in range(3):
                a[s, 6 * i + 3 + k] = out[o + 3 * l + 3 * i + k]
        for k in range(3):
            a[s, 6 * l + k] = out[K.OUT_PSI0 + k]
        q = K.point9(qs[s], 0, mc)
        xi = (vs[s, 0], vs[s, 1], vs[s, 2])
        a0, B, M, qd, qdd = K.rows_frame(mc, mp, q, xi)
        for i in range(l):
            g, h, phi0, phi1 = K.cbf_row(
                sc[i], spar[i], cpar[i, 0], mc, mp, q, xi, a0, B, qd, qdd, ts[s], given, small
            )
            b[s, 6 * i], b[s, 6 * i + 1], b[s, 6 * i + 2] = g, h, phi1
            for k in range(3):
                b[s, 6 * i + 3 + k] = phi0[k]
        ps = K.clf_psi0(mc, mp, q, xi, B, M, p, xi_p, eps)
        for k in range(3):
            b[s, 6 * l + k] = ps[k]


@pytest.mark.parametrize(
    "name",
    [
        "specs/paper_fig3_spherical_pendulum.yaml",
        "specs/paper_fig2_point_mass.yaml",
        "specs/so3_rigid_body_cones.yaml",
        "specs/drone_room.yaml",  # halfspaces, ellipsoid, cylinders, moving balls, speed
        "specs/spacecraft_sun_avoidance.yaml",  # pointing cones
        "specs/pendulum_rotating_keepout.yaml",  # a moving cone on S2
    ],
)
def test_rows_only_kernels_are_the_step_kernels_rows(name):
    """``cbf_row`` restates step_kernel's CBF loop (kernels.py keeps both): the same numbers
    bit for bit, and ``clf_psi0`` is the step's psi0 at the same reference sample; and both
    are the numpy rows to 1e-12."""
    from geocbf_spec import fast

    ctx = VerifyContext(_spec(name), 0)
    man, cs = ctx.manifold, ctx.constraints
    mc, mp = fast.manifold_params(man)  # type: ignore[misc]
    sc, spar = fast.shape_rows(cs)  # type: ignore[misc]
    l = cs.size
    S = 400
    rng = np.random.default_rng(1)
    U = rng.random((S, man.cube_dim + man.dim))
    box = ctx.domain.box
    q = man.point_from_cube(U[:, : man.cube_dim], box)
    v = man.tangent_from_cube(q, U[:, man.cube_dim :], ctx.domain.velocity_bound)
    ts = rng.random(S) * ctx.t_final if ctx.moving else np.zeros(S)
    npt = int(np.prod(man.point_shape))
    qs = np.zeros((S, 9))
    qs[:, :npt] = q.reshape(S, npt)
    ip = np.zeros(K.IP_SIZE, dtype=np.int64)
    ip[K.IP_MANIFOLD], ip[K.IP_REFERENCE], ip[K.IP_KIND], ip[K.IP_L] = mc, K.REF_GIVEN, K.KIND_PD, l
    gp = np.zeros(K.GP_SIZE)
    gp[K.GP_ALPHA], gp[K.GP_EPS], gp[K.GP_ETA] = ctx.clf.alpha, ctx.clf.eps, ctx.clf.eta
    gp[K.GP_SMALL_ANGLE] = DEFAULT.small_angle
    p9 = np.zeros(9)
    p = np.asarray(ctx.ref0.p, dtype=float).reshape(-1)
    p9[: p.size] = p
    given = np.concatenate([p9, ctx.ref0.xi, ctx.ref0.a]).astype(float)
    cpar = np.stack([cs.gamma, cs.mu], axis=1).astype(float)
    a, b = np.zeros((S, 6 * l + 3)), np.zeros((S, 6 * l + 3))
    pt = K.point9(p9, 0, mc)
    _both_rows(ts, qs, v, ip, mp, np.zeros(12), given, sc, spar, cpar, gp,
               DEFAULT.small_angle, pt, tuple(ctx.ref0.xi), ctx.clf.eps, np.zeros(K.out_size(l)),
               a, b)  # fmt: skip
    assert np.array_equal(a, b)
    r = ctx.rows(q, v, ts if ctx.moving else 0.0)
    for i, ref in ((0, r.g), (1, r.h), (2, r.phi1)):
        assert np.allclose(b[:, i : 6 * l : 6], ref, rtol=REL, atol=REL)
    phi0 = np.stack([b[:, 3 + k : 6 * l : 6] for k in range(3)], axis=-1)
    assert np.allclose(phi0, r.phi0, rtol=REL, atol=REL)
    assert np.allclose(b[:, 6 * l :], r.psi0, rtol=REL, atol=REL)


def test_a_context_and_its_plan_are_freed_together():
    """The plan cache is keyed weakly on the context and the plan does not hold it."""
    import gc as pygc
    import weakref

    ctx = VerifyContext(_spec(CASES[0]), 0)
    assert F.chunk_plan(ctx) is not None
    ref = weakref.ref(ctx)
    del ctx
    pygc.collect()
    assert ref() is None
