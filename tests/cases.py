"""Shared test factories: random manifolds, constraint sets, references and trajectories."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import yaml

from geocbf_spec.integrate import rk4_step
from geocbf_spec.lie import exp_so3
from geocbf_spec.manifolds import R3, S2, SO3, Manifold
from geocbf_spec.reference import ReferenceTrajectory, make_reference
from geocbf_spec.rows import CLFParams, ConstraintSet

MANIFOLDS = ["R3", "S2", "SO3"]

EXAMPLE_SPECS = sorted((Path(__file__).resolve().parents[1] / "specs").glob("*.yaml"))
"""Every example spec in ``specs/``."""


def _fixed_balls_only(path: Path) -> bool:
    def fixed_ball(c: dict) -> bool:
        centre = c.get("center")
        return c.get("shape", "ball") == "ball" and not (
            isinstance(centre, dict) and "kind" in centre
        )

    return all(fixed_ball(c) for c in yaml.safe_load(path.read_text()).get("constraints") or [])


BALL_SPECS = [p for p in EXAMPLE_SPECS if _fixed_balls_only(p)]
"""The examples whose constraints are all the paper's fixed balls (the paper's figures and the
SO3 cone examples): the tests of the paper's claims and of ball-specific facts run on these;
the shape examples have their own claims (tests/test_examples_shapes.py)."""


def make_manifold(name: str, rng: np.random.Generator | None = None) -> Manifold:
    """A manifold with non-trivial physical parameters (gravity on)."""
    if name == "R3":
        return R3(1.7, (0.3, -0.2, -9.81))
    if name == "S2":
        return S2(1.3, 0.8, 9.81)
    A = np.array([[1.0, 0.1, -0.05], [0.1, 1.2, 0.08], [-0.05, 0.08, 1.5]])
    return SO3(A, (0.3, -0.5, 2.0))


def random_states(man: Manifold, rng: np.random.Generator, n: int, speed: float = 3.0):
    """``n`` states on the tangent bundle."""
    box = (np.full(3, -2.0), np.full(3, 2.0))
    q = man.random_point(rng, n, box=box)
    return q, man.random_tangent(rng, q, speed)


def random_constraints(man: Manifold, rng: np.random.Generator, l: int) -> ConstraintSet:
    box = (np.full(3, -1.0), np.full(3, 1.0))
    centers = man.random_point(rng, l, box=box)
    return ConstraintSet(
        names=tuple(f"c{i}" for i in range(l)),
        centers=centers,
        b=rng.uniform(0.1, 1.5, l),
        sign=rng.choice([-1.0, 1.0], l),
        gamma=rng.uniform(0.5, 4.0, l),
        mu=rng.uniform(0.5, 10.0, l),
    )


def random_clf(rng: np.random.Generator) -> CLFParams:
    return CLFParams(alpha=rng.uniform(2.0, 6.0), eps=rng.uniform(0.0, 1.0), eta=1.0)


def _sig(rng: np.random.Generator, offset_scale: float = 1.0):
    terms = [
        SimpleNamespace(
            amplitude=rng.uniform(-1, 1), frequency=rng.uniform(0.2, 2.0), phase=rng.uniform(0, 6)
        )
        for _ in range(2)
    ]
    return SimpleNamespace(
        offset=rng.uniform(-1, 1) * offset_scale, rate=rng.uniform(-0.5, 0.5), terms=terms
    )


def random_reference(name: str, rng: np.random.Generator) -> ReferenceTrajectory:
    """A smooth, time-varying reference of a family that exercises every derivative."""
    if name == "R3":
        spec = SimpleNamespace(kind="sines", x=_sig(rng), y=_sig(rng), z=_sig(rng))
    elif name == "S2":
        frame = exp_so3(rng.uniform(-2, 2, 3))
        spec = SimpleNamespace(kind="spherical", theta=_sig(rng), phi=_sig(rng), frame=frame)
    else:
        frame = exp_so3(rng.uniform(-2, 2, 3))
        spec = SimpleNamespace(
            kind="zyx", yaw=_sig(rng), pitch=_sig(rng), roll=_sig(rng), frame=frame
        )
    return make_reference(spec)


def rk4_flow(man: Manifold, q, xi, accel, t0: float, T: float, steps: int):
    """Integrate ``xi' = accel(t, q, xi)`` in the manifold's flow form (tests only)."""
    x, y = man.to_flow(q, xi)
    h = T / steps

    def f(t, x, y):
        qq, vv = man.from_flow(x, y)
        return man.flow(x, y, accel(t, qq, vv))

    t = t0
    for _ in range(steps):
        x, y = rk4_step(man, f, t, x, y, h)
        t += h
    return man.from_flow(x, y)
