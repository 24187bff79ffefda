"""``speed`` (MATH.md section 8): a velocity limit ``|v| <= vmax`` (``|W|`` on SO3), every manifold.

Relative degree 1: ``g = vmax^2 - |xi|^2``, ``h = g`` (no gamma), and along ``xi' = a0 + B u``
``dh/dt = -2 xi.(a0 + B u)``, so ``phi0 = -2 B^T xi`` and ``phi1 = -2 xi.a0``. ``D_CBF = {xi = 0}``
(any configuration), inside ``C``; there the hard row is ``mu vmax^6 >= 0``: always feasible.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..manifolds.base import Array, Manifold, dot, matvec
from .base import (
    SCENE_HALF_WIDTH,
    Picture,
    Shape,
    ShapeEntry,
    SingularComponent,
    batch_shape,
    finite_square,
    parameter,
    positive,
    read_only,
    register,
)

__all__ = ["Speed"]


def _configurations(man: Manifold, U: Array) -> Array:
    """Configurations from the unit cube (R3: the box of half-width ``SCENE_HALF_WIDTH``)."""
    box = (np.full(3, -SCENE_HALF_WIDTH), np.full(3, SCENE_HALF_WIDTH))
    return man.point_from_cube(U, box)


class Speed(Shape):
    """``k`` speed limits ``|xi| <= vmax_i`` (the Euclidean norm of the velocity coordinates)."""

    name: ClassVar[str] = "speed"
    relative_degree: ClassVar[int] = 1

    def __init__(self, vmax: Any) -> None:
        self.vmax = positive(self.name, "vmax", parameter(self.name, "vmax", vmax, (), None))
        finite_square(self.name, "vmax", self.vmax)
        self.sign = np.ones_like(self.vmax)
        read_only(self.vmax, self.sign)

    @property
    def size(self) -> int:
        return int(self.vmax.shape[0])

    def values(self, man: Manifold, t: Any, q: Array) -> Array:
        """``g`` at rest (``vmax^2``): every configuration is in the projection of ``C``."""
        return np.broadcast_to(self.vmax**2, (*batch_shape(man, q), self.size)).copy()

    def rows(
        self, man: Manifold, t: Any, q: Array, xi: Array, a0: Array, B: Array, gamma: Array
    ) -> tuple[Array, Array, Array, Array]:
        S = xi.shape[:-1]
        k = self.size
        g = self.vmax**2 - dot(xi, xi)[..., None]
        c = -2.0 * matvec(B.swapaxes(-1, -2), xi)  # -2 B^T xi, (*S, n)
        phi0 = np.broadcast_to(c[..., None, :], (*S, k, c.shape[-1])).copy()
        phi1 = np.broadcast_to(-2.0 * dot(xi, a0)[..., None], (*S, k)).copy()
        return g, g.copy(), phi0, phi1

    def singular_components(self, man: Manifold) -> list[SingularComponent]:
        def sample(U: Array, t: Any) -> Array:
            return _configurations(man, U)

        # {xi = 0}: codim dim in the velocity, inside C (g = vmax^2 > 0)
        return [
            SingularComponent(i, "rest", man.dim, True, man.cube_dim, sample, velocity_zero=True)
            for i in range(self.size)
        ]

    def singular_distance(self, man: Manifold, t: Any, q: Array) -> Array:
        return np.full((*batch_shape(man, q), self.size), np.inf)  # D is in the velocity

    def boundary_points(self, man: Manifold, t: Any, index: int, U: Array) -> Array:
        return _configurations(man, U)  # the boundary |xi| = vmax is in the velocity

    def picture(self, man: Manifold, t: float, names: tuple[str, ...]) -> list[Picture]:
        return [Picture("none", names[i], "inside", float(t)) for i in range(self.size)]

    def sampling_speed(self, man: Manifold) -> float | None:
        """The smallest ``vmax``: ``g_i >= 0`` is ``|xi| <= vmax_i``, so every velocity of C is in
        that ball."""
        return float(self.vmax.min())

    def kernel_params(self) -> tuple[Array, Array] | None:
        if type(self) is not Speed:
            return None
        from ..fast import kernels as K

        return np.full(self.size, K.SH_SPEED), self.vmax[:, None].copy()

    def describe(self, index: int) -> str:
        return f"speed keep |v| <= {float(self.vmax[index]):.4g} (the body rate |W| on SO3)"

    def rotated(self, action: Any, Qw: Array, Qb: Array) -> Speed:
        """Rotations preserve ``|v|`` (and ``|W|``): the same limits."""
        return self

    def natural_distance(
        self, man: Manifold, t: Any, q: Array, xi: Array | None = None
    ) -> tuple[Array, str]:
        """``vmax - |v|`` (``|W|`` on SO3): m/s where a configuration is a position (a radius
        level form), rad/s where it is a direction or an attitude."""
        from ..manifolds import entry as manifold_entry

        q = np.asarray(q, dtype=float)
        S = batch_shape(man, q)
        v = np.zeros((*S, 1)) if xi is None else np.asarray(xi, dtype=float)
        val = self.vmax - np.linalg.norm(v, axis=-1)[..., None]
        unit = "m/s" if manifold_entry(man).level_form == "radius" else "rad/s"
        return np.broadcast_to(val, (*S, self.size)).copy(), unit


def _build(man: Manifold, models: list[Any], make_reference: Any) -> Speed:
    return Speed([m.max for m in models])


SPEED = register(ShapeEntry("speed", Speed, None, _build))
