"""Sampling inside C for every shape (issue 15 item 4): ``Shape.sampling_sets``.

For each shape's set (an ellipsoid inside K's box, one that sticks out of it, an axis-aligned
and an oblique cylinder, an oblique half-space, a pointing cone kept inside and one kept
outside):

* every configuration of K with ``g_i >= 0`` lies in the set (so rejection from it keeps C whole);
* the set's ``fraction`` is its share of K's configurations (the acceptance of rejection from K);
* its sampler draws the *conditioned uniform law*: two-sample KS on random linear functionals and
  a chi-square on a grid against rejection sampling from K (alpha = 0.001 each);

and end to end: the states ``verify`` keeps in C are uniform on ``C cap K`` (the same law as
plain rejection from K), the proposal and the effective sample size are reported, and more draws
are kept.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

import geocbf_spec as gc
from geocbf_spec.spec import validate_spec_data
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.sampling import SetProposal

ROOT = Path(__file__).resolve().parents[1]
FAST = dict(
    probes=32,
    lipschitz_pairs=4,
    margin_pairs=50,
    on_d_samples=100,
    falsify_evaluations=0,
    closed_loops=0,
)
R3_HEAD = """
name: sets
system: {manifold: R3, mass: 1.0}
reference: {kind: constant, point: [0, 0, 1]}
clf: {alpha: 1.0, eps: 0.5, eta: 1.0}
qp: {H: identity, lambda: 1000.0}
controller: {kind: clf_cbf_qp, kp: 1.0, kd: 1.5}
initial: {q: [0, 0, 1], v: [0, 0, 0]}
simulation: {t_final: 1.0, dt: 0.01}
verification: {samples: 100, seed: 0, velocity_bound: 1.0, input_bound: 10.0,
  position_bounds: {lower: [-3, -3, -2], upper: [3, 3, 4]}}
constraints:
"""
R3_CASES = {
    "ellipsoid_inside": (
        "  - {name: e, shape: ellipsoid, center: [0.5, 0, 1], semi_axes: [2, 1, 0.5], "
        "orientation: {axis: [0, 0, 1], angle_deg: 30}, keep: inside, gamma: 2, mu: 10}\n",
        "ellipsoid",
    ),
    "ellipsoid_sticks_out": (
        "  - {name: e, shape: ellipsoid, center: [2, 0, 1], semi_axes: [2.5, 1.5, 1], "
        "keep: inside, gamma: 2, mu: 10}\n",
        "box",
    ),
    "cylinder_axial": (
        "  - {name: c, shape: cylinder, point: [0.5, -1, 0], axis: [0, 0, 1], radius: 1.2, "
        "keep: inside, gamma: 2, mu: 10}\n",
        "cylinder",
    ),
    "cylinder_oblique": (
        "  - {name: c, shape: cylinder, point: [0, 0, 1], axis: [1, 1, 0.3], radius: 0.7, "
        "keep: inside, gamma: 2, mu: 10}\n",
        "box",
    ),
    "halfspace_oblique": (
        "  - {name: h, shape: halfspace, normal: [0.2, 0, -1], offset: -0.5, gamma: 2, mu: 10}\n",
        "box",
    ),
    "walls_and_ellipsoid": (  # box sets intersect; the smallest set wins
        "  - {name: f, shape: halfspace, normal: [0, 0, -1], offset: 0, gamma: 2, mu: 10}\n"
        "  - {name: w, shape: halfspace, normal: [1, 0, 0], offset: 1, gamma: 2, mu: 10}\n"
        "  - {name: e, shape: ellipsoid, center: [-2.5, 2.5, 3], semi_axes: [0.5, 0.5, 0.5], "
        "keep: outside, gamma: 2, mu: 10}\n",
        "box",
    ),
}
SO3_CASES = {
    "pointing_inside": (
        [
            {"name": "p", "shape": "pointing", "body_axis": [1, 0, 0], "direction": [0, 0.6, 0.8],
             "half_angle_deg": 35, "keep": "inside", "gamma": 2.0, "mu": 10.0},
        ],
        (1 - np.cos(np.radians(35))) / 2,
    ),
    "pointing_outside_two": (  # two cones about one axis and direction: their ranges intersect
        [
            {"name": "a", "shape": "pointing", "body_axis": [0, 0, 1], "direction": [1, 0, 0],
             "half_angle_deg": 60, "keep": "outside", "gamma": 1.0, "mu": 5.0},
            {"name": "b", "shape": "pointing", "body_axis": [0, 0, 1], "direction": [1, 0, 0],
             "half_angle_deg": 150, "keep": "inside", "gamma": 1.0, "mu": 5.0},
        ],
        (np.cos(np.radians(60)) - np.cos(np.radians(150))) / 2,
    ),
}  # fmt: skip


def _so3_spec(constraints):
    data = yaml.safe_load((ROOT / "specs" / "spacecraft_sun_avoidance.yaml").read_text())
    data["constraints"] = constraints
    return validate_spec_data(data)


def _ctx(case):
    if case in R3_CASES:
        return VerifyContext(gc.loads_spec(R3_HEAD + R3_CASES[case][0]), 0)
    return VerifyContext(_so3_spec(SO3_CASES[case][0]), 0)


def _ks(a, b):
    xs = np.sort(np.concatenate([a, b]))
    fa = np.searchsorted(np.sort(a), xs, side="right") / a.size
    fb = np.searchsorted(np.sort(b), xs, side="right") / b.size
    return float(np.abs(fa - fb).max())


def _chi2_same(a, b, bins=5):
    """Two-sample chi-square statistic and degrees of freedom on a ``bins x bins`` grid of the
    first two columns (quantile edges of the pooled sample)."""
    pooled = np.concatenate([a, b])
    edges = [np.quantile(pooled[:, j], np.linspace(0, 1, bins + 1)[1:-1]) for j in (0, 1)]

    def counts(x):
        i = np.searchsorted(edges[0], x[:, 0]) * bins + np.searchsorted(edges[1], x[:, 1])
        return np.bincount(i, minlength=bins * bins).astype(float)

    ca, cb = counts(a), counts(b)
    na, nb = ca.sum(), cb.sum()
    tot = ca + cb
    keep = tot > 0
    ea, eb = tot * na / (na + nb), tot * nb / (na + nb)
    stat = float((((ca - ea) ** 2 / ea) + ((cb - eb) ** 2 / eb))[keep].sum())
    return stat, int(keep.sum()) - 1


CHI2_999 = {24: 51.18}  # chi-square quantile 0.999 at 24 degrees of freedom
KS_COEF = 1.95  # two-sample KS critical value coefficient at alpha = 0.001


@pytest.mark.parametrize("case", [*R3_CASES, *SO3_CASES])
def test_set_contains_c_has_its_share_and_the_conditioned_uniform_law(case):
    ctx = _ctx(case)
    man = ctx.manifold
    prop = ctx.domain.proposal
    assert isinstance(prop, SetProposal), prop
    if case in R3_CASES:
        assert prop.set.label.startswith(f"the {R3_CASES[case][1]}")
    else:
        assert prop.fraction == pytest.approx(SO3_CASES[case][1], rel=1e-6)
    plain = dataclasses.replace(ctx.domain, proposal=None)
    n_k = 200000
    qk, vk = plain.states(np.arange(n_k))
    r = ctx.rows(qk, vk)
    g_ok = (r.g >= 0).all(-1)
    inside = prop.contains(man, qk)
    assert g_ok.sum() > 1000
    assert inside[g_ok].all()  # the set holds every configuration of C
    share = inside.mean()
    f = prop.fraction
    assert abs(share - f) < 5 * np.sqrt(f * (1 - f) / n_k) + 1e-9
    # the law: uniform in the set, as rejection from K gives it
    n = 20000
    q = prop.sample(man, np.random.default_rng(3).random((n, man.cube_dim)))
    assert prop.contains(man, q).all()
    if ctx.domain.box is not None:
        lo, hi = ctx.domain.box
        assert ((q >= lo) & (q <= hi)).all()
    ref = qk[inside]
    flat, rflat = q.reshape(n, -1), ref.reshape(ref.shape[0], -1)
    crit = KS_COEF * np.sqrt((n + ref.shape[0]) / (n * ref.shape[0]))
    rng = np.random.default_rng(11)
    W = rng.normal(size=(flat.shape[1], 6))
    for j in range(W.shape[1]):
        assert _ks(flat @ W[:, j], rflat @ W[:, j]) < crit, j
    stat, dof = _chi2_same(flat @ W[:, :2], rflat @ W[:, :2])
    assert dof == 24 and stat < CHI2_999[24]


@pytest.mark.parametrize("case", ["ellipsoid_inside", "cylinder_oblique", "pointing_inside"])
def test_states_kept_in_c_are_uniform_on_c(case):
    """End to end through ``Domain``: the accepted states of the proposal and of plain rejection
    from K have the same law (KS on functionals of q and v)."""
    ctx = _ctx(case)
    plain = dataclasses.replace(ctx.domain, proposal=None)

    def kept(dom, n):
        q, v = dom.states(np.arange(n))
        an = ctx.analyse(q, v)
        inc = an.in_c
        return np.concatenate([q[inc].reshape(inc.sum(), -1), v[inc]], axis=1), inc.mean()

    a, acc_a = kept(ctx.domain, 30000)
    b, acc_b = kept(plain, 30000 if case != "pointing_inside" else 200000)
    assert acc_a > 1.5 * acc_b  # more draws kept
    crit = KS_COEF * np.sqrt((len(a) + len(b)) / (len(a) * len(b)))
    W = np.random.default_rng(5).normal(size=(a.shape[1], 6))
    for j in range(W.shape[1]):
        assert _ks(a @ W[:, j], b @ W[:, j]) < crit, j


def test_a_broken_sampler_is_caught():
    """Control: the KS check of the law fails for a sampler that is not uniform in its set (the
    ellipsoid with the radius drawn uniformly instead of as a cube root)."""
    ctx = _ctx("ellipsoid_inside")
    man = ctx.manifold
    prop = ctx.domain.proposal
    U = np.random.default_rng(3).random((20000, 3))
    good = prop.sample(man, U)
    U2 = U.copy()
    U2[:, 0] = U[:, 0] ** 3  # radius U instead of U^(1/3)
    bad = prop.sample(man, U2)
    c = np.asarray([0.5, 0.0, 1.0])
    dg = np.linalg.norm(good - c, axis=1)
    db = np.linalg.norm(bad - c, axis=1)
    crit = KS_COEF * np.sqrt(2 / 20000)
    assert _ks(dg, db) > crit


def test_report_states_the_set_and_the_effective_sample_size():
    spec = gc.load_spec(str(ROOT / "specs" / "spacecraft_sun_avoidance.yaml"))
    rep = verify_spec(spec, samples=3000, seed=1, **FAST)
    dom = rep.data["domain"]
    assert "attitudes with the body axis (1, 0, 0) at 0..50 deg" in dom["proposal"]
    assert dom["proposal_fraction"] == pytest.approx((1 - np.cos(np.radians(50))) / 2, rel=1e-6)
    assert dom["effective_sample_size"] == dom["accepted"] == rep.data["feasibility"]["samples"]
    assert dom["acceptance_ratio"] > 0.2  # plain rejection from K keeps about 0.06 here
    assert "ESS" in rep.text() and "sampled inside C" in rep.text()


def test_shapes_without_a_set_keep_plain_sampling():
    """Keep-outside shapes give no set, and a set no smaller than the box is not used."""
    ctx = VerifyContext(
        gc.loads_spec(
            R3_HEAD + "  - {name: c, shape: cylinder, point: [2, 2, 0], axis: [0, 0, 1], "
            "radius: 0.5, keep: outside, gamma: 2, mu: 10}\n"
            "  - {name: h, shape: halfspace, normal: [0, 0, 1], offset: 9, gamma: 2, mu: 10}\n"
        ),
        0,
    )
    assert ctx.domain.proposal is None


SPEED_HEAD = R3_HEAD.replace("velocity_bound: 1.0", "velocity_bound: 3.0")


@pytest.mark.parametrize(
    "extra, inner",
    [
        ("", None),
        (R3_CASES["ellipsoid_inside"][0], "ellipsoid"),
    ],
)
def test_speed_limit_draws_the_velocities_in_its_ball(extra, inner):
    """A speed limit below K's velocity bound: velocities uniform in its ball (share (1/3)^3 of
    K's velocity ball), kept states with the law of plain rejection from K."""
    from geocbf_spec.verify.sampling import SpeedProposal

    spec = gc.loads_spec(
        SPEED_HEAD + "  - {name: s, shape: speed, max: 1.0, mu: 1.0}\n"
        "  - {name: t, shape: speed, max: 2.0, mu: 1.0}\n" + extra
    )
    ctx = VerifyContext(spec, 0)
    prop = ctx.domain.proposal
    assert isinstance(prop, SpeedProposal) and prop.speed == 1.0
    assert prop.velocity_share == pytest.approx(1 / 27)
    if inner is None:
        assert prop.inner is None and prop.fraction == pytest.approx(1 / 27)
    else:
        assert prop.inner.set.label.startswith(f"the {inner}")
        assert prop.fraction == pytest.approx(prop.inner.fraction / 27)
    assert "v uniform in |v| <= 1" in ctx.domain.volume_note()
    plain = dataclasses.replace(ctx.domain, proposal=None)

    def kept(dom, n):
        q, v = dom.states(np.arange(n))
        assert (np.linalg.norm(v, axis=1) <= dom.velocity_bound + 1e-12).all()
        an = ctx.analyse(q, v)
        inc = an.in_c
        return np.concatenate([q[inc], v[inc]], axis=1), inc.mean()

    a, acc_a = kept(ctx.domain, 20000)
    b, acc_b = kept(plain, 400000 if inner else 200000)
    assert np.linalg.norm(a[:, 3:], axis=1).max() <= 1.0 + 1e-12
    # acceptance of plain rejection = the proposal's acceptance times its share of K
    se = (
        np.sqrt(acc_b * (1 - acc_b) / 200000) + np.sqrt(acc_a * (1 - acc_a) / 20000) * prop.fraction
    )
    assert abs(acc_b - acc_a * prop.fraction) < 5 * se
    crit = KS_COEF * np.sqrt((len(a) + len(b)) / (len(a) * len(b)))
    assert _ks(np.linalg.norm(a[:, 3:], axis=1), np.linalg.norm(b[:, 3:], axis=1)) < crit
    W = np.random.default_rng(8).normal(size=(6, 6))
    for j in range(6):
        assert _ks(a @ W[:, j], b @ W[:, j]) < crit, j


def test_infeasible_fraction_inside_a_pointing_band_is_the_one_of_plain_sampling():
    """A planted fault of positive measure (a 60 deg keep-inside cone with torques |u_j| <= 0.25
    at body rates up to 3 rad/s: about a quarter of C is infeasible): the infeasible fraction of
    C estimated inside the band agrees with rejection from K, within binomial error, while the
    band keeps about 4 times the draws."""
    data = yaml.safe_load((ROOT / "specs" / "spacecraft_sun_avoidance.yaml").read_text())
    data["constraints"] = [dict(data["constraints"][1], half_angle_deg=60)]
    data["qp"] = dict(data["qp"], input_bounds={"max_abs": 0.25})
    data["verification"] = dict(data["verification"], velocity_bound=3.0)
    ctx = VerifyContext(validate_spec_data(data), 0)
    assert isinstance(ctx.domain.proposal, SetProposal)

    def fraction(dom, n):
        q, v = dom.states(np.arange(n))
        an = ctx.analyse(q, v)
        bad = an.in_c & (an.margin.margin < -1e-9)
        return bad.sum() / an.in_c.sum(), an.in_c.sum(), an.in_c.mean()

    f_in, n_in, acc_in = fraction(ctx.domain, 20000)
    f_k, n_k, acc_k = fraction(dataclasses.replace(ctx.domain, proposal=None), 80000)
    se = np.sqrt(f_k * (1 - f_k) * (1 / n_in + 1 / n_k))
    assert 0.05 < f_k < 0.95 and abs(f_in - f_k) < 5 * se
    assert acc_in > 3 * acc_k
