"""Sampling inside C (issue 15 item 4, :mod:`geocbf_spec.verify.sampling`).

* every manifold's ``annulus_from_cube`` is measure-preserving: its points have the law of
  uniform points of the manifold conditioned on the annulus (two-sample comparisons against
  rejection from ``point_from_cube``), and ``annulus_measure`` is that annulus' share;
* the chosen proposal contains every configuration of C (so accepted states stay uniform on
  C cap K), and the infeasible fraction it estimates is the one plain sampling of K estimates;
* the report states the proposal, its share and the effective sample size; Fig. 3 keeps
  several times more draws; a spec without such a region samples K as before.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.manifolds import entry as manifold_entry
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.campaign import load_campaign
from geocbf_spec.verify.context import VerifyContext

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(probes=32, lipschitz_pairs=4, margin_pairs=50, on_d_samples=100)
FAST = dict(SMALL, falsify_evaluations=0, closed_loops=0)


def _manifold(name):
    spec = {
        "R3": "specs/paper_fig2_point_mass.yaml",
        "S2": "specs/paper_fig3_spherical_pendulum.yaml",
        "SO3": "specs/so3_rigid_body_cones.yaml",
    }[name]
    return VerifyContext(gc.load_spec(str(ROOT / spec)), 0).manifold


def _ks(a, b):
    """Two-sample Kolmogorov-Smirnov statistic."""
    xs = np.sort(np.concatenate([a, b]))
    fa = np.searchsorted(np.sort(a), xs, side="right") / a.size
    fb = np.searchsorted(np.sort(b), xs, side="right") / b.size
    return float(np.abs(fa - fb).max())


@pytest.mark.parametrize(
    "name, centre, r_lo, r_hi",
    [
        ("S2", [0.0, 0.6, -0.8], 0.5, 1.1),
        ("S2", [1.0, 0.0, 0.0], 0.0, 0.4),
        ("SO3", None, 0.3, 2.2),
        ("SO3", None, 2.0, np.pi),
        ("R3", [0.3, -0.2, 0.1], 0.4, 1.0),
    ],
)
def test_annulus_is_the_conditioned_uniform_law(name, centre, r_lo, r_hi):
    man = _manifold(name)
    ent = manifold_entry(man)
    rng = np.random.default_rng(5)
    if name == "SO3":
        c = man.point_from_cube(rng.random((1, 3)))[0]
    else:
        c = np.asarray(centre, dtype=float)
    n = 20000
    q = ent.annulus_from_cube(c, r_lo, r_hi, rng.random((n, man.cube_dim)))
    box = None
    if name == "R3":
        box = (c - r_hi, c + r_hi)
    ref = man.point_from_cube(rng.random((40 * n, man.cube_dim)), box)
    cb = np.broadcast_to(c, ref.shape)
    dref = man.distance(ref, cb)
    keep = (dref >= r_lo) & (dref <= r_hi)
    ref = ref[keep][:n]
    d = man.distance(q, np.broadcast_to(c, q.shape))
    assert (d >= r_lo - 1e-9).all() and (d <= r_hi + 1e-9).all()
    # the share of the annulus: the acceptance of the rejection sampler
    share = keep.mean()
    meas = ent.annulus_measure(r_lo, r_hi)
    if name == "R3":
        meas /= np.prod(box[1] - box[0])
    assert abs(share - meas) < 5 * np.sqrt(meas * (1 - meas) / keep.size) + 1e-12
    # same law: the distance to the centre and random linear functionals of the point
    assert ref.shape[0] > 5000
    crit = 1.95 * np.sqrt((n + ref.shape[0]) / (n * ref.shape[0]))  # KS at alpha 0.001
    assert _ks(d, man.distance(ref, np.broadcast_to(c, ref.shape))) < crit
    for _ in range(4):
        w = rng.normal(size=int(np.prod(man.point_shape)))
        fa = q.reshape(q.shape[0], -1) @ w
        fb = ref.reshape(ref.shape[0], -1) @ w
        assert _ks(fa, fb) < crit


@pytest.mark.parametrize(
    "path",
    [
        "specs/paper_fig2_point_mass.yaml",
        "specs/paper_fig3_spherical_pendulum.yaml",
        "specs/so3_rigid_body_cones.yaml",
        "specs/so3_3d_pendulum_gravity.yaml",
    ],
)
def test_proposal_contains_every_configuration_of_c(path):
    ctx = VerifyContext(gc.load_spec(str(ROOT / path)), 0)
    prop = ctx.domain.proposal
    assert prop is not None and prop.fraction <= 0.9
    man = ctx.manifold
    plain = dataclasses.replace(ctx.domain, proposal=None)
    q, v = plain.states(np.arange(50000))
    r = ctx.rows(q, v)
    g_ok = (r.g >= 0).all(-1)
    d = man.distance(q, np.broadcast_to(prop.centre, q.shape))
    assert g_ok.sum() > 100
    assert (d[g_ok] >= prop.r_lo - 1e-12).all() and (d[g_ok] <= prop.r_hi + 1e-12).all()


def test_infeasible_fraction_is_the_one_of_plain_sampling():
    """A planted fault of positive measure (unequal-gamma spheres): the infeasible fraction of C
    estimated inside the annulus agrees with rejection from K, within binomial error."""
    _, spec, _ = load_campaign(ROOT / "verify" / "fault_unequal_gamma_spheres.yaml")
    ctx = VerifyContext(spec, 0)
    assert ctx.domain.proposal is not None

    def fraction(dom, n):
        q, v = dom.states(np.arange(n))
        an = ctx.analyse(q, v)
        bad = an.in_c & (an.margin.margin < -1e-9)
        return bad.sum() / an.in_c.sum(), an.in_c.sum(), an.in_c.mean()

    f_in, n_in, acc_in = fraction(ctx.domain, 40000)
    f_k, n_k, acc_k = fraction(dataclasses.replace(ctx.domain, proposal=None), 400000)
    se = np.sqrt(f_k * (1 - f_k) * (1 / n_in + 1 / n_k))
    assert 0.01 < f_k < 0.99 and abs(f_in - f_k) < 5 * se
    assert acc_in > 3 * acc_k  # the draws kept


def test_report_states_proposal_and_effective_sample_size():
    spec = gc.load_spec(str(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"))
    a = verify_spec(spec, samples=4000, seed=2, **FAST)
    b = verify_spec(spec, samples=4000, seed=2, **FAST)
    dom = a.data["domain"]
    assert "geodesic annulus" in dom["proposal"] and "annulus" in dom["description"]
    assert dom["proposal_fraction"] == pytest.approx((np.cos(np.pi / 6) - 0.5) / 2)
    assert dom["effective_sample_size"] == dom["accepted"] == a.data["feasibility"]["samples"]
    assert dom["acceptance_ratio"] > 0.25  # about 0.06 when K is sampled (issue: 94 % lost)
    assert "ESS" in a.text() and "sampled inside C" in a.text()
    da, db = a.to_json(), b.to_json()
    da.pop("run"), db.pop("run")
    assert da == db


def test_spec_without_a_region_samples_k():
    spec = gc.load_spec(str(ROOT / "specs" / "drone_room.yaml"))
    ctx = VerifyContext(spec, 0)
    assert ctx.domain.proposal is None
    dom = verify_spec(spec, samples=2000, seed=0, **FAST).data["domain"]
    assert "proposal" not in dom and dom["effective_sample_size"] == dom["accepted"]
