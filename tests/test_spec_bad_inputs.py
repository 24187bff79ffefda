"""Malformed specs: each must raise one SpecError with the exact key path and the right line."""

from __future__ import annotations

import os
from dataclasses import dataclass

import pytest

from geocbf_spec.errors import SpecError
from geocbf_spec.spec import load_spec, parse_spec_text

R3 = """\
name: base-r3
system:
  manifold: R3
  mass: 1.0
reference:
  kind: sines
  x: {offset: 1.0, terms: [{amplitude: 0.5, frequency: 1.0}]}
  y: 0.0
constraints:
  - name: ball
    center: [0, 0, 0]
    keep: inside
    radius: 3.0
    gamma: 2.0
    mu: 5.0
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {lower: [-10, -10, -10], upper: [10, 10, 10]}
initial:
  q: [0.5, 0, 0]
  v: [0, 0, 0]
simulation: {t_final: 5.0, dt: 0.001}
verification:
  samples: 100
  seed: 0
  position_bounds: {lower: [-3, -3, -3], upper: [3, 3, 3]}
"""

S2 = """\
name: base-s2
system:
  manifold: S2
  mass: 1.0
  length: 1.0
reference:
  kind: circle
  axis: [0, 0, -1]
  half_angle_deg: 45
  rate: -1.5
constraints:
  - name: inner
    center: [0, 0, -1]
    keep: outside
    half_angle_deg: 30
    gamma: 3.0
    mu: 10.0
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: null
initial:
  q: [1, 0, 0]
  v: [0, 3, 0]
simulation:
  t_final: 20.0
  dt: 0.001
  control_period: 0.01
verification: {samples: 100, seed: 0}
"""

SO3 = """\
name: base-so3
system:
  manifold: SO3
  inertia: [1.0, 1.2, 1.5]
reference:
  kind: spin
  attitude: {axis: [0, 0, 1], angle: 0.0}
  omega: [0, 0, 1]
constraints:
  - name: cone
    center: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    keep: inside
    half_angle_deg: 90
    gamma: 1.0
    mu: 1.0
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
initial:
  q: {axis: [0, 0, 1], angle_deg: 10}
  v: [0, 0, 0]
"""

BASES = {"R3": R3, "S2": S2, "SO3": SO3}


@dataclass(frozen=True)
class Case:
    id: str
    base: str  # "R3" | "S2" | "SO3" | "" (the text is given whole in `new`)
    old: str  # text to replace (must occur in the base); "" appends `new`
    new: str
    path: str
    line: str | int | None  # a marker (the first line containing it), a line number, or None

    def text(self) -> str:
        if not self.base:
            return self.new
        base = BASES[self.base]
        if not self.old:
            return base + self.new
        assert self.old in base, f"{self.id}: {self.old!r} not in the {self.base} base"
        return base.replace(self.old, self.new, 1)

    def expected_line(self, text: str) -> int | None:
        if self.line is None or isinstance(self.line, int):
            return self.line
        for i, row in enumerate(text.splitlines(), start=1):
            if self.line in row:
                return i
        raise AssertionError(f"{self.id}: marker {self.line!r} not in the text")


BOMB = "\n".join(
    ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    + ["name: *a8", ""]
)
MANY_ALIASES = "x: &x 1\nys: [" + ", ".join(["*x"] * 1500) + "]\n"

CASES = [
    # --- wrong types -------------------------------------------------------------------------
    Case("mass-string", "S2", "mass: 1.0", "mass: heavy", "system.mass", "mass: heavy"),
    Case("mass-quoted-number", "S2", "mass: 1.0", "mass: '1.0'", "system.mass", "mass:"),
    Case("mass-bool", "S2", "mass: 1.0", "mass: true", "system.mass", "mass: true"),
    Case("gamma-bool", "R3", "gamma: 2.0", "gamma: yes", "constraints[0].gamma", "gamma:"),
    Case("name-number", "S2", "name: inner", "name: 5", "constraints[0].name", "name: 5"),
    Case("system-scalar", "R3", "system:\n  manifold: R3\n  mass: 1.0", "system: 5", "system", 2),
    Case("vector-scalar", "R3", "v: [0, 0, 0]", "v: 3", "initial.v", "v: 3"),
    Case("vector-short", "S2", "axis: [0, 0, -1]", "axis: [0, -1]", "reference.axis", "axis:"),
    Case("vector-long", "R3", "q: [0.5, 0, 0]", "q: [0.5, 0, 0, 1]", "initial.q", "q: [0.5"),
    Case("vector-item-str", "R3", "q: [0.5, 0, 0]", "q: [0.5, a, 0]", "initial.q[1]", "q: [0.5"),
    Case("samples-float", "S2", "samples: 100", "samples: 2.5", "verification.samples", 30),
    Case("samples-zero", "S2", "samples: 100", "samples: 0", "verification.samples", 30),
    Case("seed-bool", "R3", "seed: 0", "seed: false", "verification.seed", "seed:"),
    Case(
        "project-str",
        "S2",
        "dt: 0.001",
        "dt: 0.001\n  project: maybe",
        "simulation.project",
        "project:",
    ),
    Case("keep-literal", "R3", "keep: inside", "keep: inward", "constraints[0].keep", "keep:"),
    Case(
        "controller-kind", "R3", "", "controller: {kind: lqr}\n", "controller.kind", "controller:"
    ),
    Case("fallback", "S2", "input_bounds: null", "fallback: panic", "qp.fallback", "fallback:"),
    Case(
        "term-missing-frequency",
        "R3",
        "frequency: 1.0",
        "phase: 1.0",
        "reference.x.terms[0].frequency",
        "x: {offset",
    ),
    Case("signal-str", "R3", "y: 0.0", "y: fast", "reference.y", "y: fast"),
    # --- NaN / inf ---------------------------------------------------------------------------
    Case("gamma-nan", "S2", "gamma: 3.0", "gamma: .nan", "constraints[0].gamma", "gamma:"),
    Case("lambda-inf", "S2", "lambda: 1000.0", "lambda: .inf", "qp.lambda", "lambda:"),
    Case(
        "center-nan",
        "R3",
        "center: [0, 0, 0]",
        "center: [0, .nan, 0]",
        "constraints[0].center[1]",
        "center:",
    ),
    Case("signal-nan", "R3", "y: 0.0", "y: -.inf", "reference.y", "y: -.inf"),
    Case(
        "deg-nan",
        "S2",
        "half_angle_deg: 30",
        "half_angle_deg: .nan",
        "constraints[0].half_angle_deg",
        "half_angle_deg: .nan",
    ),
    # --- unknown keys ------------------------------------------------------------------------
    Case("unknown-top", "S2", "", "colour: blue\n", "colour", "colour:"),
    Case(
        "unknown-system",
        "S2",
        "length: 1.0",
        "length: 1.0\n  inertia: [1, 2, 3]",
        "system.inertia",
        "inertia:",
    ),
    Case(
        "unknown-constraint", "S2", "mu: 10.0", "mu: 10.0\n    mue: 3", "constraints[0].mue", "mue:"
    ),
    Case("unknown-flow", "R3", "eta: 1.0}", "eta: 1.0, beta: 2}", "clf.beta", "clf:"),
    Case(
        "unknown-rotation-key",
        "SO3",
        "angle_deg: 10}",
        "angel_deg: 10}",
        "initial.q.angel_deg",
        "q: {axis",
    ),
    # --- missing required --------------------------------------------------------------------
    Case("missing-top", "S2", "clf: {alpha: 4.0, eps: 1.0, eta: 1.0}\n", "", "clf", 1),
    Case("missing-mass", "S2", "  mass: 1.0\n", "", "system.mass", "system:"),
    Case(
        "missing-center",
        "S2",
        "    center: [0, 0, -1]\n",
        "",
        "constraints[0].center",
        "- name: inner",
    ),
    Case(
        "missing-level", "S2", "    half_angle_deg: 30\n", "", "constraints[0].b", "- name: inner"
    ),
    Case("missing-manifold", "R3", "  manifold: R3\n", "", "system.manifold", "system:"),
    Case("missing-omega", "SO3", "  omega: [0, 0, 1]\n", "", "reference.omega", "reference:"),
    # --- positivity --------------------------------------------------------------------------
    Case("mass-negative", "S2", "mass: 1.0", "mass: -1", "system.mass", "mass:"),
    Case("length-zero", "S2", "length: 1.0", "length: 0", "system.length", "length:"),
    Case(
        "gravity-negative-s2",
        "S2",
        "length: 1.0",
        "length: 1.0\n  gravity: -9.81",
        "system.gravity",
        "gravity:",
    ),
    Case("gamma-negative", "R3", "gamma: 2.0", "gamma: -2.0", "constraints[0].gamma", "gamma:"),
    Case("mu-zero", "S2", "mu: 10.0", "mu: 0", "constraints[0].mu", "mu: 0"),
    Case("eta-negative", "R3", "eta: 1.0", "eta: -1.0", "clf.eta", "clf:"),
    Case("eps-negative", "R3", "eps: 1.0", "eps: -1.0", "clf.eps", "clf:"),
    Case("lambda-negative", "S2", "lambda: 1000.0", "lambda: -1", "qp.lambda", "lambda:"),
    Case("dt-negative", "S2", "dt: 0.001", "dt: -0.001", "simulation.dt", "dt:"),
    Case(
        "radius-negative", "R3", "radius: 3.0", "radius: -3.0", "constraints[0].radius", "radius:"
    ),
    # --- S2 points and tangency --------------------------------------------------------------
    Case(
        "s2-center-not-unit",
        "S2",
        "center: [0, 0, -1]",
        "center: [0, 0, -1.1]",
        "constraints[0].center",
        "center:",
    ),
    Case("s2-q-not-unit", "S2", "q: [1, 0, 0]", "q: [1, 0.001, 0]", "initial.q", "q: [1"),
    Case(
        "s2-point-not-unit",
        "S2",
        "kind: circle\n  axis: [0, 0, -1]\n  half_angle_deg: 45\n  rate: -1.5",
        "kind: constant\n  point: [0, 0, 2]",
        "reference.point",
        "point:",
    ),
    Case("s2-q-dot-v", "S2", "v: [0, 3, 0]", "v: [1, 3, 0]", "initial.v", "v: [1"),
    Case(
        "s2-center-rotation",
        "S2",
        "center: [0, 0, -1]",
        "center: {axis: [0, 0, 1], angle: 1}",
        "constraints[0].center",
        "center:",
    ),
    Case(
        "circle-axis-zero", "S2", "axis: [0, 0, -1]", "axis: [0, 0, 0]", "reference.axis", "axis:"
    ),
    # --- rotations ---------------------------------------------------------------------------
    Case(
        "not-orthogonal",
        "SO3",
        "q: {axis: [0, 0, 1], angle_deg: 10}",
        "q: [[1, 0, 0], [0, 1, 0], [0, 0, 2]]",
        "initial.q",
        "q: [[1",
    ),
    Case(
        "det-minus-one",
        "SO3",
        "center: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
        "center: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]",
        "constraints[0].center",
        "center:",
    ),
    Case(
        "rotation-digits",
        "SO3",
        "q: {axis: [0, 0, 1], angle_deg: 10}",
        "q: [[0.7071, -0.7071, 0], [0.7071, 0.7071, 0], [0, 0, 1]]",
        "initial.q",
        "q: [[",
    ),
    Case(
        "zero-quaternion",
        "SO3",
        "q: {axis: [0, 0, 1], angle_deg: 10}",
        "q: {quaternion: [0, 0, 0, 0]}",
        "initial.q.quaternion",
        "q: {quat",
    ),
    Case(
        "quaternion-short",
        "SO3",
        "q: {axis: [0, 0, 1], angle_deg: 10}",
        "q: {quaternion: [1, 0, 0]}",
        "initial.q.quaternion",
        "q: {quat",
    ),
    Case(
        "zero-axis",
        "SO3",
        "attitude: {axis: [0, 0, 1], angle: 0.0}",
        "attitude: {axis: [0, 0, 0], angle: 1.0}",
        "reference.attitude.axis",
        "attitude:",
    ),
    Case(
        "angle-twins",
        "SO3",
        "angle_deg: 10}",
        "angle_deg: 10, angle: 0.1}",
        "initial.q.angle_deg",
        "q: {axis",
    ),
    Case(
        "rotation-as-vector",
        "SO3",
        "center: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
        "center: [0, 0, 1]",
        "constraints[0].center",
        "center:",
    ),
    Case(
        "rotation-scalar",
        "SO3",
        "attitude: {axis: [0, 0, 1], angle: 0.0}",
        "attitude: 1",
        "reference.attitude",
        "attitude:",
    ),
    # --- SPD matrices ------------------------------------------------------------------------
    Case(
        "inertia-indefinite",
        "SO3",
        "inertia: [1.0, 1.2, 1.5]",
        "inertia: [[1, 0, 0], [0, -1, 0], [0, 0, 1]]",
        "system.inertia",
        "inertia:",
    ),
    Case(
        "inertia-asymmetric",
        "SO3",
        "inertia: [1.0, 1.2, 1.5]",
        "inertia: [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]",
        "system.inertia",
        "inertia:",
    ),
    Case(
        "inertia-diag-negative",
        "SO3",
        "inertia: [1.0, 1.2, 1.5]",
        "inertia: [1, -2, 3]",
        "system.inertia[1]",
        "inertia:",
    ),
    Case("H-indefinite", "S2", "H: identity", "H: [[1, 2, 0], [2, 1, 0], [0, 0, 1]]", "qp.H", "H:"),
    Case("H-negative-scalar", "S2", "H: identity", "H: -2", "qp.H", "H:"),
    Case("H-diag-zero", "S2", "H: identity", "H: [1, 0, 1]", "qp.H[1]", "H:"),
    Case("H-name", "S2", "H: identity", "H: eye", "qp.H", "H:"),
    # --- levels ------------------------------------------------------------------------------
    Case(
        "half-angle-twins",
        "S2",
        "half_angle_deg: 30",
        "half_angle_deg: 30\n    half_angle: 0.5",
        "constraints[0].half_angle_deg",
        "half_angle_deg: 30",
    ),
    Case(
        "two-levels",
        "S2",
        "half_angle_deg: 30",
        "half_angle_deg: 30\n    b: 0.5",
        "constraints[0].half_angle_deg",
        "half_angle_deg: 30",
    ),
    Case(
        "radius-on-s2",
        "S2",
        "half_angle_deg: 30",
        "radius: 0.5",
        "constraints[0].radius",
        "radius:",
    ),
    Case(
        "half-angle-on-r3",
        "R3",
        "radius: 3.0",
        "half_angle_deg: 30",
        "constraints[0].half_angle_deg",
        "half_angle_deg:",
    ),
    Case("b-ge-2-s2", "S2", "half_angle_deg: 30", "b: 2.0", "constraints[0].b", "b: 2.0"),
    Case(
        "b-ge-2-so3",
        "SO3",
        "half_angle_deg: 90",
        "half_angle_deg: 180",
        "constraints[0].half_angle_deg",
        "half_angle_deg:",
    ),
    Case("b-le-0", "R3", "radius: 3.0", "b: -0.5", "constraints[0].b", "b: -0.5"),
    Case(
        "half-angle-zero",
        "S2",
        "half_angle_deg: 30",
        "half_angle_deg: 0",
        "constraints[0].half_angle_deg",
        "half_angle_deg: 0",
    ),
    # --- references --------------------------------------------------------------------------
    Case("kind-other-manifold", "S2", "kind: circle", "kind: zyx", "reference.kind", "kind: zyx"),
    Case(
        "kind-r3-circle",
        "R3",
        "kind: sines\n  x: {offset: 1.0, terms: [{amplitude: 0.5, frequency: 1.0}]}\n  y: 0.0",
        "kind: circle\n  axis: [0, 0, 1]\n  half_angle: 1",
        "reference.kind",
        "kind: circle",
    ),
    Case("kind-unknown", "S2", "kind: circle", "kind: ellipse", "reference.kind", "kind:"),
    Case("kind-missing", "S2", "  kind: circle\n", "", "reference.kind", "reference:"),
    Case(
        "rate-twins",
        "S2",
        "rate: -1.5",
        "rate: -1.5\n  rate_deg: 90",
        "reference.rate_deg",
        "rate_deg:",
    ),
    Case(
        "constant-point-on-so3",
        "SO3",
        "kind: spin\n  attitude: {axis: [0, 0, 1], angle: 0.0}\n  omega: [0, 0, 1]",
        "kind: constant\n  point: [1, 0, 0]",
        "reference.point",
        "point:",
    ),
    Case(
        "constant-missing-attitude",
        "SO3",
        "kind: spin\n  attitude: {axis: [0, 0, 1], angle: 0.0}\n  omega: [0, 0, 1]",
        "kind: constant",
        "reference.attitude",
        "reference:",
    ),
    Case("manifold-unknown", "S2", "manifold: S2", "manifold: S3", "system.manifold", "manifold:"),
    # --- CLF positivity ----------------------------------------------------------------------
    Case(
        "c1-r3",
        "R3",
        "clf: {alpha: 4.0, eps: 1.0, eta: 1.0}",
        "clf: {alpha: 0.5, eps: 1.0, eta: 1.0}",
        "clf",
        "clf:",
    ),
    Case("c1-so3", "SO3", "inertia: [1.0, 1.2, 1.5]", "inertia: [0.1, 1.2, 1.5]", "clf", "clf:"),
    Case(
        "c1-s2-boundary",
        "S2",
        "clf: {alpha: 4.0, eps: 1.0, eta: 1.0}",
        "clf: {alpha: 4.0, eps: 2.0, eta: 1.0}",
        "clf",
        "clf:",
    ),
    # --- bounds and simulation ---------------------------------------------------------------
    Case(
        "input-lower-ge-upper",
        "R3",
        "upper: [10, 10, 10]",
        "upper: [10, -10, 10]",
        "qp.input_bounds.upper",
        "input_bounds:",
    ),
    Case(
        "input-max-abs-and-lower",
        "R3",
        "input_bounds: {lower",
        "input_bounds: {max_abs: 3, lower",
        "qp.input_bounds.max_abs",
        "input_bounds:",
    ),
    Case(
        "input-max-abs-negative",
        "S2",
        "input_bounds: null",
        "input_bounds: {max_abs: -1}",
        "qp.input_bounds.max_abs",
        "input_bounds:",
    ),
    Case(
        "position-lower-eq-upper",
        "R3",
        "upper: [3, 3, 3]",
        "upper: [3, -3, 3]",
        "verification.position_bounds.upper",
        "position_bounds:",
    ),
    Case(
        "position-bounds-on-s2",
        "S2",
        "seed: 0}",
        "seed: 0, position_bounds: {lower: [0, 0, 0], upper: [1, 1, 1]}}",
        "verification.position_bounds",
        "verification:",
    ),
    Case(
        "control-period-lt-dt",
        "S2",
        "control_period: 0.01",
        "control_period: 0.0001",
        "simulation.control_period",
        "control_period:",
    ),
    Case("dt-gt-t-final", "R3", "dt: 0.001", "dt: 10.0", "simulation.dt", "simulation:"),
    Case(
        "duplicate-constraint-name",
        "R3",
        "clf:",
        "  - {name: ball, center: [1, 1, 1], keep: outside, b: 0.1, gamma: 1, mu: 1}\nclf:",
        "constraints[1].name",
        "- {name: ball",
    ),
    # --- YAML level --------------------------------------------------------------------------
    Case("duplicate-key", "S2", "mass: 1.0", "mass: 1.0\n  mass: 2.0", "system.mass", "mass: 2.0"),
    Case("duplicate-key-top", "R3", "", "name: again\n", "name", "name: again"),
    Case("empty-file", "", "", "", "", None),
    Case("only-comments", "", "", "# nothing here\n\n", "", None),
    Case("top-level-list", "", "", "- name: a\n- name: b\n", "", 1),
    Case("top-level-scalar", "", "", "\n\njust text\n", "", 3),
    Case("yaml-syntax", "S2", "mass: 1.0", "mass: [1.0", "", "length: 1.0"),  # the parser's mark
    Case("yaml-bad-indent", "R3", "  mass: 1.0", "    mass: 1.0\n  x", "", None),
    Case("yaml-two-documents", "R3", "", "---\nname: second\n", "", "---"),
    Case("yaml-python-tag", "", "", "name: !!python/object/apply:os.system ['true']\n", "", 1),
    Case("alias-bomb", "", "", BOMB, "", "a6:"),
    Case("too-many-aliases", "", "", MANY_ALIASES, "", None),
    Case("recursive-alias", "", "", "a: &a [1, *a]\n", "", 1),
    Case("nul-in-text", "", "", "name: a\x00b\n", "", 1),
    Case("control-character", "R3", "name: base-r3", "name: base\x07r3", "", 1),
    Case("key-not-text-int", "R3", "", "1: one\n", "1", "1: one"),
    Case("key-not-text-null", "S2", "mass: 1.0", "mass: 1.0\n  null: 2", "system.null", "null:"),
    Case("key-is-a-list", "R3", "", "? [a, b]\n: 1\n", "", "? [a"),
    # --- magnitudes and ranges ---------------------------------------------------------------
    Case("mass-huge", "R3", "mass: 1.0", "mass: 1.0e+300", "system.mass", "mass:"),
    Case("mass-tiny", "R3", "mass: 1.0", "mass: 1.0e-300", "system.mass", "mass:"),
    Case("H-huge", "S2", "H: identity", "H: 1.0e+308", "qp.H", "H:"),
    Case("q-huge", "R3", "q: [0.5, 0, 0]", "q: [1.0e+200, 0, 0]", "initial.q[0]", "q: [1.0e"),
    Case(
        "frequency-huge",
        "R3",
        "frequency: 1.0",
        "frequency: 1.0e+300",
        "reference.x.terms[0].frequency",
        "x: {offset",
    ),
    Case("angle-huge", "SO3", "angle_deg: 10}", "angle_deg: 1.0e+306}", "initial.q.angle_deg", 18),
    Case("radius-huge", "R3", "radius: 3.0", "radius: 1.0e+7", "constraints[0].radius", "radius:"),
    Case(
        "circle-half-angle-400",
        "S2",
        "half_angle_deg: 45",
        "half_angle_deg: 400",
        "reference.half_angle_deg",
        "half_angle_deg: 400",
    ),
    Case(
        "circle-half-angle-negative",
        "S2",
        "half_angle_deg: 45",
        "half_angle: -0.5",
        "reference.half_angle",
        "half_angle: -0.5",
    ),
    Case(
        "s2-half-angle-over-pi",
        "S2",
        "half_angle_deg: 30",
        "half_angle_deg: 200",
        "constraints[0].half_angle_deg",
        "half_angle_deg: 200",
    ),
    Case("samples-huge", "S2", "samples: 100", "samples: 1" + "0" * 30, "verification.samples", 30),
    Case("too-many-steps", "R3", "dt: 0.001", "dt: 1.0e-9", "simulation.dt", "simulation:"),
    # found by the fuzzer: an unhashable manifold crashed the reference-kind pre-check
    Case("manifold-list", "R3", "manifold: R3", "manifold: [R3]", "system.manifold", "manifold:"),
    Case("manifold-mapping", "S2", "manifold: S2", "manifold: {S2: 1}", "system.manifold", 3),
    # found by the fuzzer: integers beyond the float range / Python's 4300-digit str limit
    Case("int-5000-digits", "R3", "mass: 1.0", "mass: " + "1" * 5000, "system.mass", "mass:"),
    Case(
        "hex-5000-digits",
        "R3",
        "q: [0.5, 0, 0]",
        "q: [0.5, 0, 0x" + "f" * 5000 + "]",
        "initial.q[2]",
        "q: [0.5",
    ),
    Case(
        "deg-400-digits",
        "S2",
        "half_angle_deg: 45",
        "half_angle_deg: 1" + "0" * 400,
        "reference.half_angle_deg",
        "half_angle_deg: 1",
    ),
]


def test_table_is_large_and_ids_unique() -> None:
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))
    assert len(CASES) >= 40


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_bad_spec(case: Case) -> None:
    text = case.text()
    with pytest.raises(SpecError) as info:
        parse_spec_text(text, source="bad.yaml")
    err = info.value
    assert err.path == case.path, str(err)
    assert err.file == "bad.yaml"
    if case.id == "yaml-bad-indent":  # the line comes from the YAML parser's mark
        assert err.line is not None, str(err)
    else:
        assert err.line == case.expected_line(text), str(err)
    assert err.errors and err.errors[0]["path"] == case.path
    # one line per problem: FILE:LINE: PATH: message
    where = f"bad.yaml:{err.line}" if err.line is not None else "bad.yaml"
    head = f"{where}: {case.path}: " if case.path else f"{where}: "
    assert str(err).startswith(head) or str(err).startswith("bad.yaml: "), str(err)
    assert any(line.lstrip().startswith(head) for line in str(err).splitlines()), str(err)


def test_messages_name_cause_and_fix() -> None:
    def msg(case_id: str) -> str:
        case = next(c for c in CASES if c.id == case_id)
        with pytest.raises(SpecError) as info:
            parse_spec_text(case.text(), source="bad.yaml")
        return str(info.value)

    assert "allowed keys: manifold, mass, length, gravity" in msg("unknown-system")
    assert "did you mean 'mu'" in msg("unknown-constraint")
    assert "norm 1.1" in msg("s2-center-not-unit")
    assert "never renormalised" in msg("s2-center-not-unit")
    m = msg("c1-r3")
    assert "alpha = 0.5" in m and "eps = 1" in m and "c1 = " in m and "= 1" in m
    assert "allowed kinds on S2: constant, spherical, circle" in msg("kind-other-manifold")
    m = msg("half-angle-twins")
    assert "'half_angle'" in m and "'half_angle_deg'" in m
    m = msg("duplicate-key")
    assert "line 4" in m and "line 5" in m
    assert "got 'heavy'" in msg("mass-string")
    assert "true/false is not a number" in msg("mass-bool")
    assert "remove the quotes" in msg("mass-quoted-number")
    assert "missing required key 'mass'" in msg("missing-mass")
    assert "empty" in msg("b-ge-2-s2") or "vacuous" in msg("b-ge-2-s2")
    assert "alias" in msg("alias-bomb")
    assert "binary" in msg("nul-in-text")
    assert "v - (q.v) q" in msg("s2-q-dot-v")


def test_several_problems_in_one_error() -> None:
    text = S2.replace("mass: 1.0", "mass: -1").replace("lambda: 1000.0", "lambda: zero")
    with pytest.raises(SpecError) as info:
        parse_spec_text(text, source="two.yaml")
    err = info.value
    assert [e["path"] for e in err.errors] == ["system.mass", "qp.lambda"]
    assert [e["line"] for e in err.errors] == [4, 21]
    assert err.path == "system.mass" and err.line == 4
    lines = str(err).splitlines()
    assert lines[0] == "two.yaml: 2 problems in the spec:"
    assert lines[1].strip().startswith("two.yaml:4: system.mass: expected a number > 0")
    assert lines[2].strip().startswith("two.yaml:21: qp.lambda: expected a number")


# --- file-level problems -----------------------------------------------------------------------


def test_missing_file(tmp_path) -> None:
    p = tmp_path / "nope.yaml"
    with pytest.raises(SpecError) as info:
        load_spec(p)
    assert info.value.path == ""
    assert info.value.file == os.fspath(p)
    assert "does not exist" in str(info.value)


def test_directory(tmp_path) -> None:
    with pytest.raises(SpecError, match="directory"):
        load_spec(tmp_path)


def test_binary_file(tmp_path) -> None:
    p = tmp_path / "spec.yaml"
    p.write_bytes(b"name: x\n\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    with pytest.raises(SpecError) as info:
        load_spec(p)
    assert "binary" in str(info.value)
    assert info.value.path == "" and info.value.line == 4


def test_not_utf8(tmp_path) -> None:
    p = tmp_path / "spec.yaml"
    p.write_bytes(S2.encode("utf-8").replace(b"base-s2", b"base-\xe9s2"))
    with pytest.raises(SpecError) as info:
        load_spec(p)
    assert "UTF-8" in str(info.value) and info.value.line == 1


def test_too_large(tmp_path) -> None:
    p = tmp_path / "spec.yaml"
    p.write_text(S2 + "#" + "x" * (3 * 1024 * 1024) + "\n")
    with pytest.raises(SpecError, match="too large"):
        load_spec(p)


def test_empty_file(tmp_path) -> None:
    p = tmp_path / "spec.yaml"
    p.write_text("")
    with pytest.raises(SpecError, match="empty") as info:
        load_spec(p)
    assert info.value.file == os.fspath(p)


def test_file_problem_has_file_and_line(tmp_path) -> None:
    p = tmp_path / "spec.yaml"
    p.write_text(S2.replace("gamma: 3.0", "gamma: -3.0"))
    with pytest.raises(SpecError) as info:
        load_spec(p)
    err = info.value
    assert (err.path, err.line, err.file) == ("constraints[0].gamma", 16, os.fspath(p))
    assert str(err).startswith(f"{p}:16: constraints[0].gamma: expected a number > 0, got -3.0")


def test_utf16_file(tmp_path) -> None:
    p = tmp_path / "spec.yaml"
    p.write_bytes(S2.encode("utf-16"))
    with pytest.raises(SpecError, match="UTF-16") as info:
        load_spec(p)
    assert info.value.path == "" and info.value.line == 1
