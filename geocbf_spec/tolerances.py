"""Named numerical tolerances, in one place.

Geometry (membership of the manifold), spec validation, solver acceptance and the verifier's audit
are kept apart: loosening one never silently loosens another.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    """Tolerances used across geocbf (all absolute unless stated)."""

    # --- spec validation (SPEC.md) ---
    unit_vector: float = 1e-9
    """S2 points in a spec: ``| |q| - 1 |`` allowed (never renormalised)."""
    tangent: float = 1e-9
    """S2 initial velocity: ``|q . v|`` allowed."""
    rotation: float = 1e-6
    """Rotation matrices in a spec: ``||R^T R - I||_F`` and ``|det R - 1|`` allowed."""

    # --- states entering the controller / simulator ---
    state_manifold: float = 1e-6
    """Manifold residual accepted for a state passed to ``step``/``evaluate`` (drift)."""

    # --- geometry kernels ---
    small_angle: float = 1e-4
    """Below this angle, exp on SO3 uses Taylor series (no 0/0)."""

    # --- QP ---
    degenerate_row: float = 1e-10
    """A constraint row whose u-coefficients have norm below this is treated as a point of D."""
    qp_residual: float = 1e-7
    """Accepted primal residual of a QP solution (per unit-normalised row)."""
    qp_optimality: float = 1e-6
    """Accepted KKT stationarity residual (relative)."""
    clf_degenerate: float = 1e-12
    """``psi0^T H^-1 psi0`` below this is numerically zero (clf_min_norm)."""

    # --- verification audit (geocbf verify) ---
    audit_margin: float = 1e-9
    """A sampled state is infeasible when its exact margin (unit-scaled rows, input units) is
    below ``-audit_margin``; ``|m| <= audit_margin`` is counted as marginal, not as a failure."""
    audit_active_bound: float = 1e-7
    """Lipschitz audit: an input bound is active when ``|u_j - bound_j| <= audit_active_bound``."""
    audit_licq: float = 1e-6
    """Lipschitz audit: LICQ fails when the smallest singular value of the active rows is below."""

    # --- simulation / outputs ---
    safe_g: float = 1e-9
    """``summary.safe`` means every ``min_g >= -safe_g``."""
    diverged_manifold: float = 1e-3
    """A simulation stops as diverged when the manifold error of its state exceeds this."""
    diverged_speed: float = 1e6
    """... or when the speed ``|v|`` exceeds this."""
    relaxed_delta: float = 1e-9
    """An ``optimal`` QP step whose CLF slack ``delta`` exceeds this is shown as relaxed in
    animations (the CLF row used its slack: V decreases more slowly than the CLF rate asks)."""

    # --- simulate summary flags (relative: no units assumed) ---
    stall_window: float = 0.1
    """Stall check: the last ``stall_window`` fraction of the recorded time is the window over
    which V must be stationary."""
    stall_converged: float = 1e-2
    """Tracking converged when the final V is at most this fraction of the largest V of the run."""
    stall_stationary: float = 0.05
    """V is stationary when it changes by at most this fraction of its final value over the
    window."""
    stall_active: float = 0.05
    """A constraint is active at the end when its final g is at most this fraction of its largest
    g in the run."""
    fallback_flag: float = 0.5
    """A run is flagged as mostly fallbacks when more than this fraction of its steps are."""
    input_jump_flag: float = 0.01
    """A run is flagged for input jumps when more than this fraction of its steps jump."""
    input_jump: float = 0.1
    """Default jump threshold: this fraction of the input box's widest component (else of the
    run's widest input range)."""


DEFAULT = Tolerances()

# --- branch-and-bound certificate (geocbf verify --certify) ---
CERTIFY_EPS_D = 0.05
"""Radius (geodesic, configuration) of the neighbourhood N_eps(D) of D_CBF that ``--certify``
may exclude (cells wholly inside it are not certified, and their volume is reported)."""
CERTIFY_PLOT_FLOOR = 1e-9
"""Smallest volume share drawn on the log axis of ``certify_levels.png`` (0 is drawn there)."""
CERTIFY_CELLS = 200_000
"""Default cell budget of ``--certify`` (cells evaluated; ``--cells`` sets it)."""
MAX_CERTIFY_CELLS = 100_000_000
"""Largest ``--cells`` accepted."""
CERTIFY_BATCH = 4096
"""Cells evaluated per vectorised batch (bounds the working memory)."""
CERTIFY_DUAL = True
"""``--certify`` also tries the fixed candidate inputs on the interval duals' mean-value form
before the affine input policy (off: the affine policy alone decides)."""
CERTIFY_LARGEST = 5
"""Largest undecided cells listed in an INCONCLUSIVE certificate."""
CERTIFY_ASPECT = 4.0
"""Split rule's aspect cap: a cell whose chosen split coordinate is this many times thinner
(relative to the chart's extents) than its widest coordinate is split along the widest."""

PRODUCT_VERIFY_PAD = 1.0
"""Metres added on every side of the box around the free bodies' initial and reference positions
that ``geocbf verify`` samples the positions of a product in (a product spec has no
``verification.position_bounds``)."""

# --- sampling inside C (geocbf verify; geocbf_spec.shapes.Shape.sampling_sets) ---
SAMPLING_SET_PAD = 1e-9
"""Relative outward pad of a computed sampling set (a box bound, a cone's angle, an ellipsoid's
level): the set must contain every configuration of the safe set, so rounding may only make it
larger; a larger set only costs a few more rejected draws."""
