"""Descriptions, units and examples of every spec field: one table, applied to the models.

:data:`FIELD_DOCS` maps ``(model class name, field name)`` (the Python name, e.g. ``lambda_``,
not the YAML alias) to a :class:`FieldDoc`. :func:`apply_field_docs` (called at the end of
``models.py``) copies each entry onto the pydantic ``FieldInfo`` (``description``, and
``json_schema_extra`` ``{"units": ..., "examples": [...]}``) and rebuilds the models, so the JSON
Schema of ``geocbf schema`` carries the same text as the generated spec reference
(:func:`spec_reference_markdown`, rendered into ``docs/reference/spec.md`` by ``docs/hooks.py``).

Adding a model or a field (a new constraint shape, say): add one entry per field below.
``tests/test_docs.py`` fails until every field has one, and prints ready-to-fill entries for the
missing ones (:func:`missing_field_docs` lists them); it also fails on entries that name no
field (:func:`unknown_field_docs`).

Units: geocbf works in any consistent unit system; the units below are SI. ``u`` is a force (N)
on R3 and S2 and a body torque (N m) on SO3. ``-`` marks a field with no physical unit (text, a
choice, a count or a flag); ``1`` a dimensionless number.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "FIELD_DOCS",
    "FieldDoc",
    "apply_field_docs",
    "awaited_field_docs",
    "missing_field_docs",
    "model_classes",
    "spec_reference_markdown",
    "unknown_field_docs",
]


@dataclass(frozen=True)
class FieldDoc:
    """What a field means, its units and one valid example value (as written in YAML)."""

    description: str
    units: str
    example: Any


def _d(description: str, units: str, example: Any) -> FieldDoc:
    return FieldDoc(description, units, example)


_BOX = "units of the boxed quantity"
_ROT_EXAMPLE = {"axis": [0.0, 0.0, 1.0], "angle_deg": 90.0}
_SIGNAL_UNITS = "units of the coordinate (m or rad)"

FIELD_DOCS: dict[tuple[str, str], FieldDoc] = {
    # ---------------------------------------------------------------- rotations
    ("AxisAngle", "axis"): _d(
        "Rotation axis; any nonzero 3-vector, normalised on load.", "1", [0.0, 0.0, 1.0]
    ),
    ("AxisAngle", "angle"): _d(
        "Rotation angle about `axis`, right-hand rule (or `angle_deg` in degrees).",
        "rad",
        1.5707963267948966,
    ),
    ("QuaternionRotation", "quaternion"): _d(
        "Unit quaternion `[w, x, y, z]`, scalar first; any nonzero 4-vector, normalised on load.",
        "1",
        [0.7071067811865476, 0.0, 0.0, 0.7071067811865476],
    ),
    # ---------------------------------------------------------------- systems
    ("R3System", "manifold"): _d(
        "`R3`: a point mass in space, `m qddot = u + m g_vec`; `u` is a force (N).", "-", "R3"
    ),
    ("R3System", "mass"): _d("Mass m of the point.", "kg", 1.0),
    ("R3System", "gravity"): _d(
        "Gravity acceleration vector `g_vec` in the world frame (default 0: no gravity).",
        "m/s^2",
        [0.0, 0.0, -9.81],
    ),
    ("S2System", "manifold"): _d(
        "`S2`: a spherical pendulum, the unit vector q from the pivot to the bob; `u` is the "
        "force (N) on the bob, only its part tangent to the sphere acts.",
        "-",
        "S2",
    ),
    ("S2System", "mass"): _d("Mass m of the bob.", "kg", 1.0),
    ("S2System", "length"): _d("Length l of the pendulum (pivot to bob).", "m", 1.0),
    ("S2System", "gravity"): _d(
        "Gravity acceleration g, acting along `-e3` (default 9.81; 0 for none).", "m/s^2", 9.81
    ),
    ("SO3System", "manifold"): _d(
        "`SO3`: a rigid body (attitude R, body rate W), `J Wdot = J W x W + u + tau_g(R)`; "
        "`u` is a body-frame torque (N m).",
        "-",
        "SO3",
    ),
    ("SO3System", "inertia"): _d(
        "Inertia matrix J in the body frame: a positive diagonal `[J1, J2, J3]` or a symmetric "
        "positive definite 3x3 matrix.",
        "kg m^2",
        [0.0820, 0.0845, 0.1377],
    ),
    ("SO3System", "gravity_torque"): _d(
        "`mgrho`: m g times the centre of mass in the body frame; the gravity torque is "
        "`tau_g = (R^T e3) x mgrho` (default 0: a free rigid body).",
        "N m",
        [0.0, 0.0, -1.0],
    ),
    # ---------------------------------------------------------------- signals
    ("Term", "amplitude"): _d("Amplitude A of `A sin(w t + p)`.", _SIGNAL_UNITS, 0.5),
    ("Term", "frequency"): _d("Angular frequency w of `A sin(w t + p)`.", "rad/s", 0.5),
    ("Term", "phase"): _d("Phase p of `A sin(w t + p)` (default 0).", "rad", 1.5707963267948966),
    ("Signal", "offset"): _d("Constant part of the signal (default 0).", _SIGNAL_UNITS, 0.2),
    ("Signal", "rate"): _d(
        "Linear rate: the signal grows by `rate * t` (default 0).", f"{_SIGNAL_UNITS} per s", 0.1
    ),
    ("Signal", "terms"): _d(
        "Sine terms `A sin(w t + p)` added to `offset + rate t` (default none).",
        "-",
        [{"amplitude": 3.5, "frequency": 0.5, "phase": 1.5707963267948966}],
    ),
    # ---------------------------------------------------------------- references
    ("ConstantReference", "kind"): _d(
        "`constant`: a fixed goal, `point` on R3 and S2 or `attitude` on SO3.", "-", "constant"
    ),
    ("ConstantReference", "point"): _d(
        "The goal point: any point on R3 (m), a unit vector on S2. Not for SO3.",
        "m (R3), 1 (S2)",
        [0.0, 0.0, -1.0],
    ),
    ("ConstantReference", "attitude"): _d(
        "The goal attitude R_d (SO3 only): a rotation matrix, axis-angle or quaternion.",
        "-",
        _ROT_EXAMPLE,
    ),
    ("SinesReference", "kind"): _d(
        "`sines` (R3): each coordinate of `q_d(t)` is a signal `offset + rate t + sum A sin(w t + "
        "p)`.",
        "-",
        "sines",
    ),
    ("SinesReference", "x"): _d("x coordinate of q_d(t): a signal or a number.", "m", 0.0),
    ("SinesReference", "y"): _d(
        "y coordinate of q_d(t): a signal or a number.",
        "m",
        {"terms": [{"amplitude": 0.5, "frequency": 0.5}]},
    ),
    ("SinesReference", "z"): _d("z coordinate of q_d(t): a signal or a number.", "m", 0.2),
    ("SphericalReference", "kind"): _d(
        "`spherical` (S2): `q_d = R0 (sin th cos ph, sin th sin ph, cos th)` with signals th, ph.",
        "-",
        "spherical",
    ),
    ("SphericalReference", "theta"): _d(
        "Polar angle th(t) from the frame's +z axis: a signal or a number.", "rad", 2.0
    ),
    ("SphericalReference", "phi"): _d(
        "Azimuth ph(t) about the frame's +z axis: a signal or a number.",
        "rad",
        {"rate": 1.0},
    ),
    ("SphericalReference", "frame"): _d(
        "The rotation R0 that carries the spherical coordinates (default identity).",
        "-",
        _ROT_EXAMPLE,
    ),
    ("CircleReference", "kind"): _d(
        "`circle` (S2): q_d runs round a circle at `half_angle` from `axis`, at a constant `rate`.",
        "-",
        "circle",
    ),
    ("CircleReference", "axis"): _d(
        "Axis of the circle; any nonzero 3-vector, normalised on load.", "1", [0.0, 0.0, -1.0]
    ),
    ("CircleReference", "half_angle"): _d(
        "Angle between the axis and q_d (or `half_angle_deg`).", "rad", 0.7853981633974483
    ),
    ("CircleReference", "rate"): _d(
        "Angular rate of q_d about the axis, right-hand rule (or `rate_deg` in deg/s; default 0).",
        "rad/s",
        -1.5,
    ),
    ("CircleReference", "phase"): _d(
        "Azimuth of q_d at t = 0 (or `phase_deg`; default 0).", "rad", 0.0
    ),
    ("ZYXReference", "kind"): _d(
        "`zyx` (SO3): `R_d = R0 Rz(yaw) Ry(pitch) Rx(roll)` with angle signals.", "-", "zyx"
    ),
    ("ZYXReference", "yaw"): _d("Yaw angle signal (about z), or a number.", "rad", 0.5),
    ("ZYXReference", "pitch"): _d(
        "Pitch angle signal (about the new y), or a number.",
        "rad",
        {"terms": [{"amplitude": 0.3, "frequency": 0.5}]},
    ),
    ("ZYXReference", "roll"): _d("Roll angle signal (about the new x), or a number.", "rad", 0.0),
    ("ZYXReference", "frame"): _d(
        "The rotation R0 in front of the Euler angles (default identity).", "-", _ROT_EXAMPLE
    ),
    ("SpinReference", "kind"): _d(
        "`spin` (SO3): a constant body-rate spin, `R_d = R0 exp(t hat(omega))`.", "-", "spin"
    ),
    ("SpinReference", "attitude"): _d(
        "R0, the attitude at t = 0 (default identity).", "-", _ROT_EXAMPLE
    ),
    ("SpinReference", "omega"): _d(
        "Constant body angular velocity of R_d.", "rad/s", [0.0, 0.0, 0.5]
    ),
    # ---------------------------------------------------------------- constraints
    ("Constraint", "name"): _d(
        "Name shown in tables, plots and reports (default `c<index>`; at most 200 characters).",
        "-",
        "inner_sphere",
    ),
    ("Constraint", "center"): _d(
        "Centre q_i of the region: a point on R3 (m), a unit vector on S2, a rotation on SO3.",
        "m (R3), 1 (S2), - (SO3)",
        [0.0, 0.0, -1.0],
    ),
    ("Constraint", "keep"): _d(
        "`inside` keeps `Psi(q, center) <= b` (delta_i = 0, s_i = +1); `outside` keeps "
        "`Psi >= b` (delta_i = 1, s_i = -1).",
        "-",
        "outside",
    ),
    ("Constraint", "b"): _d(
        "The level b of `Psi(q, center)`; give exactly one of `b`, `radius`, `half_angle`. R3: "
        "`b = r^2/2`; S2 and SO3: `b = 1 - cos(half_angle)`.",
        "m^2 (R3), 1 (S2, SO3)",
        0.5,
    ),
    ("Constraint", "radius"): _d(
        "R3 only: the ball's radius r, instead of `b` (sets `b = r^2/2`).", "m", 1.0
    ),
    ("Constraint", "half_angle"): _d(
        "S2 and SO3: the cone (or rotation) half-angle theta instead of `b` (sets "
        "`b = 1 - cos theta`; or `half_angle_deg`).",
        "rad",
        0.5235987755982988,
    ),
    ("Constraint", "gamma"): _d(
        "Gain gamma_i of the extended constraint `h_i = gamma_i g_i + dg_i/dt`.", "1/s", 2.0
    ),
    ("Constraint", "mu"): _d(
        "Gain mu_i of the hard CBF row `dh_i/dt + mu_i h_i^3 >= 0`.",
        "s/[g]^2: s (S2, SO3), s/m^4 (R3 ball)",
        10.0,
    ),
    # ---------------------------------------------------------------- clf
    ("CLF", "alpha"): _d(
        "Weight of the configuration error Psi in V; the positivity constant c1 needs "
        "`alpha > eps^2 / lambda_min(M)`.",
        "N/m (R3), 1/s^2 (S2), N m (SO3)",
        4.0,
    ),
    ("CLF", "eps"): _d(
        "Weight of the cross term `eps <e_q, e_v>` in V (0 allowed).",
        "kg/s (R3), 1/s (S2), kg m^2/s (SO3)",
        1.0,
    ),
    ("CLF", "eta"): _d("Decay rate in the CLF row `dV/dt + eta V <= delta`.", "1/s", 1.0),
    # ---------------------------------------------------------------- qp
    ("Box", "lower"): _d(
        "Lower corner, componentwise below `upper`.",
        "units of the boxed quantity",
        [-4.0, -4.0, -1.0],
    ),
    ("Box", "upper"): _d("Upper corner, componentwise above `lower`.", _BOX, [4.0, 4.0, 1.0]),
    ("InputBounds", "lower"): _d(
        "Lower bound of each component of the total input u = u_ff + v.",
        "N (R3, S2), N m (SO3)",
        [-20.0, -20.0, -20.0],
    ),
    ("InputBounds", "upper"): _d(
        "Upper bound of each component of u, above `lower`.",
        "N (R3, S2), N m (SO3)",
        [20.0, 20.0, 20.0],
    ),
    ("InputBounds", "max_abs"): _d(
        "Symmetric bound `|u_k| <= max_abs` on every component, instead of `lower`/`upper`.",
        "N (R3, S2), N m (SO3)",
        20.0,
    ),
    ("QP", "H"): _d(
        "Cost matrix of `1/2 v^T H v`: `identity`, a positive number, a positive diagonal or an "
        "SPD 3x3 matrix.",
        "1/[u]^2 (relative weight)",
        "identity",
    ),
    ("QP", "lambda_"): _d(
        "Weight of the CLF relaxation in `1/2 lambda delta^2` (YAML key `lambda`); larger "
        "tracks closer (error ~ lambda^-1/2).",
        "relative weight",
        1000.0,
    ),
    ("QP", "input_bounds"): _d(
        "Box on the total input u, or null for none: `{max_abs: m}` or `{lower: [..], upper: "
        "[..]}`.",
        "N (R3, S2), N m (SO3)",
        {"max_abs": 20.0},
    ),
    ("QP", "fallback"): _d(
        "What to apply when the QP is infeasible: `zero` (v = 0, so u = u_ff, as in the paper) "
        "or `least_violation` (the input in the box that minimises the largest CBF-row "
        "violation).",
        "-",
        "zero",
    ),
    ("QP", "backend"): _d(
        "QP solver: `daqp` (exact active set, fast; default) or `cvxpy` (Clarabel; reference).",
        "-",
        "daqp",
    ),
    # ---------------------------------------------------------------- controller
    ("Controller", "kind"): _d(
        "Control law: `geometric_pd`, `clf_min_norm`, `clf_qp`, `clf_cbf_qp` (the paper; "
        "default) or `safety_filter` (PD through the CBF rows).",
        "-",
        "clf_cbf_qp",
    ),
    ("Controller", "kp"): _d(
        "Proportional gain of geometric PD (also the safety filter's nominal law).",
        "N/m (R3), 1/s^2 (S2), N m (SO3)",
        4.0,
    ),
    ("Controller", "kd"): _d("Derivative gain of geometric PD.", "1/s", 3.0),
    # ---------------------------------------------------------------- initial
    ("Initial", "q"): _d(
        "Initial configuration: a point (R3, m), a unit vector (S2) or a rotation (SO3).",
        "m (R3), 1 (S2), - (SO3)",
        [-0.7071067811865476, 0.0, -0.7071067811865476],
    ),
    ("Initial", "v"): _d(
        "Initial velocity: qdot on R3 (m/s) and S2 (tangent, q.v = 0; rad/s), the body rate W "
        "on SO3 (rad/s). Default 0.",
        "m/s (R3), rad/s (S2, SO3)",
        [0.0, 3.0, 0.0],
    ),
    # ---------------------------------------------------------------- simulation
    ("Simulation", "t_final"): _d("Simulated time span, from t = 0.", "s", 20.0),
    ("Simulation", "dt"): _d("Fixed integration step (at most `t_final`).", "s", 0.001),
    ("Simulation", "control_period"): _d(
        "Zero-order-hold period of the controller (at least `dt`), or null: the controller is "
        "evaluated at every integrator stage.",
        "s",
        0.01,
    ),
    ("Simulation", "project"): _d(
        "Re-project the state onto the manifold after every step (default false: the drift is "
        "measured and reported instead).",
        "-",
        False,
    ),
    ("Simulation", "integrator"): _d(
        "`rk4` (classical RK4; on SO3 on R's nine entries) or `rkmk4` (SO3: the Lie-group "
        "Runge-Kutta-Munthe-Kaas method, R stays on SO(3); elsewhere the same as rk4).",
        "-",
        "rk4",
    ),
    ("Simulation", "jump_threshold"): _d(
        "Input jump threshold of the simulate summary: `input_jumps` counts the recorded steps "
        "where some input component changes by more than this. Null (default): a tenth of the "
        "input box's widest component, else of the run's widest input range.",
        "input units (N on R3 and S2, N m on SO3)",
        8.0,
    ),
    # ---------------------------------------------------------------- verification
    ("Verification", "samples"): _d(
        "Number of low-discrepancy states drawn by `geocbf verify` (at most 1e9).", "-", 20000
    ),
    ("Verification", "seed"): _d("Seed of the sample sequence (>= 0, below 2^63).", "-", 0),
    ("Verification", "velocity_bound"): _d(
        "Sampled states have `|v| <= velocity_bound` (`|W|` on SO3).",
        "m/s (R3), rad/s (S2, SO3)",
        3.0,
    ),
    ("Verification", "input_bound"): _d(
        "Per-component bound on u that `verify` assumes when `qp.input_bounds` is null.",
        "N (R3, S2), N m (SO3)",
        50.0,
    ),
    ("Verification", "position_bounds"): _d(
        "R3 only: the box of positions to sample when no keep-inside ball bounds the safe set.",
        "m",
        {"lower": [-4.0, -4.0, -1.0], "upper": [4.0, 4.0, 1.0]},
    ),
    ("Verification", "certify_cells"): _d(
        "Cell budget of `geocbf verify --certify` for this spec (`--cells` overrides it; null: "
        "200000). PASS needs every cell of K decided within it.",
        "cells",
        1500000,
    ),
    # ---------------------------------------------------------------- top level
    ("Spec", "name"): _d(
        "Name of the spec, shown in outputs (free text, at most 200 characters).",
        "-",
        "s2-cone-band",
    ),
    ("Spec", "system"): _d(
        "The mechanical system; `manifold` (R3, S2, SO3) selects the model.",
        "-",
        {"manifold": "S2", "mass": 1.0, "length": 1.0, "gravity": 9.81},
    ),
    ("Spec", "reference"): _d(
        "The reference q_d(t) to track; `kind` selects the family (allowed kinds depend on "
        "the manifold).",
        "-",
        {"kind": "circle", "axis": [0.0, 0.0, -1.0], "half_angle_deg": 45.0, "rate": -1.5},
    ),
    ("Spec", "constraints"): _d(
        "The safety constraints g_i >= 0, each enforced by a hard CBF row (default none).",
        "-",
        [
            {
                "name": "outer_cone",
                "center": [0.0, 0.0, -1.0],
                "keep": "inside",
                "half_angle_deg": 60.0,
                "gamma": 3.0,
                "mu": 10.0,
            }
        ],
    ),
    ("Spec", "clf"): _d(
        "The control Lyapunov function V and its decay rate.",
        "-",
        {"alpha": 4.0, "eps": 1.0, "eta": 1.0},
    ),
    ("Spec", "qp"): _d(
        "The quadratic program: cost, relaxation weight, input bounds, fallback, solver.",
        "-",
        {"H": "identity", "lambda": 1000.0, "input_bounds": None, "fallback": "zero"},
    ),
    ("Spec", "controller"): _d(
        "The control law and its PD gains.", "-", {"kind": "clf_cbf_qp", "kp": 4.0, "kd": 3.0}
    ),
    ("Spec", "initial"): _d(
        "The initial state (q, v); must be in the safe set (every g_i >= 0 and h_i > 0).",
        "-",
        {"q": [2.0, 0.0, 0.0], "v": [0.0, 0.0, 0.0]},
    ),
    ("Spec", "simulation"): _d(
        "Settings of `geocbf simulate`.", "-", {"t_final": 20.0, "dt": 0.001}
    ),
    ("Spec", "verification"): _d(
        "Settings of `geocbf verify`.",
        "-",
        {"samples": 20000, "seed": 0, "velocity_bound": 3.0, "input_bound": 50.0},
    ),
}


_G = "1/s"
_MU = "s/[g]^2 (see the shapes page)"
# ---------------------------------------------------------------- product systems (MATH.md 9)
_SE3_DOCS: dict[str, FieldDoc] = {
    "manifold": _d(
        "`SE3`: a rigid body in space (position and attitude, force and torque).", "-", "SE3"
    ),
    "mass": _d("Mass m of the body.", "kg", 20.0),
    "inertia": _d(
        "Inertia matrix J in the body frame: a positive diagonal or a symmetric positive "
        "definite 3x3 matrix.",
        "kg m^2",
        [2.0, 2.5, 1.5],
    ),
    "force_frame": _d(
        "Frame of the force input: `world` (B = blockdiag(I/m, J^-1)) or `body` (the force "
        "block of B is R/m).",
        "-",
        "body",
    ),
    "gravity": _d(
        "Gravity acceleration vector acting on the position (default 0).", "m/s^2", [0.0, 0.0, 0.0]
    ),
}
_BODY_NAME_DOC = _d(
    "The body's name, unique in the product (references, bounds and constraints name it).",
    "-",
    "agent0",
)
FIELD_DOCS.update({("SE3System", k): v for k, v in _SE3_DOCS.items()})
FIELD_DOCS.update({("SE3Body", k): v for k, v in _SE3_DOCS.items()})
for _body, _system in (("R3Body", "R3System"), ("S2Body", "S2System"), ("SO3Body", "SO3System")):
    FIELD_DOCS.update({(_body, f): doc for (c, f), doc in list(FIELD_DOCS.items()) if c == _system})
for _body in ("R3Body", "S2Body", "SO3Body", "SE3Body"):
    FIELD_DOCS[(_body, "name")] = _BODY_NAME_DOC
FIELD_DOCS.update(
    {
        ("ProductSystem", "manifold"): _d("`product`: several bodies under one controller.", "-",
                                          "product"),
        ("ProductSystem", "bodies"): _d(
            "The bodies in order (each an R3, S2, SO3 or SE3 body with a unique `name`); the "
            "state, velocity and input stack in this order.",
            "-",
            [{"name": "a", "manifold": "R3", "mass": 1.0}],
        ),
        ("SE3Reference", "position"): _d("R3 reference family of the position.", "m",
                                         {"kind": "constant", "point": [1.6, 0.0, 0.0]}),
        ("SE3Reference", "attitude"): _d("SO3 reference family of the attitude.", "-",
                                         {"kind": "constant", "attitude": _ROT_EXAMPLE}),
        ("SE3Initial", "position"): _d("Initial position.", "m", [-5.0, 0.6, 0.3]),
        ("SE3Initial", "velocity"): _d("Initial velocity in the world frame (default 0).", "m/s",
                                       [0.0, 0.0, 0.0]),
        ("SE3Initial", "attitude"): _d("Initial attitude, a rotation in any accepted form "
                                       "(default the identity).", "-", _ROT_EXAMPLE),
        ("SE3Initial", "omega"): _d("Initial body rate (default 0).", "rad/s", [0.0, 0.0, 0.0]),
        ("BodyConstraint", "body"): _d("The body the constraint applies to (absent for a "
                                       "standalone SE3 system).", "-", "agent0"),
        ("BodyConstraint", "part"): _d(
            "On an SE3 body: `position` (R3 shapes) or `attitude` (SO3 shapes); chosen by the "
            "shape when it is defined on one of them (a ball by its centre; speed needs it).",
            "-",
            "position",
        ),
        ("BodyConstraint", "constraint"): _d(
            "The shape's own keys, written next to `body` (as in a single-manifold spec).",
            "-",
            {"shape": "speed", "max": 0.5, "mu": 2.0},
        ),
        ("SeparationConstraint", "name"): _d("Name shown in outputs (default `c<index>`; a "
                                             "separation of several pairs adds `[a,b]`).", "-",
                                             "apart"),
        ("SeparationConstraint", "shape"): _d("`separation`: keep two body positions apart.",
                                              "-", "separation"),
        ("SeparationConstraint", "bodies"): _d(
            "`all` (every pair of bodies with a position) or a list of pairs `[a, b]` (a pair "
            "once).",
            "-",
            "all",
        ),
        ("SeparationConstraint", "distance"): _d("Separation distance d in g = (|p_a - p_b|^2 - "
                                                 "d^2)/2.", "m", 0.5),
        ("SeparationConstraint", "gamma"): _d("Gain of the extended constraint h = gamma g + "
                                              "gdot (> 0).", "1/s", 2.0),
        ("SeparationConstraint", "mu"): _d("CBF gain of the hard row (> 0).", "-", 10.0),
        ("BodyBounds", "max_abs"): _d("Symmetric bound |u_j| <= max_abs on every input of the "
                                      "body (or of every body).", "N or N m", 5.0),
        ("BodyBounds", "lower"): _d("Lower bounds, one per input of the body (6 on SE3: force, "
                                    "then torque).", "N or N m", [-5.0, -5.0, -5.0]),
        ("BodyBounds", "upper"): _d("Upper bounds, one per input of the body.", "N or N m",
                                    [5.0, 5.0, 5.0]),
        ("ProductQP", "H"): _d(
            "QP weight: `identity`, a positive number, or per body a positive number or its "
            "diagonal (block diagonal H).",
            "relative weight",
            "identity",
        ),
        ("ProductQP", "lambda_"): _d("Weight of the CLF relaxation (YAML key `lambda`).",
                                     "relative weight", 1000.0),
        ("ProductQP", "input_bounds"): _d("Input bounds for every body, or a mapping body -> "
                                          "bounds (null: none).", "N or N m", {"max_abs": 5.0}),
        ("ProductQP", "fallback"): _d("What to apply when the QP is infeasible (`zero` or "
                                      "`least_violation`).", "-", "zero"),
        ("ProductQP", "backend"): _d("QP solver (`daqp` or `cvxpy`).", "-", "daqp"),
        ("ProductSpec", "name"): _d("Name of the spec (free text).", "-", "team-swap-8"),
        ("ProductSpec", "system"): _d("A `product` of bodies or a standalone `SE3` body.", "-",
                                      {"manifold": "SE3", "mass": 20.0, "inertia": [2, 2, 2]}),
        ("ProductSpec", "reference"): _d(
            "Per body (a mapping by body name; an SE3 body takes {position, attitude}); a "
            "standalone SE3 takes one {position, attitude}.",
            "-",
            {"a": {"kind": "constant", "point": [1.0, 0.0, 0.0]}},
        ),
        ("ProductSpec", "initial"): _d(
            "Per body ({q, v}; an SE3 body {position, velocity, attitude, omega}); a standalone "
            "SE3 takes one of the latter.",
            "-",
            {"a": {"q": [-1.0, 0.0, 0.0]}},
        ),
        ("ProductSpec", "constraints"): _d(
            "Constraints of one body (with `body:`, any shape of its manifold) and "
            "separations.",
            "-",
            [{"name": "apart", "shape": "separation", "bodies": "all", "distance": 0.5,
              "gamma": 2.0, "mu": 10.0}],
        ),
        ("ProductSpec", "clf"): _d("The CLF gains (one CLF: the sum of the bodies' CLFs).", "-",
                                   {"alpha": 4.0, "eps": 1.0, "eta": 1.0}),
        ("ProductSpec", "qp"): _d("QP settings (H and input bounds per body).", "-",
                                  {"input_bounds": {"max_abs": 5.0}}),
        ("ProductSpec", "controller"): _d("The control law and its PD gains (one kp, kd for all "
                                          "bodies).", "-", {"kind": "clf_cbf_qp"}),
        ("ProductSpec", "simulation"): _d("Simulation settings (t_final, dt, integrator).", "-",
                                          {"t_final": 20.0, "dt": 0.01}),
    }
)  # fmt: skip

AWAITED_MODELS: frozenset[str] = frozenset()
"""Models whose entries are written before the model is in the package (the constraint shapes of
this development round). Until a model exists its entries are skipped; once it exists they are
checked like every other entry. Remove a name once its model has landed. Empty: every shape model
(halfspace, ellipsoid, cylinder, pointing, speed) has landed."""
AWAITED_FIELDS: frozenset[tuple[str, str]] = frozenset()
"""Fields of existing models, documented before they land (same rule as :data:`AWAITED_MODELS`)."""

FIELD_DOCS.update(
    {
        ("Constraint", "shape"): _d(
            "The constraint's shape; `ball` (the default when absent: the paper's region "
            "around a centre), `halfspace`, `ellipsoid`, `cylinder`, `pointing` or `speed`.",
            "-",
            "ball",
        ),
        # halfspace (R3)
        ("HalfSpaceConstraint", "name"): _d(
            "Name shown in tables, plots and reports (default `c<index>`).", "-", "floor"
        ),
        ("HalfSpaceConstraint", "shape"): _d(
            "`halfspace` (R3): keep `normal . q <= offset`; one-sided, so no `keep`.",
            "-",
            "halfspace",
        ),
        ("HalfSpaceConstraint", "normal"): _d(
            "Outward normal N, any nonzero length; `g = (offset - N . q)/|N|` is in metres.",
            "1",
            [0.0, 0.0, -1.0],
        ),
        ("HalfSpaceConstraint", "offset"): _d(
            "Offset of the plane `N . q = offset` (scaled with N).", "m (for a unit N)", 0.0
        ),
        ("HalfSpaceConstraint", "gamma"): _d("Gain gamma_i of the extended constraint.", _G, 2.0),
        ("HalfSpaceConstraint", "mu"): _d("Gain mu_i of the hard CBF row.", "s/m^2", 10.0),
        # ellipsoid (R3)
        ("EllipsoidConstraint", "name"): _d(
            "Name shown in tables, plots and reports (default `c<index>`).", "-", "tank"
        ),
        ("EllipsoidConstraint", "shape"): _d(
            "`ellipsoid` (R3): `g = s (1 - (q - c)^T A (q - c))/2`.", "-", "ellipsoid"
        ),
        ("EllipsoidConstraint", "center"): _d("Centre c of the ellipsoid.", "m", [0.0, 0.0, 1.0]),
        ("EllipsoidConstraint", "semi_axes"): _d(
            "Semi-axes a_k > 0 along the columns of `orientation`.", "m", [3.0, 2.0, 1.0]
        ),
        ("EllipsoidConstraint", "orientation"): _d(
            "Rotation Q whose columns are the semi-axes' directions (default identity).",
            "-",
            {"axis": [0.0, 0.0, 1.0], "angle_deg": 30.0},
        ),
        ("EllipsoidConstraint", "keep"): _d(
            "`inside` keeps q in the ellipsoid, `outside` keeps it out.", "-", "inside"
        ),
        ("EllipsoidConstraint", "gamma"): _d("Gain gamma_i of the extended constraint.", _G, 2.0),
        ("EllipsoidConstraint", "mu"): _d("Gain mu_i of the hard CBF row.", "s", 10.0),
        # cylinder (R3)
        ("CylinderConstraint", "name"): _d(
            "Name shown in tables, plots and reports (default `c<index>`).", "-", "pillar"
        ),
        ("CylinderConstraint", "shape"): _d(
            "`cylinder` (R3): an infinite circular cylinder about a line.", "-", "cylinder"
        ),
        ("CylinderConstraint", "point"): _d("A point p on the axis line.", "m", [2.0, 1.0, 0.0]),
        ("CylinderConstraint", "axis"): _d(
            "Direction n of the axis line, any nonzero length.", "1", [0.0, 0.0, 1.0]
        ),
        ("CylinderConstraint", "radius"): _d("Radius r of the cylinder.", "m", 0.4),
        ("CylinderConstraint", "keep"): _d(
            "`inside` keeps q within r of the axis, `outside` keeps it farther.", "-", "outside"
        ),
        ("CylinderConstraint", "gamma"): _d("Gain gamma_i of the extended constraint.", _G, 2.0),
        ("CylinderConstraint", "mu"): _d("Gain mu_i of the hard CBF row.", "s/m^4", 10.0),
        # pointing (SO3)
        ("PointingConstraint", "name"): _d(
            "Name shown in tables, plots and reports (default `c<index>`).", "-", "sun"
        ),
        ("PointingConstraint", "shape"): _d(
            "`pointing` (SO3): the angle between a body axis and an inertial direction.",
            "-",
            "pointing",
        ),
        ("PointingConstraint", "body_axis"): _d(
            "Body-frame axis b (seen in the world as R b), any nonzero length.",
            "1",
            [0.0, 0.0, 1.0],
        ),
        ("PointingConstraint", "direction"): _d(
            "Inertial direction r: a nonzero 3-vector, or an S2 reference family (a moving "
            "direction).",
            "1",
            [1.0, 0.0, 0.0],
        ),
        ("PointingConstraint", "half_angle"): _d(
            "Cone half-angle theta about r, in (0, pi) (or `half_angle_deg`).",
            "rad",
            0.6981317007977318,
        ),
        ("PointingConstraint", "keep"): _d(
            "`inside` keeps R b within theta of r, `outside` keeps it at least theta away.",
            "-",
            "outside",
        ),
        ("PointingConstraint", "gamma"): _d("Gain gamma_i of the extended constraint.", _G, 1.0),
        ("PointingConstraint", "mu"): _d("Gain mu_i of the hard CBF row.", "s", 5.0),
        # speed (every manifold)
        ("SpeedConstraint", "name"): _d(
            "Name shown in tables, plots and reports (default `c<index>`).", "-", "rate_limit"
        ),
        ("SpeedConstraint", "shape"): _d(
            "`speed`: `|v| <= max` (`|W|` on SO3); relative degree 1, so no `gamma` or `keep`.",
            "-",
            "speed",
        ),
        ("SpeedConstraint", "max"): _d("The speed bound.", "m/s (R3), rad/s (S2, SO3)", 2.0),
        ("SpeedConstraint", "mu"): _d(
            "Gain mu_i of the hard row `dh/dt + mu h^3 >= 0` with `h = max^2 - |v|^2`.",
            "s^3/m^4 (R3), s^3 (S2, SO3)",
            5.0,
        ),
    }
)


def _awaited(key: tuple[str, str], known_classes: set[str]) -> bool:
    """An entry of a model or field that has not landed yet (see :data:`AWAITED_MODELS`)."""
    return (key[0] in AWAITED_MODELS and key[0] not in known_classes) or key in AWAITED_FIELDS


# ------------------------------------------------------------------------------------------------
# applying the table to the models
# ------------------------------------------------------------------------------------------------


def model_classes(namespace: Mapping[str, Any] | None = None) -> list[type]:
    """Every spec model class, in definition order.

    The spec models are the subclasses of the common base of :class:`~geocbf_spec.spec.models.Spec`
    (its direct base class), including any defined outside ``models.py``.
    """
    if namespace is None:
        from . import models

        namespace = vars(models)
    base = namespace["Spec"].__base__
    seen: dict[type, None] = {}
    for obj in namespace.values():
        if isinstance(obj, type) and issubclass(obj, base) and obj is not base:
            seen[obj] = None
    todo = list(base.__subclasses__())
    while todo:  # subclasses defined elsewhere (after the ones of models.py)
        cls = todo.pop(0)
        seen.setdefault(cls, None)
        todo.extend(cls.__subclasses__())
    return list(seen)


def apply_field_docs(namespace: Mapping[str, Any]) -> None:
    """Copy :data:`FIELD_DOCS` onto the models of ``namespace`` and rebuild them.

    Called once at the end of ``models.py`` with its ``globals()``. Entries for unknown fields
    are ignored here (``tests/test_docs.py`` reports them); fields without an entry keep no
    description (reported there too). Models are rebuilt in definition order, so a model is
    rebuilt after every model it contains.
    """
    classes = model_classes(namespace)
    for cls in classes:
        fields = cls.model_fields  # type: ignore[attr-defined]
        for name, info in fields.items():
            doc = FIELD_DOCS.get((cls.__name__, name))
            if doc is None:
                continue
            info.description = doc.description
            extra = dict(info.json_schema_extra) if isinstance(info.json_schema_extra, dict) else {}
            extra["units"] = doc.units
            extra["examples"] = [doc.example]
            info.json_schema_extra = extra
    types_namespace = dict(
        namespace
    )  # resolves the annotations without inspecting frames (2x faster)
    for cls in classes:
        cls.model_rebuild(force=True, _types_namespace=types_namespace)  # type: ignore[attr-defined]


def missing_field_docs() -> list[tuple[str, str]]:
    """``(model, field)`` pairs of the spec models that have no :data:`FIELD_DOCS` entry."""
    return [
        (cls.__name__, name)
        for cls in model_classes()
        for name in cls.model_fields  # type: ignore[attr-defined]
        if (cls.__name__, name) not in FIELD_DOCS
    ]


def unknown_field_docs() -> list[tuple[str, str]]:
    """:data:`FIELD_DOCS` keys that name no field of any spec model (awaited ones excepted)."""
    classes = model_classes()
    known = {
        (cls.__name__, name)
        for cls in classes
        for name in cls.model_fields  # type: ignore[attr-defined]
    }
    names = {cls.__name__ for cls in classes}
    return sorted(k for k in FIELD_DOCS if k not in known and not _awaited(k, names))


def awaited_field_docs() -> list[tuple[str, str]]:
    """Entries written ahead of their model or field (skipped until it exists)."""
    classes = model_classes()
    known = {(c.__name__, n) for c in classes for n in c.model_fields}  # type: ignore[attr-defined]
    names = {cls.__name__ for cls in classes}
    return sorted(k for k in FIELD_DOCS if k not in known and _awaited(k, names))


# ------------------------------------------------------------------------------------------------
# the generated spec reference (docs/reference/spec.md)
# ------------------------------------------------------------------------------------------------


def _cell(text: str) -> str:
    """Text safe inside one markdown table cell."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _yaml_inline(value: Any) -> str:
    return json.dumps(value, ensure_ascii=False)


def _type_of(node: dict[str, Any], defs: dict[str, Any]) -> str:
    """A short human type of a JSON-schema node (links to models by name)."""
    if "$ref" in node:
        name = node["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{name.lower()})"
    if "const" in node:
        return f"`{_yaml_inline(node['const'])}`"
    if "enum" in node:
        return "one of " + ", ".join(f"`{_yaml_inline(v)}`" for v in node["enum"])
    for key in ("anyOf", "oneOf"):
        if key in node:
            parts: list[str] = []
            for sub in node[key]:
                part = _type_of(sub, defs)
                if part not in parts:
                    parts.append(part)
            return " or ".join(parts)
    t = node.get("type")
    if t == "array":
        if "prefixItems" in node:
            items = node["prefixItems"]
            inner = {_type_of(i, defs) for i in items}
            kind = inner.pop() if len(inner) == 1 else "values"
            return f"{len(items)} × {kind}"
        if "items" in node:
            return f"list of {_type_of(node['items'], defs)}"
        return "list"
    if t == "number":
        bounds = []
        if "exclusiveMinimum" in node:
            bounds.append(f"> {node['exclusiveMinimum']:g}")
        elif "minimum" in node and node["minimum"] > -1e12:
            bounds.append(f">= {node['minimum']:g}")
        return "number" + (f" ({', '.join(bounds)})" if bounds else "")
    if t == "integer":
        return "integer" + (f" (>= {node['minimum']:g})" if "minimum" in node else "")
    if t == "null":
        return "null"
    return str(t) if t else "value"


def _def_paths(schema: dict[str, Any]) -> dict[str, list[str]]:
    """For each model ($defs entry), the YAML key paths where it appears."""
    defs = schema.get("$defs", {})
    paths: dict[str, list[str]] = {}

    def walk(node: Any, path: str, stack: tuple[str, ...]) -> None:
        if isinstance(node, list):
            for x in node:
                walk(x, path, stack)
            return
        if not isinstance(node, dict):
            return
        if "$ref" in node:
            name = node["$ref"].rsplit("/", 1)[-1]
            if path not in paths.setdefault(name, []):
                paths[name].append(path)
            if name not in stack:
                walk(defs.get(name, {}), path, (*stack, name))
        for key, sub in node.get("properties", {}).items():
            walk(sub, f"{path}.{key}" if path else key, stack)
        if "items" in node:
            walk(node["items"], f"{path}[]", stack)
        for key in ("anyOf", "oneOf", "allOf", "prefixItems"):
            if key in node:
                walk(node[key], path, stack)

    walk(schema, "", ())
    return paths


def _first_paragraph(doc: str | None) -> str:
    if not doc:
        return ""
    para = doc.strip().split("\n\n", 1)[0]
    return " ".join(para.split())


def _field_rows(cls: type, node: dict[str, Any], defs: dict[str, Any]) -> Iterator[str]:
    props = node.get("properties", {})
    required = set(node.get("required", []))
    fields = cls.model_fields  # type: ignore[attr-defined]
    keys = set(cls.allowed_keys())  # type: ignore[attr-defined]
    twins = {n for n, i in fields.items() if f"{i.alias or n}_deg" in keys}
    for name, info in fields.items():
        key = info.alias or name
        doc = FIELD_DOCS.get((cls.__name__, name))
        prop = props.get(key, {})
        if key in required:
            default = "required"
        elif info.is_required():
            default = f"required (or `{key}_deg`)" if name in twins else "see description"
        elif info.default_factory is not None:
            default = "all defaults"
        else:
            default = f"`{_yaml_inline(prop['default'])}`" if "default" in prop else "–"
        desc = doc.description if doc else "**undocumented**"
        units = doc.units if doc else "?"
        example = f"`{_yaml_inline(doc.example)}`" if doc else "?"
        yield (
            f"| `{key}` | {_cell(_type_of(prop, defs))} | {_cell(default)} | {_cell(units)} | "
            f"{_cell(desc)} | {_cell(example)} |"
        )
        if name in twins:
            unit = "deg/s" if name == "rate" else "deg"
            base = doc.example if doc else None
            deg = round(math.degrees(base), 6) if isinstance(base, float) else 30.0
            ex = f"`{_yaml_inline(deg)}`"
            yield (
                f"| `{key}_deg` | number | – | {unit} | {_cell(f'`{key}` in {unit}; give one.')} "
                f"| {ex} |"
            )


def spec_reference_markdown() -> str:
    """The spec reference page: every model, every key, from the models and :data:`FIELD_DOCS`.

    Generated at documentation build time (``docs/hooks.py``); ``tests/test_docs.py`` checks it
    names every field of every model with its description, units and example.
    """
    from .loader import spec_json_schema

    schema = spec_json_schema()
    defs = schema.get("$defs", {})
    paths = _def_paths(schema)
    classes = model_classes()
    by_name = {cls.__name__: cls for cls in classes}
    order = ["Spec"] + [c.__name__ for c in classes if c.__name__ != "Spec"]
    lines = [
        "Every key of a spec file, generated from the pydantic models of "
        "`geocbf_spec/spec/models.py` and the descriptions of `geocbf_spec/spec/fielddocs.py` "
        "(the same text is in the JSON Schema printed by `geocbf schema`). Units are SI; geocbf "
        "itself works in any consistent units. `-` marks a key without a physical unit, `1` a "
        "dimensionless number. Examples are written as JSON, which is also valid YAML.",
        "",
    ]
    for name in order:
        cls = by_name.get(name)
        if cls is None:
            continue
        node = schema if name == "Spec" else defs.get(name)
        if node is None:
            continue  # a model not reachable from the spec
        where = ["(top level)"] if name == "Spec" else paths.get(name, [])
        lines += [f"## {name}", ""]
        summary = _first_paragraph(cls.__doc__).replace("``", "`")
        if summary:
            lines += [_cell(summary), ""]
        if where:
            lines += ["Used at: " + ", ".join(f"`{p}`" for p in where), ""]
        lines += [
            "| key | type | default | units | description | example |",
            "|---|---|---|---|---|---|",
            *_field_rows(cls, node, defs),
            "",
        ]
    return "\n".join(lines)
