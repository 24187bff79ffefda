"""One fixed-step Runge-Kutta scheme for every manifold (MATH.md section 5).

The classical RK4 tableau in the Runge-Kutta-Munthe-Kaas form: stage points are
``flow_update(x, c * dt * k)`` and stage slopes are corrected by ``flow_dexpinv``. For the
vector-space forms (R3: ``(q, v)``; S2: ``(q, w)``) both maps are trivial and this *is* classical
RK4; on SO3 it is RKMK4, which keeps ``R`` on the group to rounding.
"""

from __future__ import annotations

from collections.abc import Callable

from .manifolds.base import Array, Manifold

Field = Callable[[float, Array, Array], tuple[Array, Array]]

__all__ = ["Field", "rk4_step"]


def rk4_step(
    man: Manifold,
    field: Field,
    t: float,
    x: Array,
    y: Array,
    dt: float,
    k1: tuple[Array, Array] | None = None,
) -> tuple[Array, Array]:
    """Advance the flow form ``(x, y)`` by ``dt`` under ``field(t, x, y) -> (dx, dy)``.

    ``k1`` may pass the first-stage slope when the caller has already evaluated it.
    """
    h2 = 0.5 * dt
    if k1 is None:
        k1 = field(t, x, y)
    a1, b1 = k1
    th = h2 * a1
    a2, b2 = field(t + h2, man.flow_update(x, th), y + h2 * b1)
    a2 = man.flow_dexpinv(th, a2)
    th = h2 * a2
    a3, b3 = field(t + h2, man.flow_update(x, th), y + h2 * b2)
    a3 = man.flow_dexpinv(th, a3)
    th = dt * a3
    a4, b4 = field(t + dt, man.flow_update(x, th), y + dt * b3)
    a4 = man.flow_dexpinv(th, a4)
    x_new = man.flow_update(x, dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4))
    y_new = y + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    return x_new, y_new
