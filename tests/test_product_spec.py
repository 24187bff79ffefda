"""The YAML form of product systems (SPEC.md "Product systems"; ``geocbf_spec.spec.product``).

* the example specs in ``specs/products/`` load and build the controllers of
  ``geocbf_spec.product_examples`` (whose claims ``tests/test_product_examples.py`` tests): the
  same states, rows and steps;
* validation names the body and the shape: an unknown body, a shape the body's manifold lacks,
  a separation with a body that has no position, a pair listed twice, per-body keys that do
  not match the bodies, extra keys;
* every field of the product models has a description; the models are frozen pure data.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from geocbf_spec import product_examples as E
from geocbf_spec.errors import SpecError
from geocbf_spec.products import build_product
from geocbf_spec.spec.product import ProductSpec, load_product_spec, loads_product_spec

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs" / "products"
CASES = [
    ("team_swap_8.yaml", E.team_swap),
    ("se3_docking.yaml", E.se3_docking),
    ("pendulum_mass.yaml", E.pendulum_and_mass),
]


@pytest.mark.parametrize(("file", "example"), CASES, ids=[c[0] for c in CASES])
def test_example_specs_build_the_tested_examples(file, example):
    spec = load_product_spec(SPECS / file)
    ctrl, q0, v0 = build_product(spec)
    ref_ctrl, rq, rv, t_final, dt = example()
    assert spec.simulation.t_final == t_final and spec.simulation.dt == dt
    assert np.allclose(q0, rq, atol=1e-15) and np.allclose(v0, rv, atol=1e-15)
    assert ctrl.kind == ref_ctrl.kind and ctrl.constraints.size == ref_ctrl.constraints.size
    rng = np.random.default_rng(0)
    man = ctrl.manifold
    q, v = man.project(q0 + 0.05 * rng.normal(size=q0.shape), v0)
    for t in (0.0, 0.7):
        a, b = ctrl.evaluate(t, q, v), ref_ctrl.evaluate(t, q, v)
        for f in ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1"):
            assert np.allclose(getattr(a, f), getattr(b, f), rtol=1e-12, atol=1e-12), f
        assert np.allclose(ctrl.step(t, q, v).u, ref_ctrl.step(t, q, v).u, atol=1e-8)
    if ref_ctrl.bounds is not None:
        assert np.array_equal(ctrl.bounds[0], ref_ctrl.bounds[0])


def _data(file: str) -> dict:
    return yaml.safe_load((SPECS / file).read_text())


def _fails(data: dict, *needles: str) -> SpecError:
    with pytest.raises(SpecError) as info:
        spec = loads_product_spec(yaml.safe_dump(data))
        build_product(spec)
    msg = str(info.value)
    for n in needles:
        assert n in msg, msg
    return info.value


def test_validation_names_the_body_and_the_shape():
    d = _data("pendulum_mass.yaml")
    bad = copy.deepcopy(d)
    bad["constraints"].append({"name": "x", "body": "ghost", "shape": "speed", "max": 1, "mu": 1})
    _fails(bad, "constraints[1].body", "unknown body 'ghost'", "bob, mass")
    bad = copy.deepcopy(d)
    bad["constraints"].append(
        {
            "name": "sun",
            "body": "mass",
            "shape": "pointing",
            "body_axis": [0, 0, 1],
            "direction": [1, 0, 0],
            "half_angle_deg": 20,
            "keep": "outside",
            "gamma": 1,
            "mu": 1,
        }
    )
    _fails(bad, "constraints[1].shape", "pointing is for SO3", "body 'mass'")
    bad = copy.deepcopy(d)
    bad["constraints"][0]["bodies"] = [["bob", "mass"], ["mass", "bob"]]
    _fails(bad, "constraints[0].bodies[1]", "listed twice")
    bad = copy.deepcopy(d)
    bad["system"]["bodies"].append({"name": "rot", "manifold": "SO3", "inertia": [1, 1, 1]})
    bad["reference"]["rot"] = {"kind": "constant", "attitude": {"axis": [0, 0, 1], "angle": 0}}
    bad["initial"]["rot"] = {"q": {"axis": [0, 0, 1], "angle": 0.5}}
    bad["constraints"][0]["bodies"] = [["bob", "rot"]]
    _fails(bad, "constraints[0].bodies[0]", "body 'rot' (SO3) has no position")
    bad = copy.deepcopy(d)
    del bad["initial"]["mass"]
    _fails(bad, "initial", "missing the initial of body 'mass'")
    bad = copy.deepcopy(d)
    bad["reference"]["moon"] = bad["reference"]["mass"]
    _fails(bad, "reference.moon", "unknown body 'moon'")
    bad = copy.deepcopy(d)
    bad["system"]["bodies"][1]["name"] = "bob"
    _fails(bad, "system.bodies[1].name", "used twice")
    bad = copy.deepcopy(d)
    bad["system"]["bodies"][0]["wings"] = 2
    _fails(bad, "system.bodies[0]", "wings")
    bad = copy.deepcopy(d)
    bad["constraints"][0]["colour"] = "red"
    _fails(bad, "constraints[0]", "colour")
    bad = copy.deepcopy(d)
    bad["reference"]["bob"] = {"kind": "sines", "x": 0, "y": 0, "z": 0}
    _fails(bad, "reference.bob.kind", "not available on S2")
    bad = copy.deepcopy(d)
    bad["qp"] = {"input_bounds": {"bob": {"max_abs": 3}}}
    _fails(bad, "qp.input_bounds", "missing the bounds of body 'mass'")


def test_se3_parts_and_their_validation():
    d = _data("se3_docking.yaml")
    bad = copy.deepcopy(d)
    del bad["constraints"][2]["part"]  # speed on SE3: which part?
    _fails(bad, "constraints[2].part", "needs part")
    bad = copy.deepcopy(d)
    bad["constraints"][0]["body"] = "sat"
    _fails(bad, "constraints[0].body", "no bodies")
    bad = copy.deepcopy(d)
    bad["constraints"][3]["part"] = "position"  # pointing on the position part
    _fails(bad, "constraints[3].shape", "pointing is for SO3", "(position, R3)")
    bad = copy.deepcopy(d)
    bad["qp"]["input_bounds"] = {"lower": [-1, -1, -1], "upper": [1, 1, 1]}
    _fails(bad, "qp.input_bounds", "length 6")
    bad = copy.deepcopy(d)
    bad["initial"]["position"] = [0.5, 0.0, 0.0]  # inside the keep-out sphere
    _fails(bad, "keep_out", "interior of the safe set")
    bad = copy.deepcopy(d)
    bad["system"]["force_frame"] = "inertial"
    _fails(bad, "system.force_frame")


def test_product_models_are_pure_frozen_data_with_described_fields():
    spec = load_product_spec(SPECS / "team_swap_8.yaml")
    with pytest.raises(Exception):  # noqa: B017 - pydantic's frozen error
        spec.name = "x"  # type: ignore[misc]
    schema = ProductSpec.model_json_schema()
    missing = []
    for owner, model in [("ProductSpec", schema), *schema.get("$defs", {}).items()]:
        for key, prop in model.get("properties", {}).items():
            if not prop.get("description"):
                missing.append(f"{owner}.{key}")
    # the reused single-manifold models carry their docs from spec/fielddocs.py
    assert not [
        m
        for m in missing
        if m.split(".")[0]
        in {
            "ProductSpec",
            "ProductSystem",
            "SE3System",
            "SE3Body",
            "R3Body",
            "S2Body",
            "SO3Body",
            "SE3Reference",
            "SE3Initial",
            "BodyConstraint",
            "SeparationConstraint",
            "BodyBounds",
            "ProductQP",
        }
    ], missing


def test_load_spec_points_product_specs_to_their_loader():
    import geocbf_spec as gc

    with pytest.raises(SpecError, match=r"'SE3' is a product system .*load_product_spec"):
        gc.load_spec(SPECS / "se3_docking.yaml")
    # the command line reads both forms (tests/test_product_cli.py)
    assert type(gc.load_any_spec(SPECS / "se3_docking.yaml")).__name__ == "ProductSpec"
    assert type(gc.load_any_spec(ROOT / "specs" / "paper_fig2_point_mass.yaml")).__name__ == "Spec"


def test_a_missing_key_of_a_body_constraint_is_named_at_its_flat_path():
    # the YAML form is flat ({body, part, shape keys}); the key path must not show the model's
    # wrapper (it read "constraints[0].body.constraint.keep": the union tag "body" and the
    # filled-in "constraint" key were taken for keys the user wrote)
    d = _data("se3_docking.yaml")
    del d["constraints"][0]["keep"]
    err = _fails(d, "constraints[0].keep: missing required key 'keep'")
    assert "body.constraint" not in str(err)
    d = _data("team_swap_8.yaml")
    d["constraints"].insert(0, {"name": "w", "body": "agent0", "shape": "halfspace",
                                "normal": [1, 0, 0], "gamma": 1, "mu": 1})  # fmt: skip
    _fails(d, "constraints[0].offset: missing required key 'offset'; add 'offset: ...' to "
           "constraints[0]")  # fmt: skip
