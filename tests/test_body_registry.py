"""Composite bodies in the registry (issue 14): SE3's :class:`BodyEntry`, the body-kind queries the
spec layer dispatches through, and a contract test: a fake composite body, registered by a test
(one manifold class + its entry, one spec module + its models), runs end to end through
load -> build -> step -> plots in a fresh interpreter."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from geocbf_spec.errors import UsageError
from geocbf_spec.lie import exp_so3
from geocbf_spec.manifolds import registry as reg
from geocbf_spec.manifolds.product import SE3, SE3_ENTRY, ProductManifold
from geocbf_spec.manifolds.r3 import R3
from geocbf_spec.spec.product import body_input_dim, load_product_spec
from geocbf_spec.spec.product_models import BODY_MODELS, COMPOSITE_MODELS, PART_MANIFOLD

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs" / "products"


# ------------------------------------------------------------------ SE3's entry
def test_se3_is_a_registered_composite_body_not_a_simple_manifold():
    assert reg.body_names() == ("SE3",)
    assert reg.body_entry("SE3") is SE3_ENTRY
    assert "SE3" not in reg.names()  # the simple-manifold contract does not run over it
    assert SE3_ENTRY.parts == (("position", "R3"), ("attitude", "SO3"))
    assert SE3_ENTRY.position == "position"
    assert set(COMPOSITE_MODELS) == {"SE3"} and set(BODY_MODELS) == {"R3", "S2", "SO3", "SE3"}
    assert PART_MANIFOLD == {"position": "R3", "attitude": "SO3"}


def test_se3_input_dimension_and_units_come_from_its_parts():
    man = SE3(20.0, [2.0, 2.5, 1.5], "body")
    assert SE3_ENTRY.input_dim == man.input_dim == 6
    assert SE3_ENTRY.input_units == ("N",) * 3 + ("N m",) * 3
    assert [(p, k) for p, k, _u in SE3_ENTRY.input_groups] == [("position", 3), ("attitude", 3)]
    for m in (*reg.names(), *reg.body_names()):
        assert reg.body_kind_input_dim(m) == body_input_dim(m)
    assert [reg.body_kind_input_dim(m) for m in ("R3", "S2", "SO3", "SE3")] == [3, 3, 3, 6]
    assert [reg.body_kind_has_position(m) for m in ("R3", "S2", "SO3", "SE3")] == [
        True,
        True,
        False,
        True,
    ]
    assert reg.body_kind_parts("R3") == () and reg.body_kind_parts("SE3") == SE3_ENTRY.parts


def test_se3_built_from_a_validated_spec_body_equals_the_constructor():
    spec = load_product_spec(SPECS / "se3_docking.yaml")
    for integrator in ("rk4", "rkmk4"):
        man = reg.body_entry(spec.system.manifold).build(spec.system, integrator)
        ref = SE3(20.0, [2.0, 2.5, 1.5], "body", lie_group_flow=integrator == "rkmk4")
        assert isinstance(man, SE3) and man.force_frame == "body" and man.mass == 20.0
        np.testing.assert_array_equal(man.M, ref.M)
        R = exp_so3(np.array([0.1, -0.2, 0.3]))
        q = ref.join_points([np.array([1.0, 2.0, 3.0]), R])
        np.testing.assert_array_equal(man.input_matrix(q), ref.input_matrix(q))
        assert man.attitude.lie_group_flow == ref.attitude.lie_group_flow
    points, vels = SE3_ENTRY.initial_parts(spec.initial)
    np.testing.assert_array_equal(points[0], spec.initial.position)
    np.testing.assert_array_equal(points[1], spec.initial.attitude)
    np.testing.assert_array_equal(vels[1], spec.initial.omega)


def test_se3_frames_hook_gives_the_attitude_along_a_path():
    man = SE3(1.0, [1.0, 1.0, 1.0])
    Rs = np.stack([exp_so3(np.array([0.0, 0.0, a])) for a in (0.0, 0.5, 1.0)])
    q = man.join_points([np.zeros((3, 3)), Rs])
    assert SE3_ENTRY.frames is not None
    np.testing.assert_array_equal(SE3_ENTRY.frames(man, q), Rs)


def test_find_body_entry_is_none_for_simple_manifolds_and_teams():
    assert reg.find_body_entry("R3") is None
    assert reg.find_body_entry(R3(1.0)) is None
    assert reg.find_body_entry(ProductManifold([("a", R3(1.0))])) is None
    assert reg.find_body_entry(SE3(1.0, [1, 1, 1])) is SE3_ENTRY
    with pytest.raises(UsageError, match="unknown composite body 'Foo': expected one of SE3"):
        reg.body_entry("Foo")


# ------------------------------------------------------------------ registration errors
def _fields(**over):
    base = dict(SE3_ENTRY.__dict__)
    base.update(over)
    return base


def test_body_entry_rejects_incomplete_and_inconsistent_entries():
    with pytest.raises(reg.RegistrationError, match=r"missing the field.*spec_module"):
        reg.BodyEntry(**{k: v for k, v in _fields().items() if k != "spec_module"})
    with pytest.raises(reg.RegistrationError, match=r"cls\.name is 'SE3', expected 'Other'"):
        reg.BodyEntry(**_fields(name="Other"))
    with pytest.raises(reg.RegistrationError, match="unique names"):
        reg.BodyEntry(**_fields(parts=(("a", "R3"), ("a", "SO3"))))
    with pytest.raises(reg.RegistrationError, match="position 'base' is not one of the parts"):
        reg.BodyEntry(**_fields(position="base"))


def test_register_body_refuses_clashes_and_unknown_parts():
    with pytest.raises(reg.RegistrationError, match="already registered"):
        reg.register_body(reg.BodyEntry(**_fields()))  # a second SE3 entry
    with pytest.raises(reg.RegistrationError, match="register_body\\(\\) takes a BodyEntry"):
        reg.register_body("SE3")  # type: ignore[arg-type]

    class Fake(ProductManifold):
        name = "R3"

    with pytest.raises(reg.RegistrationError, match="already a registered manifold"):
        reg.register_body(reg.BodyEntry(**_fields(name="R3", cls=Fake)))

    class Fake2(ProductManifold):
        name = "Fake2"

    with pytest.raises(reg.RegistrationError, match="parts' manifolds \\['T2'\\]"):
        reg.register_body(
            reg.BodyEntry(**_fields(name="Fake2", cls=Fake2, parts=(("position", "T2"),)))
        )
    assert reg.body_names() == ("SE3",)


# ------------------------------------------------------------------ the contract: a fake body
TWIN_MANIFOLD = '''
from typing import Any

import numpy as np

from geocbf_spec.manifolds.product import ProductManifold
from geocbf_spec.manifolds.r3 import R3
from geocbf_spec.manifolds.registry import BodyEntry, register_body


class Twin(ProductManifold):
    """Two point masses of one mass: a 'lead' (the body's position) and a 'tail'."""

    name = "Twin"

    def __init__(self, mass: float) -> None:
        self.mass = float(mass)
        super().__init__([("lead", R3(mass)), ("tail", R3(mass))])

    def position_part(self):
        return 0, 1.0, True


TWIN = register_body(
    BodyEntry(
        name="Twin",
        cls=Twin,
        parts=(("lead", "R3"), ("tail", "R3")),
        build=lambda body, integrator: Twin(body.mass),
        initial_parts=lambda i: ((i.lead, i.tail), (np.zeros(3), np.zeros(3))),
        frames=None,
        position="lead",
        spec_module="twin_spec",
    )
)
'''

TWIN_SPEC = """
from typing import ClassVar, Literal

from pydantic import Field

from geocbf_spec.spec.bodies import BodyModels, register_body_models
from geocbf_spec.spec.models import Name, PositiveFloat, Reference, SpecModel, Vector3


class TwinSystem(SpecModel):
    _WHAT: ClassVar[str] = "a twin system"
    manifold: Literal["Twin"]
    mass: PositiveFloat


class TwinBody(TwinSystem):
    _WHAT: ClassVar[str] = "a twin body"
    name: Name


class TwinReference(SpecModel):
    _WHAT: ClassVar[str] = "a twin reference {lead, tail}"
    lead: Reference
    tail: Reference


class TwinInitial(SpecModel):
    _WHAT: ClassVar[str] = "a twin initial state {lead, tail}"
    lead: Vector3
    tail: Vector3


register_body_models(BodyModels("Twin", TwinSystem, TwinBody, TwinReference, TwinInitial))
"""

TWIN_YAML = """
name: twin-and-mass
system:
  manifold: product
  bodies:
    - {name: a, manifold: R3, mass: 1.0}
    - {name: tw, manifold: Twin, mass: 2.0}
reference:
  a: {kind: constant, point: [2, 0, 0]}
  tw: {lead: {kind: constant, point: [-2, 0, 0]}, tail: {kind: constant, point: [-2, 1, 0]}}
initial:
  a: {q: [-2, 0.1, 0]}
  tw: {lead: [2, 0, 0], tail: [2, 1, 0]}
constraints:
  - {name: wall, body: tw, part: tail, shape: halfspace, normal: [0, -1, 0], offset: 3,
     gamma: 2, mu: 10}
  - {name: lead_box, body: tw, part: lead, shape: ball, center: [0, 0, 0], radius: 5,
     keep: inside, gamma: 2, mu: 10}
  - {name: apart, shape: separation, bodies: all, distance: 0.5, gamma: 2, mu: 10}
clf: {alpha: 4, eps: 1, eta: 1}
qp: {input_bounds: {a: {max_abs: 5}, tw: {max_abs: 8}}}
controller: {kind: clf_cbf_qp}
simulation: {t_final: 0.2, dt: 0.01}
"""

DRIVER = """
import sys
import numpy as np
import twin_manifold  # registers the body before the spec layer builds its unions
from geocbf_spec.errors import SpecError
from geocbf_spec.manifolds.registry import body_kind_input_dim, body_kind_has_position
from geocbf_spec.products import build_product
from geocbf_spec.spec.product import loads_product_spec

text = open(sys.argv[1]).read()
spec = loads_product_spec(text)
assert body_kind_input_dim("Twin") == 6 and body_kind_has_position("Twin")
assert spec.bodies == {"a": "R3", "tw": "Twin"}, spec.bodies
ctrl, q0, v0 = build_product(spec)
man = ctrl.manifold
assert man.input_dim == 9 and q0.shape == (9,), (man.input_dim, q0.shape)
assert ctrl.constraints.names == ("wall", "lead_box", "apart"), ctrl.constraints.names
res = ctrl.step(0.0, q0, v0)
u = np.asarray(res.u)
assert u.shape == (9,) and np.isfinite(u).all(), u
assert np.all(np.abs(u[3:]) <= 8 + 1e-9) and np.all(np.abs(u[:3]) <= 5 + 1e-9), u
# the wall binds the tail's columns only; the lead's ball the lead's only
from geocbf_spec.rows import evaluate_rows
r = evaluate_rows(man, ctrl.constraints, ctrl.clf, q0, v0, ctrl.reference(0.0), 0.0)
phi0 = np.asarray(r.phi0)
assert np.all(phi0[0, :6] == 0) and np.any(phi0[0, 6:] != 0), phi0[0]
assert np.all(phi0[1, 6:] == 0) and np.any(phi0[1, 3:6] != 0), phi0[1]
# a part the Twin does not have, and a part of the wrong body kind, are named
for bad, want in (
    (text.replace("part: tail", "part: attitude"), "is not a part of body 'tw' (Twin)"),
    (text.replace("tw, part: tail", "a, part: tail"), "part is for SE3, Twin bodies"),
    (text.replace("tw, part: lead,", "tw,"), "ball on body 'tw' (Twin) needs part: lead or tail"),
    (text.replace("{lead: [2, 0, 0], tail: [2, 1, 0]}", "{q: [2, 0, 0]}"),
     "an Twin body takes {lead, tail}"),
):
    try:
        loads_product_spec(bad)
    except SpecError as err:
        assert want in str(err), (want, str(err))
    else:
        raise AssertionError("accepted: " + want)
from geocbf_spec.simulate import simulate
run = simulate(ctrl, t_final=0.1, dt=0.01, q0=q0, v0=v0)
from geocbf_spec.plots_product import plot_product_all
paths = plot_product_all([run], sys.argv[2], spec)
assert all(p.stat().st_size > 0 for p in paths)
print("OK", u.round(3).tolist())
"""


def test_a_fake_composite_body_registered_in_a_test_runs_load_build_step(tmp_path):
    (tmp_path / "twin_manifold.py").write_text(TWIN_MANIFOLD)
    (tmp_path / "twin_spec.py").write_text(TWIN_SPEC)
    (tmp_path / "twin.yaml").write_text(TWIN_YAML)
    (tmp_path / "driver.py").write_text(DRIVER)
    out = subprocess.run(
        [sys.executable, str(tmp_path / "driver.py"), str(tmp_path / "twin.yaml"),
         str(tmp_path / "plots")],
        cwd=ROOT,
        env={"PYTHONPATH": f"{ROOT}:{tmp_path}", "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg",
             "NUMBA_DISABLE_JIT": "0"},
        capture_output=True,
        text=True,
        timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("OK"), out.stdout


def test_a_body_whose_spec_module_registers_no_models_is_named(tmp_path):
    (tmp_path / "empty_spec.py").write_text("")
    script = textwrap.dedent(
        """
        from geocbf_spec.manifolds.product import ProductManifold
        from geocbf_spec.manifolds.r3 import R3
        from geocbf_spec.manifolds.registry import BodyEntry, register_body, RegistrationError

        class Solo(ProductManifold):
            name = "Solo"

        register_body(BodyEntry(name="Solo", cls=Solo, parts=(("p", "R3"),),
                      build=lambda b, i: Solo([("p", R3(1.0))]),
                      initial_parts=lambda i: ((), ()), frames=None, position="p",
                      spec_module="empty_spec"))
        try:
            import geocbf_spec.spec.product
        except RegistrationError as err:
            print(err)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        env={"PYTHONPATH": f"{ROOT}:{tmp_path}", "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "body 'Solo': its spec module 'empty_spec' registers no BodyModels" in out.stdout, (
        out.stdout + out.stderr
    )
