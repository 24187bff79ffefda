"""Named limits of ``geocbf verify``: what one run may ask for, and what it refuses up front.

Every limit is checked before any work starts and its message states the limit and the estimate
(``verify`` never starts a run it cannot finish in bounded memory, and it shows the planned size
and an ETA of what it does start).
"""

from __future__ import annotations

from ..spec.models import MAX_SAMPLES

__all__ = [
    "FALSIFY_ACTIVE",
    "FALSIFY_BOUNDARY_POINTS",
    "FALSIFY_DISTINCT_STATES",
    "FALSIFY_EVALUATIONS",
    "FALSIFY_FD_STEP",
    "FALSIFY_LINE_STEPS",
    "FALSIFY_MAX_ITERATIONS",
    "FALSIFY_MAX_SECONDS",
    "FALSIFY_MAX_STARTS",
    "FALSIFY_MIN_STEP",
    "FALSIFY_SECONDS_PER_STATE",
    "FALSIFY_START_STEP",
    "LISTED_CONSTRAINTS",
    "LOOP_CHATTER_REVERSALS",
    "LOOP_JUMP_FRACTION",
    "LOOP_SECONDS_INITIAL",
    "LOOP_SECONDS_SAMPLED",
    "LOOP_STATES_LISTED",
    "MARGIN_BLAND_AFTER",
    "MARGIN_BLOCK_BYTES",
    "MARGIN_BYTES_PER_CANDIDATE",
    "MARGIN_BYTES_PER_ENTRY",
    "MARGIN_CERTIFICATE_GAP",
    "MARGIN_ENUMERATION_MAX_ROWS",
    "MARGIN_PIVOTS_PER_ROW",
    "MARGIN_PIVOT_TOL",
    "MARGIN_RATIO_TIE",
    "MARGIN_REDUCED_COST_TOL",
    "MARGIN_SECONDS_PER_ENTRY_PIVOT",
    "MARGIN_SIMPLEX_BLOCK_BYTES",
    "MAX_AUX_STATES",
    "MAX_CHUNK",
    "MAX_FALSIFY_EVALUATIONS",
    "MAX_MARGIN_SECONDS_PER_STATE",
    "MAX_PROBES",
    "MAX_REPLAY_CHARS",
    "MAX_SAMPLES",
    "MAX_SCHEDULER_TIMEOUT",
    "MAX_SEED",
    "MAX_SWEEP_VARIANTS",
    "MAX_WORKERS",
    "PRODUCT_D_STREAMS",
    "PRODUCT_FALSIFY_STARTS",
    "SCHEDULER_TIMEOUT",
]

MAX_SEED = 2**63 - 1
"""Largest verification seed (``0 <= seed < 2**63``; the seed is part of the shard file names)."""

MARGIN_ENUMERATION_MAX_ROWS = 2
"""The exact margin uses the closed-form vertex enumeration (:func:`.margin.margin_candidates`,
``l + 3 C(l,2) + 3 C(l,3) + C(l,4)`` candidates per state, 3-D inputs only) up to this many
constraints, where it is 4-10x faster than the simplex and gives the earlier releases' bits (the
example specs have 1 or 2 constraints); the batched simplex (any input dimension, polynomial in
``l``, faster from 3 constraints on: ``benchmarks/bench_margin.py``) beyond."""

MAX_MARGIN_SECONDS_PER_STATE = 1.0
"""The margin of one sampled state may take at most this long by the estimate
(``MARGIN_SECONDS_PER_ENTRY_PIVOT`` per tableau entry and pivot); larger sizes are refused up
front. A 3-D input passes up to about 6000 constraints."""

MARGIN_BYTES_PER_ENTRY = 32
"""Working memory of the simplex per tableau entry and state (the tableau, its pivot update and
the compaction copies: 4 doubles)."""

MARGIN_SECONDS_PER_ENTRY_PIVOT = 5e-9
"""Typical time of the simplex per tableau entry, state and pivot (measured: 1-4 ns in batches),
for estimates."""

MARGIN_SIMPLEX_BLOCK_BYTES = 8 * 1024 * 1024
"""The simplex runs on blocks of states whose working memory stays below this (exact: every state
pivots on its own; small blocks stay in cache)."""

MARGIN_PIVOTS_PER_ROW = 20
"""Pivot budget of one state: ``MARGIN_PIVOTS_PER_ROW * (l + 2 n) + 50`` (typically it needs
fewer than ``l + 2 n``); a state still pivoting then is solved by HiGHS."""

MARGIN_BLAND_AFTER = 3
"""The simplex uses Dantzig's rule for ``MARGIN_BLAND_AFTER * (l + 2 n) + 20`` pivots, then
Bland's rule (which cannot cycle)."""

MARGIN_PIVOT_TOL = 1e-10
"""Smallest pivot element of the simplex ratio test (the rows are unit vectors, so entries of the
tableau are of order one; a smaller one is treated as zero and cannot block)."""

MARGIN_RATIO_TIE = 1e-12
"""Ratios within this relative distance of the smallest tie in the simplex ratio test; the tie
goes to the smallest label (Bland)."""

MARGIN_REDUCED_COST_TOL = 1e-12
"""A reduced cost below ``-MARGIN_REDUCED_COST_TOL`` still improves the margin (the entering
test; the multipliers it stands for sum to one)."""

MARGIN_CERTIFICATE_GAP = 1e-13
"""Every simplex margin is certified: the dual bound ``F(lambda)`` and the primal value ``P`` of
the returned ``u`` differ by at most this times the size of the terms of ``F`` (``1 + sum_i
lambda_i (|b_i| + |a_i| . max(|lo|, |hi|))``; by complementary slackness the row of ``P`` is among
them). Measured on the example specs and random unit rows up to l = 1000, n = 24: below 2e-14;
a state above it goes to HiGHS (rows of norms 1e-6 and 1e6 in one state: errors up to 3e-6,
caught)."""

MARGIN_BYTES_PER_CANDIDATE = 320
"""Peak working memory of the enumeration per candidate and state (measured: 114-293 bytes)."""

MARGIN_SECONDS_PER_CANDIDATE = 0.5e-6
"""Typical time of the enumeration per candidate and state (measured: 0.2-1.3 us)."""

MARGIN_BLOCK_BYTES = 32 * 1024 * 1024
"""The enumeration runs on blocks of states whose working memory stays below this (exact: states
are independent); small blocks are also the fastest (they fit in cache). One state's simplex
tableau must fit in it (else the size is refused)."""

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

FALSIFY_EVALUATIONS = 200_000
"""Default budget of the falsification search (:mod:`.falsify`): margin evaluations in all
(``VerifySettings.falsify_evaluations``, ``--falsify-evaluations``; 0 switches the search off).
A count, not a time, so a seed gives one report; about 1-3 s on the example specs."""

MAX_FALSIFY_EVALUATIONS = 10**8
"""Largest accepted falsification budget."""

FALSIFY_MAX_STARTS = 192
"""Most starts of the search (each kind of start gets an equal quota of its lowest margins)."""

FALSIFY_BOUNDARY_POINTS = 64
"""Points drawn on each constraint's boundary ``g_i = 0`` as candidate starts."""

FALSIFY_DISTINCT_STATES = 1e-3
"""Ends of the falsification closer than this (state distance, and time when a constraint moves)
to a reported counterexample are the same minimum and are not reported again."""

FALSIFY_MAX_ITERATIONS = 400
"""Most lock-step iterations of the search (the evaluation budget usually ends it first)."""

FALSIFY_START_STEP = 0.25
"""First (and largest) step of the search in chart units (configuration units and velocity
units: the metric of :mod:`.sampling`)."""

FALSIFY_MIN_STEP = 1e-7
"""A start whose step shrinks below this has converged."""

FALSIFY_LINE_STEPS = 6
"""Step sizes tried per iteration (halvings of the current step)."""

FALSIFY_FD_STEP = 1e-7
"""Central finite-difference step of the gradients (chart units)."""

FALSIFY_ACTIVE = 1.0
"""A constraint ``c_j`` is nearly active (the step direction is projected off its decrease) when
``c_j <= FALSIFY_ACTIVE * step * |grad c_j|``: a full step could take it to 0."""

LOOP_SECONDS_INITIAL = 2.0
"""The Lipschitz audit's closed loop from the spec's initial state runs this long (or
``simulation.t_final`` if shorter)."""

LOOP_SECONDS_SAMPLED = 0.5
"""... and each closed loop from a sampled state of C this long."""

LOOP_JUMP_FRACTION = 0.1
"""A jump of the input between consecutive steps of a closed loop: ``|du|`` above this fraction
of the widest side of the verification input box (8 N for bounds +-40 N)."""

LOOP_CHATTER_REVERSALS = 5
"""A closed loop chatters (the lipschitz check is flagged) when at least this many jumps are
followed by a jump the other way."""

LOOP_STATES_LISTED = 5
"""States listed per loop where u jumps the most (with the active sets either side)."""

FALSIFY_MAX_SECONDS = 20.0
"""The falsification budget is capped so that its estimated time (the margin cost model of the
verify plan) stays below this: a spec with many constraints gets fewer evaluations."""

FALSIFY_SECONDS_PER_STATE = 5e-6
"""Estimated time per state of the search besides the margin (rows, chart moves)."""

# ------------------------------------------------------------------ product systems
PRODUCT_FALSIFY_STARTS = 256
"""States of C the product falsification starts from (plus the sampled counterexamples)."""

PRODUCT_D_STREAMS = 1000
"""The states on the k-th component of D (in block order) come from the stream
``PRODUCT_D_STREAMS + k`` of :func:`.draws.rseq`, apart from the checks' own streams."""

LISTED_CONSTRAINTS = 8
"""Constraints listed by name in the terminal's singular-set lines (the JSON has them all)."""
