"""Issue 13, the spec layer of the constraint shapes (SPEC.md "Constraint shapes", MATH.md 8).

Every shape's keys, its validation (messages naming the shape and the key path, with the YAML
line), its JSON schema, the round trip of its canonical dump, and (with the shape classes) the
end-to-end load, check and step of one spec per shape.
"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from cli_inproc import run_cli
from test_spec_bad_inputs import R3, S2, SO3

from geocbf_spec.errors import SpecError
from geocbf_spec.spec import Spec, parse_spec_text, parse_yaml, spec_json_schema
from geocbf_spec.spec.models import (
    SHAPES,
    Constraint,
    CylinderConstraint,
    EllipsoidConstraint,
    HalfSpaceConstraint,
    PointingConstraint,
    SpeedConstraint,
)

ROOT = Path(__file__).resolve().parents[1]
BASES = {"R3": R3, "S2": S2, "SO3": SO3}


def with_constraints(manifold: str, lines: str) -> str:
    """The base spec of ``manifold`` with its constraints replaced by ``lines`` (YAML items)."""
    head, rest = BASES[manifold].split("constraints:\n", 1)
    return head + "constraints:\n" + lines + rest[rest.index("clf:") :]


# One valid constraint of every shape (and the moving forms), each on a manifold it belongs to.
GOOD = {
    "ball": ("R3", "{name: post, center: [2, 0, 0], keep: outside, radius: 0.3, gamma: 2, mu: 10}"),
    "ball-explicit": (
        "R3",
        "{name: post, shape: ball, center: [2, 0, 0], keep: outside, radius: 0.3, gamma: 2, "
        "mu: 10}",
    ),
    "halfspace": (
        "R3",
        "{name: floor, shape: halfspace, normal: [0, 0, -2], offset: 1.0, gamma: 2, mu: 10}",
    ),
    "ellipsoid": (
        "R3",
        "{name: tank, shape: ellipsoid, center: [0, 0, 0], semi_axes: [3, 2, 1], "
        "orientation: {axis: [0, 0, 1], angle_deg: 30}, keep: inside, gamma: 2, mu: 10}",
    ),
    "ellipsoid-no-orientation": (
        "R3",
        "{name: tank, shape: ellipsoid, center: [0, 0, 0], semi_axes: [3, 2, 1], keep: inside, "
        "gamma: 2, mu: 10}",
    ),
    "cylinder": (
        "R3",
        "{name: pillar, shape: cylinder, point: [2, 1, 0], axis: [0, 0, 3], radius: 0.4, "
        "keep: outside, gamma: 2, mu: 10}",
    ),
    "speed": ("R3", "{name: rate_limit, shape: speed, max: 2.0, mu: 5}"),
    "speed-so3": ("SO3", "{name: rate_limit, shape: speed, max: 2.0, mu: 5}"),
    "moving-ball-r3": (
        "R3",
        "{name: intruder, shape: ball, keep: outside, radius: 0.5, gamma: 2, mu: 10, "
        "center: {kind: sines, x: {offset: 4, rate: -0.5}, y: 0.2, z: 0}}",
    ),
    "moving-ball-s2": (
        "S2",
        "{name: spot, center: {kind: circle, axis: [0, 0, 1], half_angle_deg: 40, rate: 0.3}, "
        "keep: outside, half_angle_deg: 10, gamma: 3, mu: 10}",
    ),
    "moving-ball-so3": (
        "SO3",
        "{name: att, center: {kind: spin, omega: [0, 0, 0.2]}, keep: inside, half_angle_deg: 90, "
        "gamma: 1, mu: 1}",
    ),
    "pointing": (
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [1, 0, 0], "
        "half_angle_deg: 40, keep: outside, gamma: 1, mu: 5}",
    ),
    "pointing-moving": (
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: {kind: circle, "
        "axis: [0, 0, 1], half_angle_deg: 90, rate: 0.1}, half_angle: 0.5, keep: outside, "
        "gamma: 1, mu: 5}",
    ),
}
MODEL_OF = {
    "ball": Constraint,
    "halfspace": HalfSpaceConstraint,
    "ellipsoid": EllipsoidConstraint,
    "cylinder": CylinderConstraint,
    "pointing": PointingConstraint,
    "speed": SpeedConstraint,
}


def _load(manifold: str, item: str) -> Spec:
    return parse_spec_text(with_constraints(manifold, f"  - {item}\n"), source="x.yaml")


@pytest.mark.parametrize("case", GOOD, ids=str)
def test_every_shape_loads_into_its_model(case: str) -> None:
    manifold, item = GOOD[case]
    (c,) = _load(manifold, item).constraints
    shape = case.split("-")[0] if not case.startswith("moving-ball") else "ball"
    assert type(c) is MODEL_OF[shape] and c.shape == shape
    # the attribute names every shape's ShapeEntry.build reads (BRIEF_COMMON_13)
    assert c.name and c.keep in ("inside", "outside") and c.mu > 0
    assert (c.gamma is None) == (shape == "speed")


def test_resolved_attributes() -> None:
    (hs,) = _load(*GOOD["halfspace"]).constraints
    assert isinstance(hs, HalfSpaceConstraint)
    assert hs.normal == (0.0, 0.0, -2.0) and hs.offset == 1.0  # raw: the shape normalises
    assert (hs.keep, hs.sign, hs.gamma) == ("inside", 1, 2.0)
    (el,) = _load(*GOOD["ellipsoid"]).constraints
    assert isinstance(el, EllipsoidConstraint)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(el.orientation_matrix, [[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert el.semi_axes == (3.0, 2.0, 1.0) and el.keep == "inside"
    (el0,) = _load(*GOOD["ellipsoid-no-orientation"]).constraints
    assert isinstance(el0, EllipsoidConstraint)
    assert el0.orientation is None and np.array_equal(el0.orientation_matrix, np.eye(3))
    (cy,) = _load(*GOOD["cylinder"]).constraints
    assert isinstance(cy, CylinderConstraint)
    assert cy.axis == (0.0, 0.0, 3.0) and cy.radius == 0.4 and cy.sign == -1
    (sp,) = _load(*GOOD["speed"]).constraints
    assert isinstance(sp, SpeedConstraint)
    assert (sp.max, sp.gamma, sp.keep, sp.mu) == (2.0, None, "inside", 5.0)
    (po,) = _load(*GOOD["pointing"]).constraints
    assert isinstance(po, PointingConstraint)
    assert po.half_angle == pytest.approx(math.radians(40)) and not po.moving
    assert po.direction == (1.0, 0.0, 0.0) and po.body_axis == (0.0, 0.0, 1.0)
    (pm,) = _load(*GOOD["pointing-moving"]).constraints
    assert isinstance(pm, PointingConstraint)
    assert pm.moving and getattr(pm.direction, "kind", None) == "circle"
    assert pm.half_angle == 0.5
    (mb,) = _load(*GOOD["moving-ball-r3"]).constraints
    assert isinstance(mb, Constraint) and mb.moving
    assert getattr(mb.center, "kind", None) == "sines" and mb.b == pytest.approx(0.125)
    (fb,) = _load(*GOOD["ball"]).constraints
    assert isinstance(fb, Constraint) and not fb.moving and fb.center == (2.0, 0.0, 0.0)


def test_default_shape_is_ball_and_dumps_as_today() -> None:
    (a,) = _load(*GOOD["ball"]).constraints
    (b,) = _load(*GOOD["ball-explicit"]).constraints
    assert a == b and a.shape == "ball"
    assert "shape" not in a.model_dump()  # a ball's canonical dump is today's
    assert "shape" in _load(*GOOD["halfspace"]).constraints[0].model_dump()


@pytest.mark.parametrize("case", GOOD, ids=str)
def test_round_trip(case: str) -> None:
    spec = _load(*GOOD[case])
    again = Spec.model_validate(spec.model_dump())  # the dump is the canonical form
    assert again.model_dump() == spec.model_dump()
    # equal models, up to the input-only level forms of a ball (radius, half_angle)
    assert again.constraints == tuple(
        c.model_copy(update={"radius": None, "half_angle": None})
        if isinstance(c, Constraint)
        else c
        for c in spec.constraints
    )
    json_dump = spec.model_dump(mode="json")
    assert Spec.model_validate(json_dump).model_dump(mode="json") == json_dump
    jsonschema.Draft202012Validator(spec_json_schema()).validate(json_dump)


# --- rejections: message content, key path and line ----------------------------------------

BAD = [
    # (id, manifold, constraint item, path, message parts)
    (
        "halfspace-radius",
        "R3",
        "{name: w, shape: halfspace, normal: [1, 0, 0], offset: 1, radius: 2, gamma: 2, mu: 1}",
        "constraints[0].radius",
        ["halfspace does not take 'radius'", "its keys are name, shape, normal, offset, gamma"],
    ),
    (
        "halfspace-keep",
        "R3",
        "{name: w, shape: halfspace, normal: [1, 0, 0], offset: 1, keep: outside, gamma: 2, mu: 1}",
        "constraints[0].keep",
        ["halfspace does not take 'keep'", "one side", "negate normal and offset"],
    ),
    (
        "halfspace-zero-normal",
        "R3",
        "{name: w, shape: halfspace, normal: [0, 0, 0], offset: 1, gamma: 2, mu: 1}",
        "constraints[0].normal",
        ["expected a nonzero normal for halfspace", "[0, 0, 0]"],
    ),
    (
        "halfspace-missing-offset",
        "R3",
        "{name: w, shape: halfspace, normal: [1, 0, 0], gamma: 2, mu: 1}",
        "constraints[0].offset",
        ["missing required key 'offset'"],
    ),
    (
        "speed-gamma",
        "R3",
        "{name: s, shape: speed, max: 2, gamma: 1, mu: 5}",
        "constraints[0].gamma",
        ["speed does not take 'gamma'", "relative degree 1", "its keys are name, shape, max, mu"],
    ),
    (
        "speed-keep",
        "SO3",
        "{name: s, shape: speed, max: 2, keep: inside, mu: 5}",
        "constraints[0].keep",
        ["speed does not take 'keep'", "|v| <= max"],
    ),
    (
        "speed-zero",
        "S2",
        "{name: s, shape: speed, max: 0, mu: 5}",
        "constraints[0].max",
        ["expected speed max > 0", "got 0"],
    ),
    (
        "speed-tiny",
        "S2",
        "{name: s, shape: speed, max: 1e-14, mu: 5}",
        "constraints[0].max",
        ["expected speed max > 0", "numerically zero"],
    ),
    (
        "ellipsoid-semi-axis",
        "R3",
        "{name: e, shape: ellipsoid, center: [0, 0, 0], semi_axes: [1, -2, 1], keep: inside, "
        "gamma: 1, mu: 1}",
        "constraints[0].semi_axes[1]",
        ["expected ellipsoid semi-axes > 0", "-2"],
    ),
    (
        "ellipsoid-orientation-twins",
        "R3",
        "{name: e, shape: ellipsoid, center: [0, 0, 0], semi_axes: [1, 2, 1], "
        "orientation: {axis: [0, 0, 1], angle: 1, angle_deg: 30}, keep: inside, gamma: 1, mu: 1}",
        "constraints[0].orientation.angle_deg",
        ["both 'angle' (radians) and 'angle_deg' (degrees)"],
    ),
    (
        "ellipsoid-orientation-not-rotation",
        "R3",
        "{name: e, shape: ellipsoid, center: [0, 0, 0], semi_axes: [1, 2, 1], "
        "orientation: [[2, 0, 0], [0, 1, 0], [0, 0, 1]], keep: inside, gamma: 1, mu: 1}",
        "constraints[0].orientation",
        ["expected a rotation matrix"],
    ),
    (
        "ellipsoid-on-s2",
        "S2",
        "{name: e, shape: ellipsoid, center: [0, 0, 0], semi_axes: [1, 2, 1], keep: inside, "
        "gamma: 1, mu: 1}",
        "constraints[0].shape",
        ["ellipsoid is for R3; this system is S2", "shapes on S2: ball, speed"],
    ),
    (
        "cylinder-zero-axis-and-radius",
        "R3",
        "{name: p, shape: cylinder, point: [0, 0, 0], axis: [0, 0, 0], radius: -1, keep: outside, "
        "gamma: 1, mu: 1}",
        "constraints[0].axis",
        ["expected a nonzero axis for cylinder"],
    ),
    (
        "cylinder-half-angle",
        "R3",
        "{name: p, shape: cylinder, point: [0, 0, 0], axis: [0, 0, 1], half_angle: 1, "
        "keep: outside, gamma: 1, mu: 1}",
        "constraints[0].half_angle",
        ["cylinder does not take 'half_angle'", "its keys are name, shape, point, axis, radius"],
    ),
    (
        "pointing-on-r3",
        "R3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [1, 0, 0], "
        "half_angle_deg: 40, keep: outside, gamma: 1, mu: 5}",
        "constraints[0].shape",
        ["pointing is for SO3; this system is R3", "shapes on R3: ball, halfspace, ellipsoid"],
    ),
    (
        "pointing-zero-body-axis",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 0], direction: [1, 0, 0], "
        "half_angle_deg: 40, keep: outside, gamma: 1, mu: 5}",
        "constraints[0].body_axis",
        ["expected a nonzero body_axis for pointing"],
    ),
    (
        "pointing-zero-direction",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [0, 0, 0], "
        "half_angle_deg: 40, keep: outside, gamma: 1, mu: 5}",
        "constraints[0].direction",
        ["expected a nonzero direction for pointing"],
    ),
    (
        "pointing-both-twins",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [1, 0, 0], "
        "half_angle: 0.5, half_angle_deg: 40, keep: outside, gamma: 1, mu: 5}",
        "constraints[0].half_angle_deg",
        ["both 'half_angle' (radians) and 'half_angle_deg' (degrees)"],
    ),
    (
        "pointing-angle-range",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [1, 0, 0], "
        "half_angle_deg: 180, keep: outside, gamma: 1, mu: 5}",
        "constraints[0].half_angle_deg",
        ["expected a pointing half-angle in (0, pi) radians", "180 deg"],
    ),
    (
        "pointing-direction-wrong-family",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: {kind: zyx, yaw: 1}, "
        "half_angle_deg: 40, keep: outside, gamma: 1, mu: 5}",
        "constraints[0].direction.kind",
        ["a moving pointing direction follows a reference family of S2", "'zyx'", "SO3"],
    ),
    (
        "pointing-direction-bad-family",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], "
        "direction: {kind: circle, axis: [0, 0, 1], half_angle_deg: 200}, "
        "half_angle_deg: 40, keep: outside, gamma: 1, mu: 5}",
        "constraints[0].direction.half_angle_deg",
        ["expected a circle half-angle in [0, pi]"],
    ),
    (
        "pointing-direction-constant-not-unit",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], "
        "direction: {kind: constant, point: [0, 0, 2]}, half_angle_deg: 40, keep: outside, "
        "gamma: 1, mu: 5}",
        "constraints[0].direction.point",
        ["expected a unit vector on S2"],
    ),
    (
        "pointing-direction-scalar",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: 5, half_angle_deg: 40, "
        "keep: outside, gamma: 1, mu: 5}",
        "constraints[0].direction",
        ["expected a direction: a nonzero 3-vector", "got 5"],
    ),
    (
        "moving-centre-wrong-manifold",
        "R3",
        "{name: b, center: {kind: circle, axis: [0, 0, 1], half_angle: 1}, keep: outside, "
        "radius: 0.1, gamma: 1, mu: 5}",
        "constraints[0].center.kind",
        ["a moving centre on R3 follows a reference family of R3", "'circle', a family of S2"],
    ),
    (
        "moving-centre-so3-wrong",
        "SO3",
        "{name: b, center: {kind: sines, x: 1}, keep: inside, half_angle_deg: 90, gamma: 1, mu: 1}",
        "constraints[0].center.kind",
        ["a moving centre on SO3 follows a reference family of SO3", "a family of R3"],
    ),
    (
        "moving-centre-constant-attitude-on-r3",
        "R3",
        "{name: b, center: {kind: constant, attitude: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "
        "keep: outside, radius: 0.1, gamma: 1, mu: 5}",
        "constraints[0].center.attitude",
        ["a constant reference on R3 takes 'point'"],
    ),
    (
        "moving-centre-unknown-kind",
        "R3",
        "{name: b, center: {kind: orbit}, keep: outside, radius: 0.1, gamma: 1, mu: 5}",
        "constraints[0].center.kind",
        ["orbit"],
    ),
    (
        "moving-centre-bad-signal",
        "R3",
        "{name: b, center: {kind: sines, x: {offset: fast}}, keep: outside, radius: 0.1, "
        "gamma: 1, mu: 5}",
        "constraints[0].center.x.offset",
        ["expected a number"],
    ),
    (
        "unknown-shape",
        "R3",
        "{name: s, shape: cube, max: 2, mu: 5}",
        "constraints[0].shape",
        [
            "unknown constraint shape 'cube'",
            "registered shapes: ball, halfspace, ellipsoid, cylinder, pointing, speed",
        ],
    ),
    (
        "shape-typo",
        "R3",
        "{name: s, shape: halfspac, normal: [1, 0, 0], offset: 0, gamma: 1, mu: 5}",
        "constraints[0].shape",
        ["unknown constraint shape 'halfspac' (did you mean 'halfspace'?)"],
    ),
    (
        "shape-not-text",
        "R3",
        "{name: s, shape: [ball], center: [0, 0, 0], keep: inside, radius: 3, gamma: 1, mu: 5}",
        "constraints[0].shape",
        ["expected a constraint shape name (text), got ['ball']"],
    ),
    (
        "ball-with-a-halfspace-key",
        "R3",
        "{name: b, center: [0, 0, 0], normal: [1, 0, 0], keep: inside, radius: 3, gamma: 1, mu: 5}",
        "constraints[0].normal",
        ["unknown key 'normal' for a constraint", "is a key of halfspace", "shape: halfspace"],
    ),
]


@pytest.mark.parametrize("case", BAD, ids=lambda c: c[0])
def test_rejections_name_shape_and_path(case: tuple[str, str, str, str, list[str]]) -> None:
    _id, manifold, item, path, parts = case
    text = with_constraints(manifold, f"  - {item}\n")
    with pytest.raises(SpecError) as info:
        parse_spec_text(text, source="x.yaml")
    err = info.value
    assert err.path == path, str(err)
    line = text.splitlines().index(f"  - {item}") + 1
    assert err.line == line and err.file == "x.yaml"
    for p in parts:
        assert p in err.errors[0]["message"], (p, str(err))
    assert "\n" not in err.errors[0]["message"]


def test_two_problems_in_one_constraint_are_both_listed() -> None:
    item = (
        "{name: p, shape: cylinder, point: [0, 0, 0], axis: [0, 0, 0], radius: -1, keep: outside, "
        "gamma: 1, mu: 1}"
    )
    with pytest.raises(SpecError) as info:
        parse_spec_text(with_constraints("R3", f"  - {item}\n"), source="x.yaml")
    paths = [e["path"] for e in info.value.errors]
    assert paths == ["constraints[0].axis", "constraints[0].radius"]
    assert "expected cylinder radius > 0" in info.value.errors[1]["message"]


def test_ball_messages_unchanged() -> None:
    """A constraint without shape is today's ball: its messages are today's."""
    item = "{name: b, center: [0, 0, 0], keep: inside, radius: 3, gamma: 1, mu: 5, colour: red}"
    with pytest.raises(SpecError) as info:
        parse_spec_text(with_constraints("R3", f"  - {item}\n"), source="x.yaml")
    assert info.value.errors[0]["message"] == (
        "unknown key 'colour' for a constraint; allowed keys: name, shape, center, keep, b, "
        "radius, half_angle, half_angle_deg, gamma, mu"
    )
    item = "{name: b, center: [0, 0, 0], keep: inside, gamma: 1, mu: 5}"
    with pytest.raises(SpecError) as info:
        parse_spec_text(with_constraints("R3", f"  - {item}\n"), source="x.yaml")
    assert info.value.path == "constraints[0].b"
    assert info.value.errors[0]["message"].startswith("the level is missing")


def test_shape_list_is_the_registry() -> None:
    """The spec layer's shapes are the registered ones, on the same manifolds."""
    from geocbf_spec.shapes import shape_entry, shape_names

    assert set(SHAPES) == set(shape_names())
    for name, model in SHAPES.items():
        on = shape_entry(name).manifolds
        assert (None if on is None else set(on)) == (
            None if model.ON_MANIFOLDS is None else set(model.ON_MANIFOLDS)
        ), name


# --- the JSON schema ---------------------------------------------------------------------------


def _schema_data(manifold: str, item: str) -> dict[str, Any]:
    data, _ = parse_yaml(with_constraints(manifold, f"  - {item}\n"))
    return data


@pytest.mark.parametrize("case", GOOD, ids=str)
def test_json_schema_accepts_every_shape(case: str) -> None:
    jsonschema.Draft202012Validator(spec_json_schema()).validate(_schema_data(*GOOD[case]))


SCHEMA_BAD = [
    ("speed-gamma", "R3", "{name: s, shape: speed, max: 2, gamma: 1, mu: 5}"),
    ("speed-zero", "R3", "{name: s, shape: speed, max: 0, mu: 5}"),
    (
        "halfspace-keep",
        "R3",
        "{name: w, shape: halfspace, normal: [1, 0, 0], offset: 1, keep: inside, gamma: 2, mu: 1}",
    ),
    ("halfspace-missing-normal", "R3", "{name: w, shape: halfspace, offset: 1, gamma: 2, mu: 1}"),
    ("unknown-shape", "R3", "{name: s, shape: cube, max: 2, mu: 5}"),
    (
        "ellipsoid-zero-axis",
        "R3",
        "{name: e, shape: ellipsoid, center: [0, 0, 0], semi_axes: [1, 0, 1], keep: inside, "
        "gamma: 1, mu: 1}",
    ),
    (
        "ellipsoid-keep-missing",
        "R3",
        "{name: e, shape: ellipsoid, center: [0, 0, 0], semi_axes: [1, 1, 1], gamma: 1, mu: 1}",
    ),
    (
        "cylinder-negative-radius",
        "R3",
        "{name: p, shape: cylinder, point: [0, 0, 0], axis: [0, 0, 1], radius: -1, "
        "keep: outside, gamma: 1, mu: 1}",
    ),
    (
        "pointing-both-twins",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [1, 0, 0], "
        "half_angle: 0.5, half_angle_deg: 40, keep: outside, gamma: 1, mu: 5}",
    ),
    (
        "pointing-no-angle",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [1, 0, 0], "
        "keep: outside, gamma: 1, mu: 5}",
    ),
    (
        "ball-with-normal",
        "R3",
        "{name: b, center: [0, 0, 0], normal: [1, 0, 0], keep: inside, radius: 3, gamma: 1, mu: 5}",
    ),
    (
        "moving-centre-unknown-kind",
        "R3",
        "{name: b, center: {kind: orbit}, keep: outside, radius: 0.1, gamma: 1, mu: 5}",
    ),
]


@pytest.mark.parametrize("case", SCHEMA_BAD, ids=lambda c: c[0])
def test_json_schema_rejects_bad_shapes(case: tuple[str, str, str]) -> None:
    _id, manifold, item = case
    data = _schema_data(manifold, item)
    assert not jsonschema.Draft202012Validator(spec_json_schema()).is_valid(data)
    with pytest.raises(SpecError):  # and the loader agrees
        parse_spec_text(with_constraints(manifold, f"  - {item}\n"))


def test_json_schema_lists_every_shape() -> None:
    schema = spec_json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    refs = [
        x["$ref"].rsplit("/", 1)[1] for x in schema["properties"]["constraints"]["items"]["oneOf"]
    ]
    assert refs == [m.__name__ for m in SHAPES.values()]
    for name, model in SHAPES.items():
        shape = schema["$defs"][model.__name__]["properties"]["shape"]
        assert shape["const"] == name
    assert "gamma" not in schema["$defs"]["SpeedConstraint"]["properties"]
    assert "keep" not in schema["$defs"]["HalfSpaceConstraint"]["properties"]
    assert "half_angle_deg" in schema["$defs"]["PointingConstraint"]["properties"]


# --- end to end: load (with the initial-state checks), build, check, step -------------------


@pytest.mark.parametrize("case", GOOD, ids=str)
def test_end_to_end_load_compile_step(case: str) -> None:
    import geocbf_spec as gc
    from geocbf_spec.build import initial_state

    manifold, item = GOOD[case]
    spec = gc.loads_spec(with_constraints(manifold, f"  - {item}\n"))
    ctrl = gc.compile_spec(spec)
    (blk,) = ctrl.constraints.blocks  # one constraint: one block of its shape
    shape = spec.constraints[0].shape
    assert blk.shape.name == shape and list(blk.index) == [0]
    assert ctrl.constraints.moving == spec.constraints[0].moving
    q0, v0 = initial_state(spec)
    rows = ctrl.evaluate(0.0, q0, v0)
    assert float(rows.g[0]) > 0 and float(rows.h[0]) > 0
    res = gc.simulate_spec(spec, t_final=0.05, dt=0.001)
    assert res.g.shape[1] == 1 and np.all(np.isfinite(res.g)) and np.min(res.g) >= 0


def test_blocks_group_by_shape_in_order_of_first_appearance() -> None:
    import geocbf_spec as gc

    items = [
        GOOD["speed"][1],
        GOOD["halfspace"][1],
        GOOD["ball"][1],
        GOOD["cylinder"][1].replace("pillar", "pillar2"),
        GOOD["moving-ball-r3"][1],
        GOOD["cylinder"][1],
        GOOD["halfspace"][1].replace("floor", "ceiling").replace("[0, 0, -2]", "[0, 0, 1]"),
    ]
    spec = gc.loads_spec(with_constraints("R3", "".join(f"  - {x}\n" for x in items)))
    cs = gc.compile_spec(spec).constraints
    assert [b.shape.name for b in cs.blocks] == ["speed", "halfspace", "ball", "cylinder"]
    assert [list(b.index) for b in cs.blocks] == [[0], [1, 6], [2, 4], [3, 5]]
    assert cs.names == ("rate_limit", "floor", "post", "pillar2", "intruder", "pillar", "ceiling")
    np.testing.assert_array_equal(cs.sign, [1, 1, -1, -1, -1, -1, 1])
    np.testing.assert_array_equal(cs.gamma, [0, 2, 2, 2, 2, 2, 2])  # speed has no gamma: 0
    np.testing.assert_array_equal(cs.mu, [5, 10, 10, 10, 10, 10, 10])
    assert cs.moving


INITIAL_BAD = [
    (
        "halfspace",
        "R3",
        "{name: floor, shape: halfspace, normal: [0, 0, -2], offset: -1.0, gamma: 2, mu: 10}",
        ["violates constraint 'floor' (halfspace): g = -0.5 < 0", "move initial.q"],
    ),
    (
        "ellipsoid",
        "R3",
        "{name: tank, shape: ellipsoid, center: [0, 0, 0], semi_axes: [0.4, 2, 1], keep: inside, "
        "gamma: 2, mu: 10}",
        ["violates constraint 'tank' (ellipsoid)", "outside the region it must keep inside"],
    ),
    (
        "cylinder",
        "R3",
        "{name: pillar, shape: cylinder, point: [0, 0, 0], axis: [0, 0, 1], radius: 0.6, "
        "keep: outside, gamma: 2, mu: 10}",
        ["violates constraint 'pillar' (cylinder)", "inside the region it must keep outside"],
    ),
    (
        "speed",
        "S2",
        "{name: slow, shape: speed, max: 1.0, mu: 5}",
        ["violates constraint 'slow' (speed): g = -8 < 0", "initial.v", "lower initial.v"],
    ),
    (
        "pointing",
        "SO3",
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [0, 0.2, 1], "
        "half_angle_deg: 30, keep: outside, gamma: 1, mu: 5}",
        ["violates constraint 'sun' (pointing)", "inside the region it must keep outside"],
    ),
    (
        "moving-ball",
        "R3",
        "{name: intruder, keep: outside, radius: 0.5, gamma: 2, mu: 10, "
        "center: {kind: sines, x: {offset: 0.6, rate: -0.5}}}",
        ["violates constraint 'intruder': g = "],
    ),
]


@pytest.mark.parametrize("case", INITIAL_BAD, ids=lambda c: c[0])
def test_initial_state_rule_holds_for_every_shape(case: tuple[str, str, str, list[str]]) -> None:
    import geocbf_spec as gc

    _id, manifold, item, parts = case
    text = with_constraints(manifold, f"  - {item}\n")
    with pytest.raises(SpecError) as info:
        gc.loads_spec(text, source="x.yaml")
    err = info.value
    assert err.path == "constraints[0]" and err.line == text.splitlines().index(f"  - {item}") + 1
    for p in parts:
        assert p in err.errors[0]["message"], (p, str(err))


def test_initial_h_rule_for_a_moving_ball() -> None:
    """h > 0 at t = 0 includes the centre's own velocity (a ball closing in on q0)."""
    import geocbf_spec as gc

    # q0 = (0.5, 0, 0) at rest; the centre starts 0.6 away and rushes at it: g > 0, h < 0.
    item = (
        "{name: intruder, keep: outside, radius: 0.5, gamma: 0.1, mu: 10, "
        "center: {kind: sines, x: {offset: 1.1, rate: -20}}}"
    )
    with pytest.raises(SpecError) as info:
        gc.loads_spec(with_constraints("R3", f"  - {item}\n"))
    assert "not in the interior of C for constraint 'intruder'" in str(info.value)
    fixed = item.replace("rate: -20", "rate: 0")
    gc.loads_spec(with_constraints("R3", f"  - {fixed}\n"))  # the same ball at rest is fine


def _geocbf(*args: str) -> subprocess.CompletedProcess[str]:
    """``geocbf ARGS`` (in this process: the command's output is checked; tests/cli_inproc.py)."""
    return run_cli(*args)


def test_check_warns_when_a_moving_obstacle_meets_the_reference(tmp_path: Path) -> None:
    # The reference is x = 1 + 0.5 sin t, y = z = 0 (t in [0, 5]); the intruder's centre moves
    # along x = 4 - t at y = 0.2: it is within 0.5 of the reference for t in about [2.2, 3.1].
    crossing = (
        "{name: intruder, keep: outside, radius: 0.5, gamma: 2, mu: 10, "
        "center: {kind: sines, x: {offset: 4, rate: -1}, y: 0.2}}"
    )
    away = crossing.replace("intruder", "far").replace("y: 0.2", "y: 0.2, z: 3")
    spec = tmp_path / "moving.yaml"
    spec.write_text(with_constraints("R3", f"  - {crossing}\n  - {away}\n"))
    out = _geocbf("check", str(spec))
    assert out.returncode == 0, out.stderr
    warnings = [x for x in out.stdout.splitlines() if x.startswith("warning")]
    assert len(warnings) == 1, out.stdout
    assert "moving constraint 'intruder' (ball) meets the reference at t = " in warnings[0]
    t = float(warnings[0].split("at t = ")[1].split()[0])
    # first time |p(t) - q_d(t)| < 0.5, on the simulation's dt grid
    ts = np.arange(0, 5.0 + 1e-12, 0.001)
    d = np.hypot(4 - ts - (1 + 0.5 * np.sin(ts)), 0.2)
    assert t == pytest.approx(ts[np.argmax(d < 0.5)], abs=1.5e-3)
    assert 2.0 < t < 2.6
    # the same spec without the crossing obstacle: no warning
    spec.write_text(with_constraints("R3", f"  - {away}\n"))
    out = _geocbf("check", str(spec))
    assert out.returncode == 0 and "warning" not in out.stdout, out.stdout


def test_moving_pointing_direction_warning() -> None:
    """A pointing keep-out whose direction sweeps onto the reference attitude's body axis."""
    import geocbf_spec as gc
    from geocbf_spec.build import moving_reference_conflicts

    # Reference: a spin about z from the identity, so the body z axis stays e3. The sun moves
    # along the spherical family theta = 1.5 - 0.5 t, phi = 0: its angle to e3 is theta(t).
    item = (
        "{name: sun, shape: pointing, body_axis: [0, 0, 1], "
        "direction: {kind: spherical, theta: {offset: 1.5, rate: -0.5}}, half_angle_deg: 20, "
        "keep: outside, gamma: 1, mu: 5}"
    )
    text = with_constraints("SO3", f"  - {item}\n") + "simulation: {t_final: 4.0, dt: 0.01}\n"
    spec = gc.loads_spec(text)
    ctrl = gc.compile_spec(spec)
    (w,) = moving_reference_conflicts(spec, ctrl.manifold, ctrl.constraints, ctrl.reference)
    assert "moving constraint 'sun' (pointing)" in w
    t = float(w.split("at t = ")[1].split()[0])
    # theta(t) = 1.5 - 0.5 t is below the 20 deg half-angle from t = 2.30
    assert t == pytest.approx((1.5 - math.radians(20)) / 0.5, abs=0.011)


def test_initial_speed_on_its_limit_is_not_interior() -> None:
    """Relative degree 1: h = g, so |v0| = max (g = 0) fails Prop. 2 (i) with its own words."""
    import geocbf_spec as gc

    item = "{name: slow, shape: speed, max: 3.0, mu: 5}"  # the S2 base starts at |v| = 3
    with pytest.raises(SpecError) as info:
        gc.loads_spec(with_constraints("S2", f"  - {item}\n"))
    msg = info.value.errors[0]["message"]
    assert "not in the interior of C for constraint 'slow' (speed): h = g = 0 <= 0" in msg
    assert "gamma" not in msg and "lower initial.v" in msg
    gc.loads_spec(with_constraints("S2", f"  - {item.replace('3.0', '3.01')}\n"))


@pytest.mark.parametrize("manifold", ["R3", "S2", "SO3"])
def test_geocbf_check_lists_every_shape(manifold: str, tmp_path: Path) -> None:
    """One ``geocbf check`` per manifold with every shape of it: one table row per constraint,
    in the user's order, each naming its shape."""
    cases = [k for k, (m, _item) in GOOD.items() if m == manifold and k != "ball-explicit"]
    items = [GOOD[k][1].replace("{name: ", f"{{name: n{j}-", 1) for j, k in enumerate(cases)]
    path = tmp_path / "all.yaml"
    path.write_text(with_constraints(manifold, "".join(f"  - {x}\n" for x in items)))
    out = _geocbf("check", str(path))
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    lines = out.stdout.splitlines()
    rows = [x for x in lines if x.startswith("n") and x[1 : x.find("-")].isdigit()]
    assert [int(r[1 : r.find("-")]) for r in rows] == list(range(len(cases)))
    for row, k in zip(rows, cases, strict=True):
        shape = "ball" if k.startswith("moving-ball") else k.split("-")[0]
        assert row.split()[-1] != "" and f"  {shape} " in row, row


def test_geocbf_simulate_a_spec_with_every_r3_shape(tmp_path: Path) -> None:
    import json

    cases = [k for k, (m, _item) in GOOD.items() if m == "R3" and k != "ball-explicit"]
    items = [GOOD[k][1].replace("{name: ", f"{{name: n{j}-", 1) for j, k in enumerate(cases)]
    path = tmp_path / "all.yaml"
    path.write_text(with_constraints("R3", "".join(f"  - {x}\n" for x in items)))
    # (--no-plots: drawing the new shapes is another part of issue 13)
    out = _geocbf(
        "simulate", str(path), "--out", str(tmp_path / "run"), "--t-final", "0.1", "--no-plots"
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    text = json.dumps(summary)
    assert all(f"n{j}-" in text for j in range(len(cases))), text[:500]
    assert '"safe": true' in text
