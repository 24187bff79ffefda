"""Named limits of ``geocbf verify``: what one run may ask for, and what it refuses up front.

Every limit is checked before any work starts and its message states the limit and the estimate
(``verify`` never starts a run it cannot finish in bounded memory, and it shows the planned size
and an ETA of what it does start).
"""

from __future__ import annotations

from ..spec.models import MAX_SAMPLES

__all__ = [
    "MARGIN_BLOCK_BYTES",
    "MARGIN_BYTES_PER_CANDIDATE",
    "MARGIN_SECONDS_PER_CANDIDATE",
    "MAX_AUX_STATES",
    "MAX_CHUNK",
    "MAX_MARGIN_CANDIDATES",
    "MAX_PROBES",
    "MAX_REPLAY_CHARS",
    "MAX_SAMPLES",
    "MAX_SCHEDULER_TIMEOUT",
    "MAX_SEED",
    "MAX_SWEEP_VARIANTS",
    "MAX_WORKERS",
    "SCHEDULER_TIMEOUT",
]

MAX_SEED = 2**63 - 1
"""Largest verification seed (``0 <= seed < 2**63``; the seed is part of the shard file names)."""

MAX_MARGIN_CANDIDATES = 4000
"""Most candidate multipliers of the exact margin per state (:func:`.margin.margin_candidates`,
``l + 3 C(l,2) + 3 C(l,3) + C(l,4)`` for ``l`` constraints: 16 constraints give 3876, 17 give
4845). The vertex enumeration costs about 0.3-1 us and ``MARGIN_BYTES_PER_CANDIDATE`` bytes per
candidate and state, so beyond this one sampled state costs milliseconds and a default run
minutes to hours; refused up front until the margin scales (polynomially) in ``l``."""

MARGIN_BYTES_PER_CANDIDATE = 320
"""Peak working memory of the margin per candidate and state (measured: 114-293 bytes)."""

MARGIN_SECONDS_PER_CANDIDATE = 0.5e-6
"""Typical time of the margin per candidate and state (measured: 0.2-1.3 us), for estimates."""

MARGIN_BLOCK_BYTES = 32 * 1024 * 1024
"""The margin of a batch is computed in blocks of states whose working memory stays below this
(exact: states are independent); small blocks are also the fastest (they fit in cache)."""

MAX_PROBES = 4096
"""Most covering probes (every chunk computes a chunk x probes distance matrix)."""

MAX_AUX_STATES = 10**6
"""Most states of each auxiliary check (``lipschitz_pairs``, ``margin_pairs``, ``on_d_samples``)."""

MAX_CHUNK = 2**20
"""Largest chunk of the sampling (a chunk's states are held in memory at once)."""

MAX_WORKERS = 512
"""Most worker processes of ``--workers`` (and never more than the run has shards)."""

MAX_SWEEP_VARIANTS = 1000
"""Most variants of a sweep grid (each variant is a full verification run)."""

MAX_REPLAY_CHARS = 100_000
"""Longest ``--replay`` JSON text (a state is a few hundred characters)."""

SCHEDULER_TIMEOUT = 10.0
"""Default connect timeout (seconds) of ``--scheduler`` (``--scheduler-timeout`` sets it)."""

MAX_SCHEDULER_TIMEOUT = 3600.0
"""Largest accepted ``--scheduler-timeout`` (seconds)."""
