"""The manifold registry: one contract over every registered entry, and its failure modes.

Every manifold registered in :mod:`geocbf_spec.manifolds.registry` must ship an example spec in
``specs/``; the contract builds the manifold from it and checks that the entry's fields agree with
the manifold's primitives (geodesic endpoints and shortness, special and sampled points on the
manifold, level radii, singular-set components and codimensions, the symmetry fold, the spec
model and its metric, the plotting hook).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from cases import BALL_SPECS

import geocbf_spec as gc
from geocbf_spec.build import build_constraints, build_manifold
from geocbf_spec.errors import UsageError
from geocbf_spec.manifolds import S2
from geocbf_spec.manifolds import registry as reg
from geocbf_spec.spec.models import MANIFOLDS, REFERENCE_KINDS, SYSTEM_MODELS
from geocbf_spec.verify.context import distance_to_dcbf

ROOT = Path(__file__).resolve().parents[1]
NAMES = reg.names()
TOL = 1e-9


def _example_spec(name: str):
    for path in BALL_SPECS:  # the paper's examples (fixed balls: build_constraints has centers)
        spec = gc.load_spec(path)
        if spec.system.manifold == name:
            return spec
    raise AssertionError(f"no example spec in specs/ for the registered manifold {name}")


@pytest.fixture(scope="module", params=NAMES)
def case(request):
    name = request.param
    spec = _example_spec(name)
    e = reg.entry(name)
    man = e.build(spec.system, spec.simulation.integrator)
    box = (np.full(3, -2.0), np.full(3, 2.0))
    return SimpleNamespace(name=name, e=e, spec=spec, man=man, box=None if e.compact else box)


def _points(c, n, seed=0):
    U = np.random.default_rng(seed).random((n, c.man.cube_dim))
    return c.man.point_from_cube(U, c.box)


def test_registry_lists_the_spec_manifolds():
    assert NAMES == ("R3", "S2", "SO3")
    assert MANIFOLDS == NAMES and set(SYSTEM_MODELS) == set(NAMES) == set(REFERENCE_KINDS)


def test_entry_identity_and_build(case):
    c = case
    assert c.e.name == c.name == c.e.cls.name and isinstance(c.man, c.e.cls)
    assert reg.entry(c.man) is c.e and reg.entry(c.name) is c.e
    assert type(build_manifold(c.spec.system, c.spec.simulation.integrator)) is c.e.cls
    # the spec layer's metric bound is the built manifold's
    assert c.e.metric_lambda_min(c.spec.system) == pytest.approx(c.man.lambda_min, rel=1e-12)
    assert isinstance(c.spec.system, SYSTEM_MODELS[c.name])
    assert (c.e.point_form == "rotation") == (c.e.point_shape == (3, 3))
    assert build_constraints(c.spec).centers.shape[1:] == c.e.point_shape


def test_sampling_is_on_the_manifold(case):
    c = case
    q = _points(c, 256)
    v = c.man.tangent_from_cube(q, np.random.default_rng(1).random((256, c.man.dim)), 2.0)
    assert q.shape == (256, *c.e.point_shape)
    assert c.man.residual(q, v).max() < TOL
    if c.e.unit_points:
        assert np.abs(np.linalg.norm(q, axis=-1) - 1).max() < TOL
    if c.e.tangent_velocity:
        assert np.abs(np.einsum("ni,ni->n", q, v)).max() < TOL
    # compact <=> points are drawn without a box; a boxed manifold refuses to sample without one
    if c.e.compact:
        assert c.e.sampling_note
    else:
        with pytest.raises(ValueError):
            c.man.point_from_cube(np.zeros((1, c.man.cube_dim)), None)


def test_geodesic_endpoints_and_length(case):
    c = case
    q0, q1 = _points(c, 2, seed=2)
    g = c.e.geodesic
    assert np.abs(g(c.man, q0, q1, 0.0) - q0).max() < TOL
    assert np.abs(g(c.man, q0, q1, 1.0) - q1).max() < 1e-8
    d = float(c.man.distance(q0, q1))
    for s in (0.25, 0.5, 0.8):
        qs = g(c.man, q0, q1, s)
        assert float(c.man.residual(qs, np.zeros(3))) < TOL
        assert float(c.man.distance(q0, qs)) == pytest.approx(s * d, abs=1e-9)
        assert float(c.man.distance(qs, q1)) == pytest.approx((1 - s) * d, abs=1e-9)


def test_special_points_are_on_the_manifold(case):
    c = case
    centers = build_constraints(c.spec).centers
    pts = c.e.special_points(centers)
    assert len(pts) > len(centers)
    for p in pts:
        assert p.shape == c.e.point_shape
        assert float(c.man.residual(p, np.zeros(3))) < TOL


def test_levels(case):
    c = case
    p = _points(c, 1, seed=3)[0]
    xi = c.man.tangent_basis(p)[0]
    for b in (0.05, 0.4, 1.2, 1.9):
        if not b < c.e.level_max:
            continue
        theta = c.e.level_radius(b)
        q = c.man.retract(p, theta * xi / np.linalg.norm(xi))
        assert float(c.man.psi(q, p)) == pytest.approx(b, abs=1e-12)
        assert float(c.man.distance(q, p)) == pytest.approx(theta, abs=1e-9)
    # Psi stays below the level supremum (finite exactly on the compact manifolds)
    q = _points(c, 512, seed=4)
    assert c.man.psi(q, p).max() <= c.e.level_max + 1e-12
    assert math.isfinite(c.e.level_max) == c.e.compact
    assert c.e.level_form in ("radius", "half_angle")


def test_reference_kinds_are_spec_reference_models(case):
    from geocbf_spec.spec.loader import _DISCRIMINATORS

    assert "constant" in case.e.reference_kinds
    assert set(case.e.reference_kinds) <= set(_DISCRIMINATORS["kind"])
    assert case.spec.reference.kind in case.e.reference_kinds


def test_singular_set_components_and_codimensions(case):
    c = case
    e, man = c.e, c.man
    p = _points(c, 1, seed=5)[0]
    U = np.random.default_rng(6).random((400, 3))
    qd = man.critical_points(p, U)
    assert man.residual(qd, np.zeros((len(qd), 3))).max() < 1e-9
    assert np.abs(man.error(qd, p)).max() < 1e-9  # D_CBF = {e_q(q, p) = 0}
    at_centre = man.distance(qd, p) < 1e-6
    assert at_centre.any()
    assert (len(e.singular_components) == 2) == bool((~at_centre).any())
    assert e.singular_labels[0] == "centre"
    assert e.cbf_codim == min(k for _, k in e.singular_components)
    for _, k in (*e.singular_components, ("D_CLF", e.clf_codim)):
        assert 1 <= k <= man.dim
    # the symmetry: the distance to D_CBF is zero on every component and never above the
    # distance to the centre
    assert np.abs(distance_to_dcbf(man, qd, p[None])).max() < 1e-6
    q = _points(c, 256, seed=7)
    th = man.distance(q, p)
    fold = e.singular_distance(th)
    assert (fold <= th + 1e-15).all() and (fold >= 0).all()
    # a component of dimension dim - codim: the pi-sheet of SO3 (codim 1) spans 2 directions
    if len(e.singular_components) == 2 and e.singular_components[1][1] < man.dim:
        other = qd[~at_centre]
        spread = np.linalg.matrix_rank(other.reshape(len(other), -1) - other.mean(0).ravel(), 1e-6)
        assert spread >= man.dim - e.singular_components[1][1]


def test_plot_hook_draws(case):
    c = case
    calls: list[str] = []

    class Ax:
        def plot(self, *a, **k):
            calls.append("plot")

    draw = SimpleNamespace(
        sphere_wire=lambda *a: calls.append("sphere"),
        cone_circle=lambda *a: calls.append("cone"),
        color=lambda name: "k",
        literal=str,
    )
    ctrl = gc.compile_spec(c.spec)
    run = gc.simulate(ctrl, t_final=0.01, dt=1e-3)
    c.e.plot_motion(Ax(), draw, [], [run])
    # the hook draws the runs (and a compact manifold's sphere); the constraints are drawn by
    # geocbf_spec.plots from their shapes' pictures
    assert "plot" in calls and (("sphere" in calls) == c.e.compact)


def test_rotation_action_is_a_symmetry(case):
    """Rotating the whole problem: Psi is invariant, e_q and the dynamics are equivariant."""
    from geocbf_spec.lie import exp_so3

    c = case
    act, man = c.e.rotation_action, c.man
    rng = np.random.default_rng(8)
    Qw = exp_so3(np.array([0.0, 0.0, 1.1]) if act.fixes_e3(man, False) else rng.normal(size=3))
    Qb = exp_so3(rng.normal(size=3)) if act.body_frame else np.eye(3)
    man2 = act.manifold(man, Qw, Qb)
    assert type(man2) is type(man)
    q = _points(c, 64, seed=9)
    p = _points(c, 64, seed=10)
    v = man.tangent_from_cube(q, rng.random((64, man.dim)), 2.0)
    q2, p2, v2 = act.point(q, Qw, Qb), act.point(p, Qw, Qb), act.velocity(v, Qw, Qb)
    assert man2.residual(q2, v2).max() < TOL
    assert np.abs(man2.psi(q2, p2) - man.psi(q, p)).max() < 1e-12
    assert np.abs(man2.error(q2, p2) - act.velocity(man.error(q, p), Qw, Qb)).max() < 1e-12
    assert np.abs(man2.drift(q2, v2) - act.velocity(man.drift(q, v), Qw, Qb)).max() < 1e-10
    u = rng.normal(size=(64, 3))
    Bu = np.einsum("nij,nj->ni", man.input_matrix(q), u)
    Bu2 = np.einsum("nij,nj->ni", man2.input_matrix(q2), act.velocity(u, Qw, Qb))
    assert np.abs(Bu2 - act.velocity(Bu, Qw, Qb)).max() < 1e-12
    H = np.diag([1.0, 2.0, 3.0])
    H2 = act.weight(H, Qw, Qb)
    assert u[0] @ H @ u[0] == pytest.approx(
        act.velocity(u[0], Qw, Qb) @ H2 @ act.velocity(u[0], Qw, Qb), rel=1e-12
    )


# ------------------------------------------------------------------------------ registration
def test_missing_fields_fail_at_registration_with_one_message():
    with pytest.raises(reg.RegistrationError) as ei:
        reg.ManifoldEntry(name="T2", cls=S2, compact=True)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("manifold entry 'T2' is missing the field(s) ")
    missing = msg.split("field(s) ")[1].split(":")[0].split(", ")
    given = {"name", "cls", "compact"}
    optional = {"annulus_from_cube", "annulus_measure"}  # None by default: verify samples K
    assert (
        set(missing) == {f.name for f in dataclasses.fields(reg.ManifoldEntry)} - given - optional
    )
    with pytest.raises(reg.RegistrationError, match="'<unnamed>' is missing"):
        reg.ManifoldEntry()
    with pytest.raises(reg.RegistrationError, match=r"rotation action is missing the field\(s\) "):
        reg.RotationAction(body_frame=False)


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"clf_codim": 7}, "codimension of 'D_CLF' must be in 1..2"),
        ({"singular_components": (("antipode", 2),)}, "singular_components"),
        ({"point_form": "quaternion"}, "point_form"),
        ({"level_form": "diameter"}, "level_form"),
        ({"reference_kinds": ()}, "reference_kinds is empty"),
        ({"sampling_note": ""}, "sampling_note"),
        ({"rotation_action": None}, "rotation_action must be a RotationAction"),
        ({"name": "S3"}, "cls.name is 'S2', expected 'S3'"),
    ],
)
def test_inconsistent_entry_fails_at_registration(change, needle):
    with pytest.raises(reg.RegistrationError, match=needle.replace("(", r"\(")):
        dataclasses.replace(reg.entry("S2"), **change)


def test_register_refuses_a_second_entry_for_a_name():
    e = reg.entry("S2")
    assert reg.register(e) is e  # the same entry again is a no-op
    with pytest.raises(reg.RegistrationError, match="already registered"):
        reg.register(dataclasses.replace(e, constraint_word="cap"))
    with pytest.raises(reg.RegistrationError, match="takes a ManifoldEntry"):
        reg.register("S2")  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ unknown manifolds
class _Unregistered(S2):
    """A manifold whose name is not registered (S2's primitives, another name)."""

    name = "S2x"


def test_unknown_manifold_is_one_clear_error_everywhere():
    from geocbf_spec.plots import plot_motion_3d
    from geocbf_spec.testing.strategies import _geodesic
    from geocbf_spec.verify.sampling import Domain

    man = _Unregistered(1.0, 1.0)
    q = np.array([[0.0, 0.0, 1.0]])
    want = r"unknown manifold 'S2x': expected one of R3, S2, SO3"
    # before: a silent antipodal fold, a straight-line "geodesic", a level radius, a KeyError in
    # the sampling note, a ValueError in the build, an SO3 picture
    with pytest.raises(UsageError, match=want):
        distance_to_dcbf(man, q, q)
    with pytest.raises(UsageError, match=want):
        _geodesic(man, q[0], -q[0], 0.5)
    spec = _example_spec("S2")
    with pytest.raises(UsageError, match=want):
        Domain.from_spec(spec, man, 0)
    with pytest.raises(UsageError, match=want):
        build_manifold(SimpleNamespace(manifold="S2x"))
    fake = SimpleNamespace(system=SimpleNamespace(manifold="S2x"), constraints=(), name="x")
    with pytest.raises(UsageError, match=want):
        plot_motion_3d([], Path("/nonexistent/never-written.png"), fake)


def test_unknown_manifold_name_is_shown_safely():
    with pytest.raises(UsageError) as ei:
        reg.entry("x" * 500)
    assert len(str(ei.value)) < 200 and "str" in str(ei.value)
    with pytest.raises(UsageError, match="unknown manifold int"):
        reg.entry(3)


def test_a_registered_manifold_runs_on_the_generic_paths():
    """Extension by registration: a new name with S2's primitives works in the generic code."""

    class Sphere(S2):
        name = "Sphere"

    e = dataclasses.replace(reg.entry("S2"), name="Sphere", cls=Sphere)
    reg.register(e)
    try:
        from geocbf_spec.testing.strategies import _geodesic

        man = Sphere(1.0, 1.0)
        q = np.array([[0.0, 0.0, 1.0]])
        assert distance_to_dcbf(man, -q, q)[0] == pytest.approx(0.0, abs=1e-12)
        mid = _geodesic(man, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 0.5)
        assert np.allclose(mid, np.array([1.0, 1.0, 0]) / math.sqrt(2))
    finally:
        del reg._REGISTRY["Sphere"]
    assert reg.names() == NAMES
