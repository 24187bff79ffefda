"""verify's R3 sampling box from the shapes that bound it (Shape.sampling_box)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.errors import UsageError
from geocbf_spec.verify.sampling import r3_box

ROOT = Path(__file__).resolve().parents[1]
HEAD = """
name: box
system: {manifold: R3, mass: 1.0}
reference: {kind: constant, point: [0, 0, 1]}
clf: {alpha: 1.0, eps: 0.5, eta: 1.0}
qp: {H: identity, lambda: 1000.0}
controller: {kind: clf_cbf_qp, kp: 1.0, kd: 1.5}
initial: {q: [0, 0, 1], v: [0, 0, 0]}
simulation: {t_final: 1.0, dt: 0.01}
verification: {samples: 100, seed: 0, velocity_bound: 1.0, input_bound: 10.0}
constraints:
"""


def _box(constraints: str):
    spec = gc.loads_spec(HEAD + constraints)
    ctrl = gc.compile_spec(spec)
    return r3_box(spec, ctrl.manifold, ctrl.constraints)


def test_room_of_six_walls_bounds_the_box():
    walls = "".join(
        f"  - {{name: w{i}, shape: halfspace, normal: {n}, offset: {o}, gamma: 2, mu: 10}}\n"
        for i, (n, o) in enumerate(
            [
                ([1, 0, 0], 4),
                ([-1, 0, 0], 3),
                ([0, 2, 0], 10),  # not unit: offset scales with it (y <= 5)
                ([0, -1, 0], 5),
                ([0, 0, 1], 3),
                ([0, 0, -1], 0),
            ]
        )
    )
    lo, hi = _box(walls)
    assert np.allclose(lo, [-3, -5, 0]) and np.allclose(hi, [4, 5, 3])


def test_rotated_keep_inside_ellipsoid_box_is_tight():
    lo, hi = _box(
        "  - {name: e, shape: ellipsoid, center: [0, 0, 1], semi_axes: [3, 2, 1], "
        "orientation: {axis: [0, 0, 1], angle_deg: 90}, keep: inside, gamma: 2, mu: 10}\n"
    )
    # rotated 90 deg about z: the x extent is the 2 m axis, y the 3 m axis
    assert np.allclose(lo, [-2, -3, 0]) and np.allclose(hi, [2, 3, 2])


def test_walls_and_balls_intersect_and_an_oblique_wall_does_not_bound():
    lo, hi = _box(
        "  - {name: b, center: [0, 0, 1], keep: inside, radius: 3, gamma: 2, mu: 10}\n"
        "  - {name: f, shape: halfspace, normal: [0, 0, -1], offset: 0, gamma: 2, mu: 10}\n"
        "  - {name: o, shape: halfspace, normal: [1, 1, 0], offset: 1, gamma: 2, mu: 10}\n"
    )
    assert np.allclose(lo, [-3, -3, 0]) and np.allclose(hi, [3, 3, 4])


def test_an_unbounded_coordinate_names_it():
    with pytest.raises(UsageError, match=r"do not bound y, z on both sides"):
        _box(
            "  - {name: a, shape: halfspace, normal: [1, 0, 0], offset: 4, gamma: 2, mu: 10}\n"
            "  - {name: b, shape: halfspace, normal: [-1, 0, 0], offset: 4, gamma: 2, mu: 10}\n"
            "  - {name: p, shape: cylinder, point: [1, 1, 0], axis: [0, 0, 1], radius: 0.5, "
            "keep: outside, gamma: 2, mu: 10}\n"
        )


def test_drone_room_verifies_without_position_bounds():
    text = (ROOT / "specs" / "drone_room.yaml").read_text()
    bare = "\n".join(line for line in text.splitlines() if "position_bounds" not in line)
    spec = gc.loads_spec(bare)
    ctrl = gc.compile_spec(spec)
    lo, hi = r3_box(spec, ctrl.manifold, ctrl.constraints)
    # the walls, floor and ceiling are the box the spec states explicitly
    assert np.allclose(lo, [-4.8, -4.8, 0.2]) and np.allclose(hi, [4.8, 4.8, 2.8])
