"""The spec layer on valid input: parsing, resolved values, defaults, API, JSON Schema."""

from __future__ import annotations

import math
from pathlib import Path

import jsonschema
import numpy as np
import pydantic
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geocbf_spec.errors import SpecError
from geocbf_spec.lie import exp_so3, rotation_residual
from geocbf_spec.spec import (
    QP,
    CircleReference,
    Constraint,
    InputBounds,
    R3System,
    S2System,
    Signal,
    SO3System,
    Spec,
    clf_c1,
    load_spec,
    parse_spec_text,
    spec_json_schema,
    validate_spec_data,
)
from geocbf_spec.spec.loader import parse_yaml
from geocbf_spec.spec.models import all_keys

DATA = Path(__file__).parent / "data"
GOOD = sorted(DATA.glob("*.yaml"))
EYE = np.eye(3)


def spec_text(manifold: str, **parts: str) -> str:
    """A small valid spec; ``parts`` replace whole top-level sections (YAML flow text)."""
    sections = {
        "R3": {
            "system": "{manifold: R3, mass: 1.0}",
            "reference": "{kind: constant, point: [1, 0, 0]}",
            "initial": "{q: [0, 0, 0]}",
        },
        "S2": {
            "system": "{manifold: S2, mass: 1.0, length: 1.0}",
            "reference": "{kind: constant, point: [0, 0, 1]}",
            "initial": "{q: [1, 0, 0]}",
        },
        "SO3": {
            "system": "{manifold: SO3, inertia: [1, 1, 1]}",
            "reference": "{kind: constant, attitude: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}",
            "initial": "{q: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}",
        },
    }[manifold]
    sections = {"name": "t", **sections, "clf": "{alpha: 4, eps: 1, eta: 1}", **parts}
    return "".join(f"{k}: {v}\n" for k, v in sections.items())


def parse(manifold: str, **parts: str) -> Spec:
    return parse_spec_text(spec_text(manifold, **parts))


# --- the fixture specs --------------------------------------------------------------------------


def test_fixture_specs_exist_for_each_manifold() -> None:
    names = {p.name for p in GOOD}
    for m in ("r3", "s2", "so3"):
        assert f"{m}_minimal.yaml" in names and f"{m}_full.yaml" in names


@pytest.mark.parametrize("path", GOOD, ids=lambda p: p.name)
def test_fixture_specs_load(path: Path) -> None:
    spec = load_spec(path)
    assert spec.manifold == path.name.split("_")[0].upper()
    # every rotation is a 3x3 matrix on SO(3); every S2 point is unit
    if spec.manifold == "SO3":
        assert np.shape(spec.initial.q) == (3, 3)
        assert rotation_residual(np.array(spec.initial.q)) < 1e-12
        for c in spec.constraints:
            assert rotation_residual(np.array(c.center)) < 1e-9
    if spec.manifold == "S2":
        assert abs(np.linalg.norm(spec.initial.q) - 1) < 1e-9


@pytest.mark.parametrize("path", GOOD, ids=lambda p: p.name)
def test_json_schema_accepts_good_specs(path: Path) -> None:
    schema = spec_json_schema()
    data, _ = parse_yaml(path.read_text())
    jsonschema.Draft202012Validator(schema).validate(data)


@pytest.mark.parametrize("path", GOOD, ids=lambda p: p.name)
def test_dump_round_trip(path: Path) -> None:
    spec = load_spec(path)
    again = Spec.model_validate(spec.model_dump())  # the dump is the canonical (resolved) form
    assert again.model_dump() == spec.model_dump()
    assert again.constraints == tuple(
        c.model_copy(update={"radius": None, "half_angle": None}) for c in spec.constraints
    )
    jsonschema.Draft202012Validator(spec_json_schema()).validate(spec.model_dump(mode="json"))


def test_json_schema_shape() -> None:
    schema = spec_json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$schema"].startswith("https://json-schema.org/draft/2020-12")
    assert schema["title"] == "geocbf spec" and schema["description"]
    assert "lambda" in schema["$defs"]["QP"]["properties"]
    assert "half_angle_deg" in schema["$defs"]["Constraint"]["properties"]
    v = jsonschema.Draft202012Validator(schema)
    data, _ = parse_yaml((DATA / "s2_full.yaml").read_text())
    assert v.is_valid(data)
    bad = {**data, "colour": 1}
    assert not v.is_valid(bad)
    bad = {**data, "qp": {"lambda_": 3}}
    assert not v.is_valid(bad)
    c = dict(data["constraints"][0])
    c["half_angle"] = 0.3  # with half_angle_deg: both twins
    assert not v.is_valid({**data, "constraints": [c]})
    c = {k: x for k, x in data["constraints"][0].items() if k != "half_angle_deg"}
    assert not v.is_valid({**data, "constraints": [c]})  # no level at all


# --- resolved values ----------------------------------------------------------------------------


def test_r3_full_values() -> None:
    spec = load_spec(DATA / "r3_full.yaml")
    assert isinstance(spec.system, R3System)
    assert spec.system.gravity == (0.0, 0.0, -9.81)
    ball, c1 = spec.constraints
    assert ball.b == pytest.approx(3.0**2 / 2) and ball.radius == 3.0
    assert (ball.delta, ball.sign) == (0, 1)
    assert c1.name == "c1" and c1.b == 0.125 and c1.mu == 10.0
    assert (c1.delta, c1.sign) == (1, -1)
    assert spec.qp.H_matrix() == ((1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 3.0))
    assert spec.qp.lambda_ == 500.0
    assert spec.qp.input_bounds is not None
    assert spec.qp.input_bounds.lower == (-20.0, -20.0, -20.0)
    assert spec.qp.input_bounds.upper == (20.0, 20.0, 20.0)
    assert (spec.qp.fallback, spec.qp.backend) == ("least_violation", "cvxpy")
    assert spec.controller.kind == "safety_filter"
    assert spec.simulation.dt == 1e-3  # YAML 1.2 float "1e-3"
    assert spec.simulation.control_period == 0.01 and spec.simulation.project is True
    assert spec.verification.position_bounds is not None
    assert spec.verification.position_bounds.lower == (-3.0, -3.0, -3.0)
    ref = spec.reference
    assert ref.kind == "sines"
    assert ref.y == Signal(offset=0.25) and ref.z.terms[0].phase == 0.0


def test_s2_full_values() -> None:
    spec = load_spec(DATA / "s2_full.yaml")
    assert isinstance(spec.system, S2System) and spec.system.gravity == 9.81
    ref = spec.reference
    assert isinstance(ref, CircleReference)
    assert ref.axis == (0.0, 0.0, -1.0)  # normalised
    assert ref.half_angle == pytest.approx(math.pi / 4)
    assert ref.rate == pytest.approx(-math.pi / 2)  # rate_deg: -90
    assert not hasattr(ref, "rate_deg")
    inner, outer = spec.constraints
    assert inner.b == pytest.approx(1 - math.cos(math.radians(30)))
    assert inner.half_angle == pytest.approx(math.radians(30))
    assert outer.b == pytest.approx(1 - math.cos(1.2))
    assert spec.qp.input_bounds is not None
    assert spec.qp.input_bounds.lower == (-20.0, -20.0, -30.0)
    assert spec.qp.H_matrix() == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def test_so3_full_values() -> None:
    spec = load_spec(DATA / "so3_full.yaml")
    assert isinstance(spec.system, SO3System)
    assert spec.system.inertia[0] == (1.0, 0.1, 0.0)
    assert spec.system.gravity_torque == (0.0, 0.0, -2.0)
    assert np.allclose(spec.reference.frame, EYE)  # quaternion [2, 0, 0, 0] normalised
    near, avoid = spec.constraints
    assert near.b == pytest.approx(1 - math.cos(math.radians(120)))
    assert np.allclose(avoid.center, np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    assert np.allclose(spec.initial.q, exp_so3([0, 0, 0.2]), atol=1e-12)
    assert spec.qp.H_matrix() == ((2.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 2.0))
    assert spec.controller.kind == "clf_qp"


def test_minimal_defaults() -> None:
    spec = load_spec(DATA / "s2_minimal.yaml")
    assert spec.constraints == ()
    assert spec.system.gravity == 9.81
    assert spec.qp == QP() and spec.qp.H == "identity" and spec.qp.lambda_ == 1000.0
    assert spec.qp.input_bounds is None and spec.qp.fallback == "zero"
    assert spec.qp.backend == "daqp"
    assert (spec.controller.kind, spec.controller.kp, spec.controller.kd) == ("clf_cbf_qp", 4, 3)
    sim = spec.simulation
    assert (sim.t_final, sim.dt, sim.control_period, sim.project) == (10.0, 1e-3, None, False)
    ver = spec.verification
    assert (ver.samples, ver.seed, ver.velocity_bound, ver.input_bound) == (20000, 0, 3.0, 50.0)
    assert ver.position_bounds is None
    so3 = load_spec(DATA / "so3_minimal.yaml")
    assert so3.system.inertia == ((1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 3.0))
    assert so3.system.gravity_torque == (0.0, 0.0, 0.0)
    assert so3.initial.v == (0.0, 0.0, 0.0)
    r3 = load_spec(DATA / "r3_minimal.yaml")
    assert r3.system.gravity == (0.0, 0.0, 0.0)
    assert r3.reference.point == (1.0, 0.0, 0.0) and r3.reference.attitude is None


def test_spherical_and_spin_frames() -> None:
    sph = load_spec(DATA / "s2_spherical.yaml")
    assert np.allclose(sph.reference.frame, exp_so3([math.pi / 2, 0, 0]), atol=1e-12)
    assert sph.reference.theta == Signal(offset=1.0)
    zyx = parse("SO3", reference="{kind: zyx, yaw: 0.1}")
    assert zyx.reference.frame == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    assert zyx.reference.roll == Signal()
    spin = load_spec(DATA / "so3_spin.yaml")
    assert np.allclose(spin.reference.attitude, exp_so3([0, 0.5, 0]), atol=1e-12)
    assert spin.reference.omega == (0.0, 0.0, 1.0)
    assert spin.qp.H_matrix() == ((3.0, 0.0, 0.0), (0.0, 3.0, 0.0), (0.0, 0.0, 3.0))


def test_levels() -> None:
    r = 1.7
    spec = parse(
        "R3", constraints=f"[{{center: [0, 0, 0], keep: inside, radius: {r}, gamma: 1, mu: 1}}]"
    )
    assert spec.constraints[0].b == pytest.approx(r * r / 2)
    assert spec.constraints[0].name == "c0"
    spec = parse(
        "S2",
        constraints="[{center: [0, 0, -1], keep: outside, half_angle_deg: 30, "
        "gamma: 1, mu: 1}, {center: [0, 0, -1], keep: outside, half_angle: 0.5, "
        "gamma: 1, mu: 1}, {center: [0, 0, -1], keep: outside, b: 0.25, gamma: 1, mu: 1}]",
    )
    b = [c.b for c in spec.constraints]
    assert b == pytest.approx([1 - math.cos(math.pi / 6), 1 - math.cos(0.5), 0.25])
    assert [c.name for c in spec.constraints] == ["c0", "c1", "c2"]
    spec = parse(
        "SO3",
        constraints="[{center: {quaternion: [1, 0, 0, 0]}, keep: inside, "
        "half_angle_deg: 150, gamma: 1, mu: 1}]",
    )
    assert spec.constraints[0].b == pytest.approx(1 - math.cos(math.radians(150)))


def test_deg_twins_store_radians_only() -> None:
    spec = parse(
        "S2",
        reference="{kind: circle, axis: [0, 0, 3], half_angle_deg: 60, "
        "rate_deg: 90, phase_deg: -45}",
    )
    ref = spec.reference
    assert (ref.half_angle, ref.rate, ref.phase) == pytest.approx(
        (math.pi / 3, math.pi / 2, -math.pi / 4)
    )
    assert ref.axis == (0.0, 0.0, 1.0)
    assert "half_angle_deg" not in ref.model_dump() and "rate_deg" not in type(ref).model_fields
    spec = parse("S2", reference="{kind: circle, axis: [0, 0, 1], half_angle: 0.5}")
    assert (spec.reference.rate, spec.reference.phase) == (0.0, 0.0)


# --- rotations ----------------------------------------------------------------------------------


def _rotation(form: str) -> np.ndarray:
    return np.array(parse("SO3", initial=f"{{q: {form}}}").initial.q)


def test_rotation_forms_agree() -> None:
    axis = np.array([1.0, -2.0, 0.5])
    angle = 0.9
    u = axis / np.linalg.norm(axis)
    quat = [math.cos(angle / 2), *(math.sin(angle / 2) * u)]
    R = exp_so3(u * angle)
    rows = "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in R) + "]"
    forms = [
        f"{{axis: {axis.tolist()}, angle: {angle}}}",
        f"{{axis: {(3 * axis).tolist()}, angle_deg: {math.degrees(angle)!r}}}",
        f"{{quaternion: {[float(x) for x in quat]}}}",
        f"{{quaternion: {[-2 * float(x) for x in quat]}}}",  # scaled and sign-flipped
        rows,
    ]
    for form in forms:
        assert np.allclose(_rotation(form), R, atol=1e-12), form


def test_rotation_matrix_within_tolerance_is_kept_as_given() -> None:
    R = exp_so3([0.1, 0.2, 0.3])
    R_noisy = R + 1e-8 * np.array([[1, 0, 0], [0, 0, 0], [0, 0, 0]])
    rows = "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in R_noisy)
    got = _rotation(rows + "]")
    assert np.array_equal(got, R_noisy)  # never "fixed"
    with pytest.raises(SpecError) as info:
        R_bad = R + 1e-5 * np.array([[1, 0, 0], [0, 0, 0], [0, 0, 0]])
        _rotation("[" + ", ".join(str(r.tolist()) for r in R_bad) + "]")
    assert info.value.path == "initial.q"


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda a: np.linalg.norm(a) > 0.1),
    st.floats(-3, 3),
)
def test_axis_angle_matches_quaternion(axis: list[float], angle: float) -> None:
    u = np.array(axis) / np.linalg.norm(axis)
    q = [math.cos(angle / 2), *(math.sin(angle / 2) * u)]
    a = Spec.model_validate(_so3_data({"axis": axis, "angle": angle})).initial.q
    b = Spec.model_validate(_so3_data({"quaternion": q})).initial.q
    assert np.allclose(a, b, atol=1e-12)


def _so3_data(q: object) -> dict:
    return {
        "name": "t",
        "system": {"manifold": "SO3", "inertia": [1, 1, 1]},
        "reference": {"kind": "constant", "attitude": {"quaternion": [1, 0, 0, 0]}},
        "clf": {"alpha": 4, "eps": 1, "eta": 1},
        "initial": {"q": q},
    }


# --- QP, bounds, signals, clf -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("H", "expected"),
    [
        ("identity", np.eye(3)),
        ("2.5", 2.5 * np.eye(3)),
        ("[1, 2, 3]", np.diag([1.0, 2.0, 3.0])),
        ("[[2, 1, 0], [1, 2, 0], [0, 0, 1]]", np.array([[2, 1, 0], [1, 2, 0], [0, 0, 1.0]])),
    ],
)
def test_H_forms(H: str, expected: np.ndarray) -> None:
    spec = parse("R3", qp=f"{{H: {H}}}")
    Hm = spec.qp.H_matrix()
    assert isinstance(Hm, tuple) and np.array_equal(np.array(Hm), expected)


def test_input_bounds_forms() -> None:
    ib = parse("R3", qp="{input_bounds: {max_abs: 7}}").qp.input_bounds
    assert ib is not None and (ib.lower, ib.upper) == ((-7.0,) * 3, (7.0,) * 3)
    ib = parse("R3", qp="{input_bounds: {lower: [-1, -2, -3], upper: [1, 2, 3]}}").qp.input_bounds
    assert ib is not None and ib.upper == (1.0, 2.0, 3.0) and ib.max_abs is None
    assert InputBounds(max_abs=2.0).lower == (-2.0, -2.0, -2.0)


def test_signal_evaluate_matches_finite_differences() -> None:
    s = Signal.model_validate(
        {
            "offset": 0.3,
            "rate": -0.2,
            "terms": [
                {"amplitude": 1.5, "frequency": 2.0, "phase": 0.4},
                {"amplitude": -0.5, "frequency": 0.7},
            ],
        }
    )
    t = 1.234
    v, d1, d2 = s.evaluate(t)
    assert isinstance(v, float)
    expected = 0.3 - 0.2 * t + 1.5 * math.sin(2 * t + 0.4) - 0.5 * math.sin(0.7 * t)
    assert v == pytest.approx(expected)
    h = 1e-5
    assert d1 == pytest.approx((s.evaluate(t + h)[0] - s.evaluate(t - h)[0]) / (2 * h), rel=1e-7)
    assert d2 == pytest.approx((s.evaluate(t + h)[1] - s.evaluate(t - h)[1]) / (2 * h), rel=1e-6)
    ts = np.linspace(0, 3, 7)
    V, D1, D2 = s.evaluate(ts)
    assert V.shape == D1.shape == D2.shape == (7,)
    assert np.allclose(V, [s.evaluate(float(x))[0] for x in ts])
    assert Signal().evaluate(2.0) == (0.0, 0.0, 0.0)
    assert Signal(offset=1.0, rate=2.0).evaluate(np.zeros((2, 2)))[1].shape == (2, 2)


def test_clf_c1() -> None:
    spec = parse("R3", system="{manifold: R3, mass: 2.0}", clf="{alpha: 3, eps: 1, eta: 1}")
    lam = 2.0
    assert clf_c1(spec) == pytest.approx(2 - math.sqrt(1 + 1 / lam))
    spec = parse(
        "SO3", system="{manifold: SO3, inertia: [0.5, 2, 3]}", clf="{alpha: 2.1, eps: 1, eta: 1}"
    )  # alpha > eps^2/0.5 = 2
    assert clf_c1(spec) > 0
    with pytest.raises(SpecError) as info:
        parse(
            "SO3",
            system="{manifold: SO3, inertia: [0.5, 2, 3]}",
            clf="{alpha: 1.9, eps: 1, eta: 1}",
        )
    assert info.value.path == "clf" and "= 2" in str(info.value)
    assert clf_c1(parse("S2", clf="{alpha: 1, eps: 0, eta: 1}")) == pytest.approx(1.0)


# --- API behaviour ------------------------------------------------------------------------------


def test_models_are_frozen_and_hashable() -> None:
    spec = load_spec(DATA / "so3_full.yaml")
    with pytest.raises(pydantic.ValidationError):
        spec.name = "other"  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError):
        spec.constraints[0].b = 0.3  # type: ignore[misc]
    assert isinstance(spec.constraints, tuple)
    assert hash(spec) == hash(load_spec(DATA / "so3_full.yaml"))


def test_python_construction_and_numpy_inputs() -> None:
    spec = Spec(
        name="py",
        system=S2System(manifold="S2", mass=np.float64(1.0), length=1),
        reference={"kind": "constant", "point": np.array([0.0, 0.0, 1.0])},
        constraints=[
            Constraint(
                center=np.array([0, 0, 1.0]), keep="outside", half_angle_deg=20, gamma=1, mu=1
            )
        ],
        clf={"alpha": 4, "eps": 1, "eta": 1},
        qp=QP(lambda_=10.0, H=np.eye(3)),
        initial={"q": np.array([1.0, 0, 0])},
    )
    assert spec.constraints[0].name == "c0"
    assert spec.constraints[0].b == pytest.approx(1 - math.cos(math.radians(20)))
    assert spec.qp.lambda_ == 10.0 and spec.qp.model_dump()["lambda"] == 10.0
    assert spec.reference.point == (0.0, 0.0, 1.0)
    with pytest.raises(pydantic.ValidationError):
        S2System(manifold="S2", mass=True, length=1)
    with pytest.raises(pydantic.ValidationError):
        S2System(manifold="S2", mass=np.nan, length=1)
    with pytest.raises(pydantic.ValidationError):
        S2System(manifold="S2", mass=np.bool_(True), length=1)


def test_validate_spec_data_raises_spec_error() -> None:
    data, _ = parse_yaml((DATA / "s2_minimal.yaml").read_text())
    assert validate_spec_data(data).name == "s2-minimal"
    data["system"] = {**data["system"], "mass": -1}
    with pytest.raises(SpecError) as info:
        validate_spec_data(data, source="mem")
    assert (info.value.path, info.value.line, info.value.file) == ("system.mass", None, "mem")
    assert str(info.value).startswith("mem: system.mass: expected a number > 0")


def test_extra_validators_get_file_and_line() -> None:
    text = (DATA / "s2_full.yaml").read_text()

    def initial_in_safe_set(spec: Spec) -> list[tuple[str, str]]:
        return [
            ("constraints[1].half_angle", "the initial state violates it"),
            ("initial.q", "not in the interior"),
        ]

    with pytest.raises(SpecError) as info:
        parse_spec_text(text, source="x.yaml", validators=[lambda s: [], initial_in_safe_set])
    err = info.value
    lines = text.splitlines()
    assert err.errors[0]["path"] == "constraints[1].half_angle"  # given as half_angle
    assert "half_angle: 1.2" in lines[err.errors[0]["line"] - 1]
    assert err.errors[1]["path"] == "initial.q"
    assert lines[err.errors[1]["line"] - 1].startswith("initial:")

    def deg(spec: Spec) -> list[tuple[str, str]]:
        return [("constraints[0].half_angle", "too wide")]

    with pytest.raises(SpecError) as info:
        parse_spec_text(text, source="x.yaml", validators=[deg])
    assert info.value.path == "constraints[0].half_angle_deg"  # the key the user wrote
    assert "half_angle_deg: 30" in lines[info.value.line - 1]


def test_union_tags_are_not_keys() -> None:
    keys = all_keys()
    for tag in (
        "R3",
        "S2",
        "SO3",
        "constant",
        "sines",
        "spherical",
        "circle",
        "zyx",
        "spin",
        "3-vector",
        "rotation-input",
        "H-name",
        "H-scalar",
        "H-diagonal",
        "H-matrix",
    ):
        assert tag not in keys


def test_utf8_bom_and_yaml12_floats() -> None:
    text = "\ufeff" + spec_text("R3", simulation="{dt: 1.0e-4, t_final: 2E1}")
    spec = parse_spec_text(text.encode("utf-8"))
    assert (spec.simulation.dt, spec.simulation.t_final) == (1e-4, 20.0)


def test_merge_keys_and_aliases_are_fine() -> None:
    text = spec_text("R3", constraints="[]") + ("x-gains: &g {gamma: 2.0, mu: 3.0}\n")
    with pytest.raises(SpecError):  # an unknown top-level key, even as an anchor holder
        parse_spec_text(text)
    text = (
        "name: t\nsystem: {manifold: R3, mass: 1}\nreference: {kind: constant, point: [0, 0, 0]}\n"
        "constraints:\n  - &c {center: [0, 0, 0], keep: inside, radius: 2, gamma: 1, mu: 1}\n"
        "  - {<<: *c, name: second, radius: 3}\n"
        "clf: {alpha: 4, eps: 1, eta: 1}\ninitial: {q: [0.1, 0, 0]}\n"
    )
    spec = parse_spec_text(text)
    assert [c.b for c in spec.constraints] == [2.0, 4.5]
    assert [c.name for c in spec.constraints] == ["c0", "second"]
