"""Sampling of the verification domain K (states ``(q, v)`` on the tangent bundle) by index.

State ``n`` is ``x_n = Phi(frac(shift + n alpha))`` where ``alpha`` is the R-sequence of Roberts
(the generalised golden ratio in dimension ``d = cube_dim + dim``: ``alpha_j = phi_d^-(j+1)`` with
``phi_d`` the real root of ``x^(d+1) = x + 1``), ``shift`` a seed-derived uniform random vector
(Cranley-Patterson rotation: every index set is an unbiased sample of K), and ``Phi`` the
measure-preserving map of the manifold (``point_from_cube``: Haar on SO3, area on S2, the box on
R3) followed by ``tangent_from_cube`` (uniform in the tangent ball ``|v| <= velocity_bound``).
Index-based: any shard ``[n0, n1)`` is computed on its own, so results do not depend on how the
indices are split over workers.

Metric on TM used for covering radii and Lipschitz ratios (documented, not canonical)::

    d((q, v), (q', v'))^2 = dist_Q(q, q')^2 + |v - v'|^2

with ``dist_Q`` the manifold's geodesic distance (R3: Euclidean; S2: great-circle angle; SO3:
rotation angle) and ``v`` compared as 3-vectors (embedded on S2, body rates on SO3), i.e. one
second converts velocities to configuration units.

Sampling inside C (issue 15 item 4): when the fixed constraints confine the configurations to a
geodesic annulus ``P = {r_lo <= dist(q, c) <= r_hi}`` (each shape's ``sampling_regions``: a
keep-inside ball is the ball of its radius, a keep-outside one the rest; annuli about one centre
intersect) that is a small part of the configuration set of K, the configurations are drawn
uniformly in ``P`` instead (the manifold's measure-preserving ``annulus_from_cube``) and only
``P``'s complement is never drawn. ``C`` lies inside ``P``, so the accepted states are still
uniform on ``C cap K``, every weight is equal and the effective sample size (Kish) is the
number of accepted states; far fewer draws are thrown away (Fig. 3: the band between the
cones is 18 % of the sphere). The annulus of smallest measure is used when it is at most
``PROPOSAL_MAX_FRACTION`` of K's configurations (on R3 only when it lies inside the box).

Every other shape declares its sets through :meth:`~geocbf_spec.shapes.Shape.sampling_sets`
(each contains the safe set of one fixed constraint within K's configurations, with a
measure-preserving sampler): a keep-inside ellipsoid inside the box, a keep-inside cylinder
along a coordinate axis, the band of attitudes a pointing cone allows, and, where no exact set
is at hand, a bounding box (an oblique half-space or cylinder cut to the box). The boxes of all
constraints -- with the :meth:`~geocbf_spec.shapes.Shape.sampling_box` hints -- intersect into
one box. The set of smallest share is the proposal (:class:`SetProposal`). A speed limit below
``velocity_bound`` also draws the velocities in its ball (:class:`SpeedProposal`, the share of K
then counts the velocity ball too). Every proposal is
*uniform* on a set that contains C's configurations, so no importance weights are needed: the
accepted states are uniform on ``C cap K`` and the Kish effective sample size stays the accepted
count.

Moving constraints (MATH.md 8: feasibility then depends on ``t``): the domain has one more cube
coordinate, the last, mapped to ``t = t_final U`` (uniform in ``[0, t_final]``), and the metric
gains ``+ (t - t')^2`` (one second of time counts as one unit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import UsageError
from ..manifolds import entry as manifold_entry
from ..manifolds.base import Manifold
from ..shapes.base import SamplingSet

Array = NDArray[Any]
"""Any numpy array (float, bool or integer)."""

__all__ = [
    "PROPOSAL_MAX_FRACTION",
    "Domain",
    "Proposal",
    "SetProposal",
    "SpeedProposal",
    "choose_proposal",
    "r_sequence_alpha",
    "state_distance",
    "state_distance_matrix",
]

PROPOSAL_MAX_FRACTION = 0.9
"""A geodesic annulus replaces K's configurations as the sampling proposal when its measure is at
most this fraction of theirs (a smaller gain is not worth a different sampling)."""


@dataclass(frozen=True)
class Proposal:
    """The configurations are drawn uniformly in the geodesic annulus ``r_lo <= dist(q, centre)
    <= r_hi`` (module doc), a fraction ``fraction`` of K's configurations, containing C's."""

    centre: Array
    r_lo: float
    r_hi: float
    fraction: float

    def note(self) -> str:
        """The proposal in words."""
        c = np.round(np.asarray(self.centre), 6).tolist()
        return (
            f"q uniform in the geodesic annulus {self.r_lo:.6g} <= dist(q, {c}) <= "
            f"{self.r_hi:.6g} (it contains C's configurations; {self.fraction:.4g} of K's)"
        )

    def sample(self, man: Manifold, U: Array) -> Array:
        """Configurations uniform in the annulus from ``U (m, cube_dim)``."""
        ann = manifold_entry(man).annulus_from_cube
        assert ann is not None  # an annulus proposal is only chosen when the manifold has one
        return ann(self.centre, self.r_lo, self.r_hi, U)

    def contains(self, man: Manifold, q: Array) -> Array:
        """``(m,)`` bool: ``q`` lies in the annulus (within 1e-12 of its radii)."""
        d = man.distance(q, np.broadcast_to(self.centre, q.shape))
        return np.asarray((d >= self.r_lo - 1e-12) & (d <= self.r_hi + 1e-12))

    def velocity_radius(self, velocity_bound: float) -> float:
        """The radius of the drawn velocity ball (K's: the proposal is on configurations)."""
        return velocity_bound


@dataclass(frozen=True)
class SetProposal:
    """The configurations are drawn uniformly in a shape's :class:`SamplingSet` (module doc),
    a fraction ``fraction`` of K's configurations, containing C's."""

    set: SamplingSet
    fraction: float

    def note(self) -> str:
        """The proposal in words."""
        return (
            f"q uniform in {self.set.label} (it contains C's configurations; "
            f"{self.fraction:.4g} of K's)"
        )

    def sample(self, man: Manifold, U: Array) -> Array:
        """Configurations uniform in the set from ``U (m, cube_dim)``."""
        return self.set.sample(U)

    def contains(self, man: Manifold, q: Array) -> Array:
        """``(m,)`` bool: ``q`` lies in the set."""
        return self.set.contains(q)

    def velocity_radius(self, velocity_bound: float) -> float:
        """The radius of the drawn velocity ball (K's: the proposal is on configurations)."""
        return velocity_bound


@dataclass(frozen=True)
class SpeedProposal:
    """The velocities are drawn uniformly in the ball ``|v| <= speed``, smaller than K's
    (``speed`` limits bound every velocity of C: each shape's
    :meth:`~geocbf_spec.shapes.Shape.sampling_speed`), and the configurations by ``inner``
    (None: K's, on ``box``). ``fraction`` is the share of K: ``inner``'s share times
    ``(speed / velocity_bound)^dim`` (the tangent ball has the manifold's dimension)."""

    inner: Proposal | SetProposal | None
    box: tuple[Array, Array] | None
    speed: float
    velocity_share: float
    fraction: float

    def note(self) -> str:
        """The proposal in words."""
        head = f"{self.inner.note()}; " if self.inner is not None else ""
        return (
            f"{head}v uniform in |v| <= {self.speed:.6g} (a speed limit bounds C's velocities; "
            f"{self.velocity_share:.4g} of K's velocity ball, {self.fraction:.4g} of K)"
        )

    def sample(self, man: Manifold, U: Array) -> Array:
        """Configurations from ``U (m, cube_dim)``: ``inner``'s, else uniform on K's."""
        if self.inner is not None:
            return self.inner.sample(man, U)
        return man.point_from_cube(U, self.box)

    def contains(self, man: Manifold, q: Array) -> Array:
        """``(m,)`` bool: ``q`` lies in ``inner``'s set (every configuration of K without)."""
        if self.inner is not None:
            return self.inner.contains(man, q)
        return np.ones(q.shape[0], dtype=bool)

    def velocity_radius(self, velocity_bound: float) -> float:
        """The radius of the drawn velocity ball."""
        return min(float(velocity_bound), self.speed)


AnyProposal = Proposal | SetProposal | SpeedProposal
"""A sampling proposal: uniform on a set of states that contains C's (within K)."""


def choose_proposal(
    manifold: Manifold,
    box: tuple[Array, Array] | None,
    constraints: Any,
    velocity_bound: float | None = None,
) -> AnyProposal | None:
    """The proposal of smallest share that contains every configuration of C (module doc): a
    geodesic annulus, a shape's sampling set or the intersection of the constraints' boxes; or
    None (no set, or none with a share of at most ``PROPOSAL_MAX_FRACTION``). On a tie the
    annulus wins (the earlier choice: the reports of the paper's examples do not change). With
    ``velocity_bound`` (K's) and a speed limit below it, the velocities are drawn in the limit's
    ball too (:class:`SpeedProposal`)."""
    if constraints is None:
        return None
    best: Proposal | SetProposal | None = _annulus_proposal(manifold, box, constraints)
    for cand in _set_candidates(manifold, box, constraints):
        if cand.fraction <= PROPOSAL_MAX_FRACTION and (
            best is None or cand.fraction < best.fraction
        ):
            best = SetProposal(cand, cand.fraction)
    speeds = [
        float(sp)
        for blk in constraints.blocks
        if (sp := blk.shape.sampling_speed(manifold)) is not None
    ]
    if velocity_bound is None or not speeds or not min(speeds) < velocity_bound:
        return best
    speed = min(speeds)
    vshare = (speed / float(velocity_bound)) ** int(manifold.dim)
    frac = (1.0 if best is None else best.fraction) * vshare
    if frac > PROPOSAL_MAX_FRACTION:
        return best
    return SpeedProposal(best, box, speed, vshare, frac)


def _set_candidates(
    manifold: Manifold, box: tuple[Array, Array] | None, constraints: Any
) -> list[SamplingSet]:
    """Every block's :meth:`~geocbf_spec.shapes.Shape.sampling_sets` that is not a box, and one
    box: K's box cut by every box set and every fixed block's ``sampling_box``."""
    from ..shapes.base import box_set

    out: list[SamplingSet] = []
    if box is not None:
        lo, hi = np.asarray(box[0], dtype=float).copy(), np.asarray(box[1], dtype=float).copy()
    for blk in constraints.blocks:  # the shapes leave their moving constraints out
        for st in blk.shape.sampling_sets(manifold, box):
            if st.box is not None and box is not None:
                lo, hi = np.maximum(lo, st.box[0]), np.minimum(hi, st.box[1])
            elif st.box is None:
                out.append(st)
        if box is not None:
            hint = blk.shape.sampling_box(manifold)
            if hint is not None and np.shape(hint[0]) == lo.shape:
                lo, hi = np.maximum(lo, hint[0]), np.minimum(hi, hint[1])
    if box is not None:
        note = f"the box {np.round(lo, 6).tolist()}..{np.round(hi, 6).tolist()}"
        sub = box_set(manifold, note, (lo, hi), box)
        if sub is not None:
            out.append(sub)
    return out


def _annulus_proposal(
    manifold: Manifold, box: tuple[Array, Array] | None, constraints: Any
) -> Proposal | None:
    """The annulus of smallest measure that contains every configuration of C (module doc), or
    None (no region, no gain, or the manifold has no ``annulus_from_cube``)."""
    ent = manifold_entry(manifold)
    if ent.annulus_from_cube is None or ent.annulus_measure is None:
        return None
    groups: list[list[Any]] = []  # [centre, r_lo, r_hi]
    for blk in constraints.blocks:
        for c, lo, hi in blk.shape.sampling_regions(manifold):
            c = np.asarray(c, dtype=float)
            for grp in groups:
                if grp[0].shape == c.shape and np.array_equal(grp[0], c):
                    grp[1], grp[2] = max(grp[1], lo), min(grp[2], hi)
                    break
            else:
                groups.append([c, float(lo), float(hi)])
    best: Proposal | None = None
    for c, lo, hi in groups:
        if not (math.isfinite(hi) and hi > lo >= 0.0):
            continue
        meas = float(ent.annulus_measure(lo, hi))
        if box is not None:  # a box: the annulus must lie inside it (no box rejection needed)
            flat = c.reshape(-1)
            if flat.shape != box[0].shape or not (
                (flat - hi >= box[0]).all() and (flat + hi <= box[1]).all()
            ):
                continue
            meas /= float(np.prod(box[1] - box[0]))
        if meas <= PROPOSAL_MAX_FRACTION and (best is None or meas < best.fraction):
            best = Proposal(c, lo, hi, meas)
    return best


def r_sequence_alpha(d: int) -> Array:
    """Roberts' R_d increments ``alpha_j = phi_d^-(j+1)``, ``j = 0..d-1``."""
    x = 2.0
    for _ in range(60):  # Newton on x^(d+1) - x - 1
        x -= (x ** (d + 1) - x - 1.0) / ((d + 1) * x**d - 1.0)
    return (1.0 / x) ** np.arange(1, d + 1)


@dataclass(frozen=True)
class Domain:
    """The sampled domain K: the manifold (a box on R3) times the tangent velocity ball.

    Attributes
    ----------
    manifold
        The configuration manifold.
    box
        ``(lower, upper)`` on R3, None otherwise.
    velocity_bound
        Radius of the tangent ball.
    shift
        Cranley-Patterson shift, ``(dim,)``.
    t_final
        ``None``: states only (no constraint moves; feasibility does not depend on t). A number:
        each state also gets a time ``t = t_final U_last`` (module doc).
    """

    manifold: Manifold
    box: tuple[Array, Array] | None
    velocity_bound: float
    shift: Array
    t_final: float | None = None
    proposal: AnyProposal | None = None

    @classmethod
    def from_spec(
        cls,
        spec: Any,
        manifold: Manifold,
        seed: int,
        t_final: float | None = None,
        constraints: Any = None,
    ) -> Domain:
        """The domain of ``spec.verification`` for ``seed`` (R3 box rules in :func:`r3_box`);
        ``t_final`` adds the time coordinate (moving constraints)."""
        vb = float(spec.verification.velocity_bound)
        box = None if manifold_entry(manifold).compact else r3_box(spec, manifold, constraints)
        d = manifold.cube_dim + manifold.dim + (t_final is not None)
        shift = np.random.default_rng([int(seed), 0x6765]).random(d)
        if constraints is None:
            from ..build import build_constraints  # verify may import build; never the reverse

            constraints = build_constraints(spec, manifold)
        prop = choose_proposal(manifold, box, constraints, vb)
        return cls(manifold, box, vb, shift, None if t_final is None else float(t_final), prop)

    @property
    def dim(self) -> int:
        """Dimension of the cube (``cube_dim + dim``, plus 1 with a time coordinate)."""
        return self.manifold.cube_dim + self.manifold.dim + (self.t_final is not None)

    @property
    def timed(self) -> bool:
        """The states carry a time (moving constraints)."""
        return self.t_final is not None

    def cube(self, idx: Array) -> Array:
        """The shifted R-sequence points of the indices ``idx`` in ``[0, 1)^d``."""
        idx = np.asarray(idx, dtype=np.int64)
        alpha = r_sequence_alpha(self.dim)
        # n * alpha mod 1 with the integer part removed first keeps ~1e-16 * n absolute error.
        x = self.shift + np.outer(idx.astype(float), alpha)
        return x - np.floor(x)

    def states(self, idx: Array) -> tuple[Array, Array]:
        """States ``(q, v)`` of the indices ``idx``: ``q (n, *point_shape)``, ``v (n, 3)``."""
        U = self.cube(idx)
        return self.from_cube(U)

    def timed_states(self, idx: Array) -> tuple[Array, Array, Any]:
        """``(q, v, t)`` of the indices ``idx``: ``t`` is ``(n,)`` on a timed domain, else the
        float 0.0 (rows of static constraints do not depend on t)."""
        U = self.cube(idx)
        q, v = self.from_cube(U)
        return q, v, self.times(U)

    def times(self, U: Array) -> Any:
        """The times of cube points (``t_final U_last``; 0.0 on an untimed domain)."""
        if self.t_final is None:
            return 0.0
        return self.t_final * U[:, -1]

    def from_cube(self, U: Array) -> tuple[Array, Array]:
        """Map cube points to states (``point_from_cube`` then ``tangent_from_cube``)."""
        man = self.manifold
        if self.proposal is not None:
            q = self.proposal.sample(man, U[:, : man.cube_dim])
        else:
            q = man.point_from_cube(U[:, : man.cube_dim], self.box)
        vcols = U[:, man.cube_dim : man.cube_dim + man.dim]
        vb = self.velocity_bound
        radius = vb if self.proposal is None else self.proposal.velocity_radius(vb)
        v = man.tangent_from_cube(q, vcols, radius)
        return q, v

    def volume_note(self) -> str:
        """A one-line description of K."""
        prop = self.proposal
        if isinstance(prop, SpeedProposal) and prop.inner is None:  # q as K's, v in the limit
            plain = replace(self, proposal=None).volume_note()
            return f"{plain}; {prop.note()}"
        if prop is not None:
            return f"{prop.note()}, |v| <= {self.velocity_bound:g}{self.time_note()}"
        if self.box is not None:
            lo, hi = self.box
            return (
                f"q in the box {np.round(lo, 6).tolist()}..{np.round(hi, 6).tolist()}, "
                f"|v| <= {self.velocity_bound:g}{self.time_note()}"
            )
        what = manifold_entry(self.manifold).sampling_note
        return f"q {what}, |v| <= {self.velocity_bound:g}{self.time_note()}"

    def time_note(self) -> str:
        """``", t in [0, T]"`` on a timed domain, else ``""``."""
        return "" if self.t_final is None else f", t uniform in [0, {self.t_final:g}]"


def r3_box(spec: Any, manifold: Manifold, constraints: Any = None) -> tuple[Array, Array]:
    """The sampling box of a non-compact manifold: ``verification.position_bounds`` if given,
    else the intersection of the boxes the fixed constraints bound (each shape's
    :meth:`~geocbf_spec.shapes.Shape.sampling_box`: keep-inside balls and ellipsoids,
    axis-aligned half-spaces); a :class:`UsageError` if a coordinate stays unbounded.

    ``constraints`` is the built :class:`~geocbf_spec.rows.ConstraintSet` (built from the spec
    when None)."""
    pb = spec.verification.position_bounds
    if pb is not None:
        return np.asarray(pb.lower, dtype=float), np.asarray(pb.upper, dtype=float)
    if constraints is None:
        from ..build import build_constraints  # verify may import build; build never imports us

        constraints = build_constraints(spec, manifold)
    n = int(np.prod(manifold.point_shape))
    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    for blk in constraints.blocks:
        box = blk.shape.sampling_box(manifold)
        if box is not None:
            lo = np.maximum(lo, box[0])
            hi = np.minimum(hi, box[1])
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        free = [
            a
            for a, lo_k, hi_k in zip("xyz", lo, hi, strict=False)
            if not (np.isfinite(lo_k) and np.isfinite(hi_k))
        ]
        raise UsageError(
            f"verification.position_bounds: R3 is unbounded and the constraints do not bound "
            f"{', '.join(free)} on both sides (fixed keep-inside balls and ellipsoids and "
            "axis-aligned half-spaces bound the sampling box; other shapes and moving "
            "constraints do not); set verification.position_bounds: {lower: [..], upper: [..]} "
            "in the spec"
        )
    if not (hi > lo).all():
        raise UsageError(
            "verification: the constraints that bound the sampling box do not intersect, the "
            "safe set is empty; check the constraints or set verification.position_bounds"
        )
    return lo, hi


def state_distance_matrix(
    man: Manifold,
    q1: Array,
    v1: Array,
    q2: Array,
    v2: Array,
    t1: Array | float = 0.0,
    t2: Array | float = 0.0,
) -> Array:
    """Pairwise product-metric distances (module doc) between two sets of states, ``(n1, n2)``
    (times ``t1 (n1,)``, ``t2 (n2,)`` on a timed domain; floats add nothing)."""
    dv2 = (v1 * v1).sum(-1)[:, None] + (v2 * v2).sum(-1)[None, :] - 2.0 * v1 @ v2.T
    d2 = man.pairwise_sq_distance(q1, q2) + np.maximum(dv2, 0.0)
    if np.ndim(t1) or np.ndim(t2):
        d2 = d2 + (np.reshape(t1, (-1, 1)) - np.reshape(t2, (1, -1))) ** 2
    return np.sqrt(d2)


def state_distance(man: Manifold, q1: Array, v1: Array, q2: Array, v2: Array) -> Array:
    """Elementwise product-metric distance between paired states."""
    dq = man.distance(q1, q2)
    return np.sqrt(dq**2 + ((v1 - v2) ** 2).sum(-1))
