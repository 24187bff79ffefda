"""The shape contract (MATH.md section 8), written once and run over every registered shape on
every manifold it is registered for.

A shape registers with :func:`geocbf_spec.shapes.register`; this file then checks it through the
user's route (a spec mapping, validated by the spec layer, built by the registry entry) with no
line about the shape itself beyond its example in :data:`EXAMPLES`. The coverage test fails for a
registered shape without an example, so a new shape cannot land unchecked:

* the rows: finite differences of ``g`` and ``h`` along the flow ``xi' = a0 + B u`` (and in time
  for a moving shape) match ``gdot = h - gamma g`` and ``phi0 . u + phi1``; ``values`` is the
  ``g`` of ``rows``; every output has the documented shape;
* the singular set: on every sampled point of every component ``phi0_i = 0`` (for every
  velocity), the point is on the side of C the component claims, and ``singular_distance`` is 0
  there (the configuration components); it is never negative;
* the sampling hints: ``boundary_points`` are on ``g_i = 0`` (relative degree 2), every
  :class:`~geocbf_spec.shapes.base.SamplingSet` samples inside itself and contains every sampled
  configuration of the block's safe set, ``sampling_box`` contains it, ``sampling_speed`` bounds
  the speed of C;
* the picture: one per constraint, the name as its label verbatim, a known kind;
* ``natural_distance``: 0 on the boundary, the sign of ``g`` elsewhere;
* ``rotated`` (when the shape has that symmetry): ``g`` and ``h`` are invariant under the
  manifold's registered rotation action.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import yaml
from test_shapes_math import check_rows_by_finite_differences

from geocbf_spec.build import build_constraints, build_manifold
from geocbf_spec.lie import exp_so3
from geocbf_spec.manifolds import entry as manifold_entry
from geocbf_spec.manifolds.registry import names as manifold_names
from geocbf_spec.shapes import Shape, shape_entry, shape_names
from geocbf_spec.shapes.base import PICTURE_KINDS, Picture, RegistrationError
from geocbf_spec.spec import parse_spec_text

Example = Callable[[str, np.random.Generator], list[dict[str, Any]]]

BASE = {
    "R3": {"manifold": "R3", "mass": 1.7, "gravity": [0.3, -0.2, -9.81]},
    "S2": {"manifold": "S2", "mass": 1.3, "length": 0.8, "gravity": 9.81},
    "SO3": {
        "manifold": "SO3",
        "inertia": [[1.0, 0.1, -0.05], [0.1, 1.2, 0.08], [-0.05, 0.08, 1.5]],
        "gravity_torque": [0.3, -0.5, 2.0],
    },
}
"""The system of each manifold (non-trivial parameters, gravity on)."""
KEY = {"SO3": "attitude"}
"""The constant reference's key where it is not ``point``."""

EXACT = 1e-10
"""Absolute tolerance of an identity that holds to rounding (scaled by max(1, |value|))."""


def _unit(rng: np.random.Generator) -> list[float]:
    x = rng.normal(size=3)
    return (x / np.linalg.norm(x)).tolist()


def _centre(man: str, rng: np.random.Generator) -> Any:
    if man == "R3":
        return rng.uniform(-1.0, 1.0, 3).tolist()
    if man == "S2":
        return _unit(rng)
    return {"axis": _unit(rng), "angle": float(rng.uniform(0.0, 3.0))}


def _moving_centre(man: str, rng: np.random.Generator) -> dict[str, Any]:
    if man == "R3":
        return {
            "kind": "sines",
            "x": {"offset": float(rng.uniform(-1, 1)), "rate": float(rng.uniform(-0.5, 0.5))},
            "y": {"terms": [{"amplitude": 0.4, "frequency": float(rng.uniform(0.3, 1.5))}]},
            "z": 0.1,
        }
    if man == "S2":
        return {
            "kind": "circle",
            "axis": _unit(rng),
            "half_angle_deg": float(rng.uniform(10, 80)),
            "rate_deg": float(rng.uniform(-60, 60)),
        }
    return {
        "kind": "spin",
        "attitude": {"axis": _unit(rng), "angle": float(rng.uniform(0, 2))},
        "omega": rng.uniform(-1, 1, 3).tolist(),
    }


def _keep(rng: np.random.Generator) -> str:
    return str(rng.choice(["inside", "outside"]))


def _gains(rng: np.random.Generator) -> dict[str, float]:
    return {"gamma": float(rng.uniform(0.5, 4.0)), "mu": float(rng.uniform(0.5, 10.0))}


def _ball(man: str, rng: np.random.Generator) -> list[dict[str, Any]]:
    level = {"radius": float(rng.uniform(0.3, 1.5))} if man == "R3" else {"half_angle": 1.2}
    return [
        {"shape": "ball", "center": _centre(man, rng), "keep": _keep(rng), **level, **_gains(rng)},
        {"center": _moving_centre(man, rng), "keep": _keep(rng), **level, **_gains(rng)},
    ]


def _halfspace(man: str, rng: np.random.Generator) -> list[dict[str, Any]]:
    return [
        {
            "shape": "halfspace",
            "normal": (rng.normal(size=3) * rng.uniform(0.2, 5.0)).tolist(),
            "offset": float(rng.normal()),
            **_gains(rng),
        }
        for _ in range(2)
    ]


def _ellipsoid(man: str, rng: np.random.Generator) -> list[dict[str, Any]]:
    return [
        {
            "shape": "ellipsoid",
            "center": rng.uniform(-1, 1, 3).tolist(),
            "semi_axes": rng.uniform(0.3, 2.0, 3).tolist(),
            "orientation": {"axis": _unit(rng), "angle_deg": float(rng.uniform(0, 180))},
            "keep": _keep(rng),
            **_gains(rng),
        }
        for _ in range(2)
    ]


def _cylinder(man: str, rng: np.random.Generator) -> list[dict[str, Any]]:
    return [
        {
            "shape": "cylinder",
            "point": rng.uniform(-1, 1, 3).tolist(),
            "axis": (rng.normal(size=3) * 3.0).tolist(),
            "radius": float(rng.uniform(0.2, 1.5)),
            "keep": _keep(rng),
            **_gains(rng),
        }
        for _ in range(2)
    ]


def _pointing(man: str, rng: np.random.Generator) -> list[dict[str, Any]]:
    fixed = {
        "shape": "pointing",
        "body_axis": _unit(rng),
        "direction": _unit(rng),
        "half_angle_deg": float(rng.uniform(15, 160)),
        "keep": _keep(rng),
        **_gains(rng),
    }
    moving = dict(fixed, direction=_moving_centre("S2", rng), keep=_keep(rng))
    return [fixed, moving]


def _speed(man: str, rng: np.random.Generator) -> list[dict[str, Any]]:
    return [{"shape": "speed", "max": float(rng.uniform(0.5, 4.0)), "mu": 3.0} for _ in range(2)]


EXAMPLES: dict[str, Example] = {
    "ball": _ball,
    "halfspace": _halfspace,
    "ellipsoid": _ellipsoid,
    "cylinder": _cylinder,
    "pointing": _pointing,
    "speed": _speed,
}
"""Per registered shape: random spec mappings of a few of its constraints (fixed and, where the
shape can move, moving) on a manifold it is registered for."""


def _cases() -> list[tuple[str, str]]:
    out = []
    for name in shape_names():
        on = shape_entry(name).manifolds
        out += [(name, m) for m in manifold_names() if on is None or m in on]
    return out


CASES = _cases()
SEEDS = (0, 1)


def _block(shape: str, man_name: str, seed: int) -> tuple[Any, Shape, np.ndarray]:
    """The manifold, the block of ``EXAMPLES[shape]`` built through the spec layer and the
    registry, and the block's ``gamma``."""
    rng = np.random.default_rng([seed, CASES.index((shape, man_name))])
    cons = [dict(c, name=f"c{i}") for i, c in enumerate(EXAMPLES[shape](man_name, rng))]
    text = yaml.safe_dump(
        {
            "name": "contract",
            "system": BASE[man_name],
            "reference": {"kind": "constant", KEY.get(man_name, "point"): _centre(man_name, rng)},
            "constraints": cons,
            "clf": {"alpha": 2.0, "eps": 1.0, "eta": 1.0},
            "initial": {"q": _centre(man_name, rng)},
        }
    )
    spec = parse_spec_text(text, source="<contract>", validators=())  # no initial-state rule
    man = build_manifold(spec.system)
    cs = build_constraints(spec, man)
    assert len(cs.blocks) == 1 and cs.blocks[0].shape.name == shape
    blk = cs.blocks[0]
    return man, blk.shape, cs.gamma[blk.index]


def _states(man: Any, rng: np.random.Generator, n: int, speed: float = 3.0):
    box = (np.full(3, -2.5), np.full(3, 2.5))
    q = man.random_point(rng, n, box=box)
    return q, man.random_tangent(rng, q, speed)


def _rows(man: Any, shape: Shape, t: Any, q: np.ndarray, xi: np.ndarray, gamma: np.ndarray):
    return shape.rows(man, t, q, xi, man.drift(q, xi), man.input_matrix(q), gamma)


def _small(x: np.ndarray, scale: Any = 1.0) -> bool:
    return bool(np.all(np.abs(x) <= EXACT * np.maximum(1.0, np.abs(scale))))


# ------------------------------------------------------------------------------ coverage
def test_every_registered_shape_has_an_example_on_every_manifold_it_claims():
    assert set(EXAMPLES) == set(shape_names())
    for name in shape_names():
        assert any(s == name for s, _ in CASES), f"{name} is registered on no manifold"


def test_examples_build_to_blocks_of_the_registered_class():
    for shape, man_name in CASES:
        _man, blk, _g = _block(shape, man_name, 0)
        assert type(blk) is shape_entry(shape).cls
        assert blk.size >= 1 and blk.sign.shape == (blk.size,)


# ------------------------------------------------------------------------------ rows
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_rows_match_finite_differences_along_the_flow(shape, man_name, seed):
    man, blk, _g = _block(shape, man_name, seed)
    rng = np.random.default_rng(seed + 100)
    check_rows_by_finite_differences(man, blk, rng, moving=blk.moving, n=120)


@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_values_and_shapes_of_the_rows(shape, man_name):
    man, blk, gamma = _block(shape, man_name, 0)
    rng = np.random.default_rng(7)
    q, xi = _states(man, rng, 50)
    t = rng.uniform(0.0, 4.0, 50)
    g, h, phi0, phi1 = _rows(man, blk, t, q, xi, gamma)
    k, n = blk.size, man.input_dim
    assert g.shape == h.shape == phi1.shape == (50, k) and phi0.shape == (50, k, n)
    assert np.isfinite(g).all() and np.isfinite(h).all() and np.isfinite(phi0).all()
    if blk.relative_degree == 2:
        assert _small(blk.values(man, t, q) - g, g)
    # one state (no batch axes) is the batch's first row
    g1, h1, p01, _p11 = _rows(man, blk, float(t[0]), q[0], xi[0], gamma)
    assert g1.shape == (k,) and p01.shape == (k, n)
    assert _small(g1 - g[0], g[0]) and _small(h1 - h[0], h[0]) and _small(p01 - phi0[0], phi0[0])


# ------------------------------------------------------------------------------ singular set
@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_singular_components_are_where_phi0_vanishes_on_the_side_they_claim(shape, man_name):
    man, blk, gamma = _block(shape, man_name, 0)
    rng = np.random.default_rng(11)
    for comp in blk.singular_components(man):
        assert 0 <= comp.index < blk.size and 1 <= comp.codim
        t = rng.uniform(0.0, 4.0, 30)
        q = comp.sample(rng.random((30, max(comp.cube_dim, 1))), t)
        xi = np.zeros((30, man.input_dim)) if comp.velocity_zero else _states(man, rng, 30)[1]
        if not comp.velocity_zero:  # any velocity at a configuration of D
            xi = man.random_tangent(rng, q, 3.0)
        g, _h, phi0, _p1 = _rows(man, blk, t, q, xi, gamma)
        i = comp.index
        assert np.abs(phi0[:, i]).max() <= 1e-9, (comp.label, np.abs(phi0[:, i]).max())
        if comp.in_c is not None:
            assert np.all((g[:, i] > 0) == comp.in_c), comp.label
        if not comp.velocity_zero:
            assert np.abs(blk.singular_distance(man, t, q)[:, i]).max() <= 1e-9, comp.label


@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_singular_distance_is_a_distance(shape, man_name):
    man, blk, _g = _block(shape, man_name, 1)
    rng = np.random.default_rng(12)
    q, _xi = _states(man, rng, 200)
    d = blk.singular_distance(man, rng.uniform(0, 4, 200), q)
    assert d.shape == (200, blk.size)
    assert np.all(d >= 0.0) and not np.isnan(d).any()


# ------------------------------------------------------------------------------ sampling hints
@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_boundary_points_are_on_the_boundary(shape, man_name):
    man, blk, _g = _block(shape, man_name, 0)
    rng = np.random.default_rng(13)
    for i in range(blk.size):
        t = float(rng.uniform(0.0, 4.0))
        qb = blk.boundary_points(man, t, i, rng.random((40, man.cube_dim)))
        assert qb.shape == (40, *man.point_shape)
        assert man.residual(qb, np.zeros((40, man.input_dim))).max() <= 1e-9  # on Q
        if blk.relative_degree == 2:
            assert np.abs(blk.values(man, t, qb)[:, i]).max() <= 1e-9


def _safe_configurations(man: Any, blk: Shape, rng: np.random.Generator, n: int) -> np.ndarray:
    """Configurations of K (the sampling box on R3) where every ``g_i >= 0`` at rest."""
    q, _ = _states(man, rng, n)
    if blk.relative_degree != 2:
        return q
    return q[(blk.values(man, 0.0, q) >= 0.0).all(axis=-1)]


@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_sampling_sets_and_box_contain_the_safe_set(shape, man_name):
    man, blk, _g = _block(shape, man_name, 0)
    rng = np.random.default_rng(14)
    safe = _safe_configurations(man, blk, rng, 4000)
    box = (
        (np.full(3, -2.5), np.full(3, 2.5)) if manifold_entry(man).level_form == "radius" else None
    )
    # (a moving constraint gives no hint; the fixed ones' hints contain the block's safe set)
    for s in blk.sampling_sets(man, box):
        assert 0.0 < s.fraction <= 1.0 and s.cube_dim == man.cube_dim
        inside = s.sample(rng.random((500, s.cube_dim)))
        assert inside.shape == (500, *man.point_shape) and np.all(s.contains(inside))
        assert np.all(s.contains(safe)), s.label
    sb = blk.sampling_box(man)
    if sb is not None and safe.size:
        flat = safe.reshape(len(safe), -1)
        assert np.all((flat >= sb[0] - 1e-12) & (flat <= sb[1] + 1e-12))


@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_sampling_speed_bounds_the_speed_of_the_safe_set(shape, man_name):
    man, blk, gamma = _block(shape, man_name, 0)
    vmax = blk.sampling_speed(man)
    if vmax is None:
        return
    rng = np.random.default_rng(15)
    q, xi = _states(man, rng, 4000, speed=3.0 * vmax)
    g = _rows(man, blk, 0.0, q, xi, gamma)[0]
    safe = (g >= 0.0).all(axis=-1)
    assert safe.any() and (~safe).any()
    assert np.linalg.norm(xi[safe], axis=-1).max() <= vmax * (1 + 1e-12)


# ------------------------------------------------------------------------------ picture, text
HOSTILE = ("$x^{2}$", "{0}", "<b>wall</b>")


@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_picture_is_one_per_constraint_with_the_name_verbatim(shape, man_name):
    man, blk, _g = _block(shape, man_name, 0)
    names = tuple(HOSTILE[i % len(HOSTILE)] + str(i) for i in range(blk.size))
    pics = blk.picture(man, 0.5, names)
    assert [p.label for p in pics] == list(names)
    for p in pics:
        assert p.kind in PICTURE_KINDS and p.keep in {"inside", "outside"}
        keys = {"surface": ("X", "Y", "Z"), "curve": ("X", "Y", "Z"), "attitude": ("R",)}
        for key in keys.get(p.kind, ()):  # the data each primitive draws from
            assert np.isfinite(np.asarray(p.data[key], dtype=float)).all()
    for i in range(blk.size):
        assert isinstance(blk.describe(i), str) and blk.describe(i)


@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_natural_distance_vanishes_on_the_boundary_and_has_the_sign_of_g(shape, man_name):
    man, blk, gamma = _block(shape, man_name, 0)
    rng = np.random.default_rng(16)
    q, xi = _states(man, rng, 300)
    t = float(rng.uniform(0, 4))
    val, unit = blk.natural_distance(man, t, q, xi)
    assert val.shape == (300, blk.size) and isinstance(unit, str)
    g = _rows(man, blk, t, q, xi, gamma)[0]
    clear = np.abs(g) > 1e-9
    assert np.all((val[clear] >= 0.0) == (g[clear] >= 0.0))
    if blk.relative_degree == 2:
        for i in range(blk.size):
            qb = blk.boundary_points(man, t, i, rng.random((20, man.cube_dim)))
            assert np.abs(blk.natural_distance(man, t, qb)[0][:, i]).max() <= 1e-9


# ------------------------------------------------------------------------------ symmetry
@pytest.mark.parametrize(("shape", "man_name"), CASES)
def test_rotated_block_is_the_block_in_rotated_coordinates(shape, man_name):
    man, blk, gamma = _block(shape, man_name, 0)
    act = manifold_entry(man).rotation_action
    rng = np.random.default_rng(17)
    Qw = exp_so3(rng.uniform(-2, 2, 3))
    Qb = exp_so3(rng.uniform(-2, 2, 3)) if act.body_frame else np.eye(3)
    if act.fixes_e3(man, False):  # gravity along e3 is not moved: rotate about e3 only
        Qw = exp_so3(np.array([0.0, 0.0, rng.uniform(-3, 3)]))
    rot = blk.rotated(act, Qw, Qb)
    if rot is None:
        return  # no such symmetry (the property tests then report "not applicable")
    man2 = act.manifold(man, Qw, Qb)
    q, xi = _states(man, rng, 100)
    t = float(rng.uniform(0, 4))
    g, h, _p0, _p1 = _rows(man, blk, t, q, xi, gamma)
    q2, xi2 = act.point(q, Qw, Qb), act.velocity(xi, Qw, Qb)
    g2, h2, _, _ = _rows(man2, rot, t, q2, xi2, gamma)
    assert np.allclose(g2, g, rtol=1e-10, atol=1e-10)
    assert np.allclose(h2, h, rtol=1e-10, atol=1e-9)


def test_a_picture_of_an_unknown_kind_or_side_is_refused_where_it_is_made():
    with pytest.raises(RegistrationError, match="kind 'mesh' is not a drawing primitive"):
        Picture("mesh", "c0", "inside")
    with pytest.raises(RegistrationError, match="keep must be 'inside' or 'outside'"):
        Picture("surface", "c0", "both")
