"""The settings of a verification run (:class:`VerifySettings`) and the checks of their
types (integers that are not bools, finite reals)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import UsageError
from ..textsafe import shown_value as _shown
from .limits import FALSIFY_EVALUATIONS

__all__ = ["VerifySettings", "is_finite_real", "is_int"]


@dataclass(frozen=True)
class VerifySettings:
    """Settings of a verification run (defaults from ``spec.verification`` where it has them).

    Attributes
    ----------
    samples
        Number of states drawn from K (those in C are checked: ``feasibility.samples``).
    seed
        Seed of the Cranley-Patterson shifts.
    workers
        Processes over deterministic index chunks (identical reports for any value).
    probes
        Probe states (in C) for the covering-radius estimate.
    lipschitz_pairs
        Base states of the controller Lipschitz audit (each perturbed at every rho).
    margin_pairs
        Base states of the margin Lipschitz estimate (vectorised).
    on_d_samples
        States drawn on each component of D.
    rhos
        Perturbation distances of the Lipschitz audits.
    taus
        Thresholds of the near-D fractions; ``taus[0]`` is the certificate's neighbourhood.
    confidence
        Confidence ``1 - beta`` of the statistical statement.
    max_counterexamples
        Counterexamples listed (the worst first).
    chunk
        Fixed chunk size of the sampling (part of the definition of a run: keep it fixed).
    shard_chunks
        Chunks per shard (the unit of parallel work, progress and resume; any value gives the
        same report).
    tail
        Smallest ``|phi0|``/``|psi0|`` values kept for the scaling-exponent estimate.
    lipschitz_safety
        Factor applied to the largest observed margin slope to obtain ``L``.
    falsify_evaluations
        Budget (margin evaluations) of the falsification search before the verdict
        (:mod:`.falsify`); 0 switches it off.
    closed_loops
        Closed loops simulated by the Lipschitz audit (the first from the spec's initial state,
        the others from states of C); 0 switches them off.
    """

    samples: int
    seed: int
    workers: int = 1
    probes: int = 256
    lipschitz_pairs: int = 60
    margin_pairs: int = 2000
    on_d_samples: int = 1000
    rhos: tuple[float, ...] = (1e-2, 1e-3, 1e-4)
    taus: tuple[float, ...] = (1e-1, 1e-2, 1e-3)
    confidence: float = 0.95
    max_counterexamples: int = 10
    chunk: int = 8192
    shard_chunks: int = 4
    tail: int = 64
    lipschitz_safety: float = 2.0
    falsify_evaluations: int = FALSIFY_EVALUATIONS
    closed_loops: int = 3

    def validate(self) -> VerifySettings:
        """Raise :class:`UsageError` on impossible settings (wrong types too); return self."""
        from .limits import (
            MAX_AUX_STATES,
            MAX_CHUNK,
            MAX_FALSIFY_EVALUATIONS,
            MAX_PROBES,
            MAX_SAMPLES,
            MAX_SEED,
            MAX_WORKERS,
        )

        ints = [
            ("samples", 1, MAX_SAMPLES),
            ("seed", 0, MAX_SEED),
            ("workers", 1, MAX_WORKERS),
            ("probes", 1, MAX_PROBES),
            ("lipschitz_pairs", 0, MAX_AUX_STATES),
            ("margin_pairs", 0, MAX_AUX_STATES),
            ("on_d_samples", 1, MAX_AUX_STATES),
            ("max_counterexamples", 0, 10**4),
            ("chunk", 16, MAX_CHUNK),
            ("shard_chunks", 1, 10**6),
            ("tail", 1, 10**5),
            ("falsify_evaluations", 0, MAX_FALSIFY_EVALUATIONS),
            ("closed_loops", 0, 64),
        ]
        for name, lo, hi in ints:
            x = getattr(self, name)
            if not is_int(x) or not lo <= x <= hi:
                raise UsageError(
                    f"verify settings: {name} must be an integer in [{lo}, {_big(hi)}], got "
                    f"{_shown(x)}"
                )
        reals = [
            ("confidence", _is_real(self.confidence) and 0.0 < self.confidence < 1.0, "in (0, 1)"),
            (
                "lipschitz_safety",
                _is_real(self.lipschitz_safety) and 1.0 <= self.lipschitz_safety < 1e6,
                "in [1, 1e6)",
            ),
        ]
        for name, seq, least in (("rhos", self.rhos, 2), ("taus", self.taus, 1)):
            ok = isinstance(seq, tuple | list) and len(seq) >= least and len(seq) <= 100
            ok = ok and all(_is_real(r) and 0.0 < r < 1e12 for r in seq)
            reals.append((name, ok, f"{least}+ (at most 100) positive finite numbers"))
        for name, ok, what in reals:
            if not ok:
                raise UsageError(
                    f"verify settings: {name} must be {what}, got {_shown(getattr(self, name))}"
                )
        return self


def is_int(x: Any) -> bool:
    """An integer, not a bool (numpy integers count)."""
    return isinstance(x, numbers.Integral) and not isinstance(x, bool | np.bool_)


def is_finite_real(x: Any) -> bool:
    """A finite real number, not a bool (what a replayed state entry must be)."""
    if not isinstance(x, numbers.Real) or isinstance(x, bool | np.bool_):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:  # an int beyond the float range
        return False


_is_real = is_finite_real


def _big(n: int) -> str:
    return f"2**{n.bit_length()} - 1" if n > 10**12 and (n + 1) & n == 0 else f"{n:g}"
