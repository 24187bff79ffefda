"""Example product systems (issue 14), built in Python (the product spec form is not built yet).

Each function returns ``(controller, q0, v0, t_final, dt)``: run it with
:func:`geocbf_spec.simulate.simulate`. The claims each example makes are tested in
``tests/test_product_examples.py``:

* :func:`team_swap` (``team_swap_8``): ``k`` point masses on a circle swap to the antipodes,
  with a ``separation`` for every pair (28 rows for 8) and input bounds. Geometric PD drives
  them straight through the centre (collisions); the CLF-CBF-QP keeps every pair apart.
* :func:`se3_docking`: an SE3 chaser (body-frame force, thruster and torque bounds) approaches a
  docking port; it keeps out of a keep-out sphere around the target, inside an approach
  cylinder, and its sensor axis away from the Sun.
* :func:`pendulum_and_mass`: an S2 pendulum and an R3 point mass, kept apart by a separation
  between the bob (at ``l q``) and the mass.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from .controller import Controller
from .lie import exp_so3
from .manifolds import R3, S2
from .manifolds.product import SE3, ProductManifold
from .products import constraint_set, product_reference, stack_bounds
from .reference import constant_reference, make_reference
from .rows import CLFParams
from .shapes.ball import Ball
from .shapes.euclid import Cylinder
from .shapes.pointing import Pointing
from .shapes.product import OnBody, Separation
from .shapes.speed import Speed

__all__ = ["pendulum_and_mass", "se3_docking", "team_swap"]

Example = tuple[Controller, np.ndarray, np.ndarray, float, float]


def team_swap(
    k: int = 8,
    *,
    radius: float = 2.0,
    distance: float = 0.5,
    max_abs: float = 5.0,
    asymmetry: float = 0.0,
    kind: str = "clf_cbf_qp",
    **settings: Any,
) -> Example:
    """``k`` unit point masses at ``radius (cos a_i, sin a_i, 0)``, ``a_i = 2 pi i / k``, each
    tracking the antipode (rotated by ``asymmetry * (i + 1)`` radians: a small asymmetry in the
    references breaks the symmetric swap's tie), a separation of ``distance`` for every pair,
    ``|u_j| <= max_abs``. ``settings`` go to :class:`Controller` (``kp``, ``kd``, ``lam``)."""
    man = ProductManifold([(f"agent{i}", R3(1.0)) for i in range(k)])
    ang = 2.0 * np.pi * np.arange(k) / k
    start = {
        n: [radius * np.cos(a), radius * np.sin(a), 0.0]
        for n, a in zip(man.body_names, ang, strict=True)
    }
    goal = {
        n: constant_reference(
            [radius * np.cos(a + np.pi + asymmetry * (i + 1)),
             radius * np.sin(a + np.pi + asymmetry * (i + 1)), 0.0],
            3,
        )
        for i, (n, a) in enumerate(zip(man.body_names, ang, strict=True))
    }  # fmt: skip
    sep = Separation(man, "all", distance)
    cs = constraint_set([([f"apart_{a}_{b}" for a, b in sep.body_names], sep, 2.0, 10.0)])
    q0, v0 = man.stack(start, {n: np.zeros(3) for n in man.body_names})
    opts: dict[str, Any] = {"kp": 4.0, "kd": 3.0, "lam": 1000.0, **settings}
    ctrl = Controller(
        man,
        cs,
        CLFParams(4.0, 1.0, 1.0),
        product_reference(man, goal),
        kind=kind,
        bounds=stack_bounds(man, {n: max_abs for n in man.body_names}),
        **opts,
    )
    return ctrl, q0, v0, 20.0, 0.01


DOCK_PORT = np.array([1.6, 0.0, 0.0])
"""The docking port (target frame at the origin; the approach is along +x)."""
SUN = np.array([0.0, 1.0, 0.0])
"""The Sun direction (inertial)."""


def se3_docking(kind: str = "safety_filter", **settings: Any) -> Example:
    """An SE3 chaser (m = 20 kg, J = diag(2, 2.5, 1.5)) with a body-frame force approaches
    :data:`DOCK_PORT`.

    * ``keep_out``: outside a sphere of radius 1.2 m about the target (the port is 0.4 m off
      its surface);
    * ``corridor``: inside an approach cylinder of radius 1.5 m along the x-axis (a keep-out
      sphere *with* an opening is a union of two safe sets, not smooth: the corridor here is a
      second constraint, intersected);
    * ``sun``: the sensor (body z-axis) stays 40 degrees away from :data:`SUN`;
    * thrust ``|f_j| <= 4`` N (body frame), torque ``|tau_j| <= 0.5`` N m.
    The reference is the port with the docking attitude (body x-axis towards the target).
    """
    man = SE3(20.0, np.diag([2.0, 2.5, 1.5]), "body", lie_group_flow=True)
    # docking attitude: body x-axis points to -x (towards the target), sensor z along +z
    R_dock = exp_so3(np.array([0.0, 0.0, np.pi]))
    ref = product_reference(man, (constant_reference(DOCK_PORT, 3), constant_reference(R_dock, 3)))
    cs = constraint_set(
        [
            (["keep_out"], OnBody(man, "position", Ball(R3(20.0), [np.zeros(3)], [0.5 * 1.2**2],
                                                         [-1.0])), 0.5, 2.0),
            (["corridor"], OnBody(man, "position", Cylinder([np.zeros(3)], [[1.0, 0, 0]], [2.5],
                                                             [1.0])), 1.0, 2.0),
            (["speed_limit"], OnBody(man, "position", Speed([0.5])), 0.0, 2.0),
            (["sun"], OnBody(man, "attitude", Pointing([[0, 0, 1.0]], [SUN], [np.radians(40.0)],
                                                        [-1.0])), 1.0, 2.0),
        ]
    )  # fmt: skip
    # start rolled 0.9 pi about the body x-axis: the shortest rotation back to the docking
    # attitude swings the sensor through the Sun direction
    R0 = R_dock @ exp_so3(np.array([0.9 * np.pi, 0.0, 0.4]))
    q0, v0 = man.stack((np.array([-5.0, 0.6, 0.3]), R0), (np.zeros(3), np.zeros(3)))
    lo = np.array([-10.0, -10.0, -10.0, -0.5, -0.5, -0.5])
    opts: dict[str, Any] = {"kp": 4.0, "kd": 1.0, "lam": 1000.0, **settings}
    ctrl = Controller(man, cs, CLFParams(4.0, 1.0, 0.5), ref, kind=kind, bounds=(lo, -lo), **opts)
    return ctrl, q0, v0, 60.0, 0.02


def pendulum_and_mass(kind: str = "safety_filter", **settings: Any) -> Example:
    """An S2 pendulum (m = 1, l = 1, pivot at the origin) swings on a circle while an R3 mass
    (m = 1) is sent through the bob's path; a separation of 0.3 m between the bob (``l q``) and
    the mass keeps them apart."""
    pend = S2(1.0, 1.0, 9.81)
    man = ProductManifold([("bob", pend), ("mass", R3(1.0))])
    circle = make_reference(
        SimpleNamespace(kind="circle", axis=[0.0, 0.0, -1.0], half_angle=0.6, rate=1.5, phase=0.0)
    )
    # the mass's goal is a point of the bob's circle: tracking both, they would meet there
    goal = pend.length * np.array([-np.sin(0.6), 0.0, -np.cos(0.6)])
    ref = product_reference(man, {"bob": circle, "mass": constant_reference(goal, 3)})
    sep = Separation(man, [("bob", "mass")], 0.3)
    cs = constraint_set([(["apart"], sep, 2.0, 10.0)])
    p0 = circle(0.0)
    q0, v0 = man.stack(
        {"bob": p0.p, "mass": [-1.5, 0.5, -0.8]}, {"bob": p0.xi, "mass": np.zeros(3)}
    )
    opts: dict[str, Any] = {"kp": 4.0, "kd": 3.0, "lam": 1000.0, **settings}
    ctrl = Controller(man, cs, CLFParams(4.0, 0.5, 1.0), ref, kind=kind, **opts)
    return ctrl, q0, v0, 8.0, 0.002
