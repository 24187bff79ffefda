"""Typed model of the verification report: the one source of its JSON Schema.

:func:`geocbf_spec.verify.verify_spec` checks the report it produces against
:class:`VerifyReportModel` (and :meth:`~geocbf_spec.verify.VerifyReport.write` checks it again
before writing, after the CLI or a sweep added its ``campaign`` / ``sweep`` block), so the shipped
``schemas/verify_report.schema.json`` -- generated from this model by :func:`report_json_schema`
-- cannot drift from what is written. Regenerate the shipped file with::

    python -m geocbf_spec.verify.report_model          # write it
    python -m geocbf_spec.verify.report_model --check  # exit 1 if it is stale

Every model is frozen and forbids unknown keys. The report is validated as the JSON it is
written as, read back by :mod:`json` (strict types: a JSON integer is a number, nothing else is
coerced). A key the report may leave out is *absent*, never ``null``, unless its description
says it can be null.
"""

from __future__ import annotations

import json
import sys
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic.json_schema import GenerateJsonSchema

from .. import manifolds as _registered  # noqa: F401  (every built-in manifold registers itself)
from ..manifolds import registry as _registry

if TYPE_CHECKING:
    ManifoldName = str
else:  # the registered names, not a second list of them
    ManifoldName = Literal[_registry.names()]

__all__ = [
    "SCHEMA_DIALECT",
    "SCHEMA_ID",
    "VerifyReportModel",
    "check_report_data",
    "report_json_schema",
    "schema_text",
]

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_ID = "https://geocbf/verify_report.schema.json"
SCHEMA_FILE = "schemas/verify_report.schema.json"
"""Path of the shipped schema inside the package."""
_MODULE = "geocbf_spec.verify.report_model"

Status = Literal["PASS", "FAIL", "INCONCLUSIVE"]
Verdict = Literal["pass", "fail", "inconclusive"]
CheckName = Literal["feasibility", "singular_set", "lipschitz", "initial_state"]
Count = Annotated[int, Field(ge=0)]
Positive = Annotated[int, Field(ge=1)]
Fraction = Annotated[float, Field(ge=0, le=1)]
Point = list[float] | list[list[float]]
"""A configuration: a vector (R3, S2) or the rows of a matrix (SO3)."""


# --------------------------------------------------------------------------- absent-only keys
def _absent_schema(schema: dict[str, Any]) -> None:
    """Schema of a key that may be absent but is never null: drop the null branch and default."""
    alts = [a for a in schema.pop("anyOf", []) if a != {"type": "null"}]
    if len(alts) == 1:
        schema.update(alts[0])
    elif alts:
        schema["anyOf"] = alts
    schema.pop("default", None)


def _absent_or_null_schema(schema: dict[str, Any]) -> None:
    """Schema of a key that may be absent or null: only the default goes (absent is not null)."""
    schema.pop("default", None)


def absent(description: str) -> Any:
    """A key the report may leave out; when present it is not null."""
    return Field(default=None, description=description, json_schema_extra=_absent_schema)


def absent_or_null(description: str) -> Any:
    """A key the report may leave out or set to null."""
    return Field(default=None, description=description, json_schema_extra=_absent_or_null_schema)


def _d(description: str, **kw: Any) -> Any:
    """A required field."""
    return Field(description=description, **kw)


class _Block(BaseModel):
    """Frozen, extra="forbid", strict base of every block of the report."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    @model_validator(mode="after")
    def _absent_is_not_null(self) -> _Block:
        for name in self.model_fields_set:
            field = type(self).model_fields[name]
            if field.json_schema_extra is _absent_schema and getattr(self, name) is None:
                raise ValueError(f"{name}: leave the key out rather than null")
        return self


# --------------------------------------------------------------------------------- blocks
class SpecBlock(_Block):
    """The verified spec."""

    name: str = _d("The spec's name.")
    source: str | None = _d("The spec file (null for a spec given in Python).")
    manifold: ManifoldName = _d("The configuration manifold Q (a registered manifold name).")
    constraints: list[str] = _d("Names of the CBF constraints, in row order.")
    controller: str = _d("The controller kind of the spec.")


class SettingsBlock(_Block):
    """Settings of the run (spec ``verification`` block and overrides)."""

    samples: Positive = _d("States drawn from the domain K.")
    seed: Count = _d("Seed of the low-discrepancy shift.")
    probes: Count = _d("Probe states estimating the covering radius.")
    lipschitz_pairs: Count = _d("Base states of the controller's Lipschitz audit.")
    margin_pairs: Count = _d("Base states of the margin's Lipschitz estimate.")
    on_d_samples: Count = _d("States drawn on each component of the singular set D.")
    rhos: list[float] = _d("Perturbation radii of the Lipschitz checks.")
    taus: list[float] = _d("Thresholds of the near-D fractions; the first excludes D.")
    confidence: float = _d("Confidence of the statistical bound, in (0, 1).", gt=0, lt=1)
    chunk: Positive = _d("Fixed chunk size of the sampling.")
    velocity_bound: float = _d("Radius of the velocity ball of K.")
    falsify_evaluations: Count | None = absent(
        "Budget of the falsification search (margin evaluations; 0: off)."
    )
    closed_loops: Count | None = absent("Closed loops of the Lipschitz audit (0: off).")


class InputBox(_Block):
    """The input box of the verification."""

    lower: list[float] = _d("Lower bound of u, per component.")
    upper: list[float] = _d("Upper bound of u, per component.")
    source: str = _d("Where the box comes from (spec bounds or the verification default).")


class DomainBlock(_Block):
    """The sampled domain K and the covering of C within it."""

    description: str = _d("K in words.")
    sampling: str = _d("How the states are drawn.")
    drawn: Count = _d("States drawn from K.")
    accepted: Count = _d("Drawn states in C.")
    acceptance_ratio: Fraction = _d("accepted / drawn (0 if nothing was drawn).")
    effective_sample_size: float | None = absent(
        "Kish effective sample size of the accepted states (equal weights: their number)."
    )
    weights: str | None = absent("How the accepted states are weighted.")
    proposal: str | None = absent(
        "The region the configurations are drawn in when verify samples inside C."
    )
    proposal_fraction: Fraction | None = absent("Its share of K's configurations.")
    input_box: InputBox = _d("The input box.")
    metric: str = _d("The state metric of the covering radius and the Lipschitz ratios.")
    covering_radius: float | None = _d("Covering radius of the samples in C (null: unknown).")
    covering_probes: Count = _d("Probe states used for the covering radius.")


class CheckSummary(_Block):
    """Status and one-line summary of a check."""

    status: Status = _d("Outcome of the check.")
    summary: str = _d("One line on why.")


class ChecksBlock(_Block):
    """Status of every check."""

    feasibility: CheckSummary = _d("QP feasibility on C.")
    singular_set: CheckSummary = _d("The singular set D (Prop. 2 (ii)).")
    lipschitz: CheckSummary = _d("Lipschitz continuity of the control law.")
    initial_state: CheckSummary = _d("The initial state is in the interior of C.")


class State(_Block):
    """A state (q, v) at time t."""

    q: Point = _d("Configuration.")
    v: list[float] = _d("Velocity.", min_length=1)
    t: float = _d("Time.")


class Counterexample(State):
    """A re-checked state where the hard QP is infeasible."""

    margin: float = _d("Exact margin (< 0: infeasible), input units of unit-scaled rows.", lt=0)
    binding_rows: list[str] = _d("Constraints binding at the margin's optimum.")
    where: str = _d("Where the state was found.")
    distance_to_D: float | None = _d("Configuration distance to D_CBF (null: not finite).")
    phi0_norm: list[float] = _d("|phi0_i| of every row.")
    g: list[float] = _d("g_i of every row.")
    h: list[float] = _d("h_i of every row.")
    linprog_margin: float | None = _d("Margin re-computed by HiGHS linprog (null: not solved).")
    linprog_note: str | None = absent("Why linprog could not solve this state.")
    qp_status: str | None = absent("Status of the QP backend's solve at this state.")
    qp_feasible: bool | None = absent_or_null("Whether the QP backend found it feasible.")
    index: Count | None = absent("Index of the sampled state (feasibility counterexamples).")


class Clusters(_Block):
    """Infeasible states binned by their distance to D."""

    what: str = _d("What is binned.")
    edges: list[float | None] = _d("Bin edges (null: infinite).")
    counts: list[Count] = _d("Infeasible states per bin.")
    min_distance_to_D: float | None = _d("Smallest distance to D of an infeasible state.")
    max_distance_to_D: float | None = _d("Largest distance to D of an infeasible state.")


class MarginSlope(_Block):
    """Largest finite-difference slope of the capped margin at one radius."""

    rho: float = _d("Perturbation radius.")
    pairs: Count = _d("Pairs compared.")
    max_slope: float = _d("Largest slope.", ge=0)


class MarginLipschitz(_Block):
    """Estimate of the margin's Lipschitz constant away from D."""

    estimate: float | None = _d("Largest observed slope (null: no pairs).")
    cap: float | None = absent_or_null("Cap of the margin (null: none).")
    per_rho: list[MarginSlope] = _d("Slopes per radius.")
    pairs: Count = _d("Pairs compared in all.")


class FalsificationBlock(_Block):
    """The local search for a negative margin on K cap C run before the verdict."""

    budget_evaluations: Count = _d("Budget: margin evaluations in all.")
    budget_note: str | None = absent("Why the budget is below the requested one (time cap).")
    method: str = _d("How the search moves (charts, constraints kept).")
    start_kinds: dict[str, Count] = _d("Candidate starts per kind (before the choice).")
    starts: Count = _d("Starts searched from.")
    iterations: Count = _d("Lock-step iterations.")
    evaluations: Count = _d("Margin evaluations done.")
    converged: Count = _d("Starts whose step shrank to the minimum.")
    found: Count = _d("Starts that reached a negative margin.")
    counterexamples: list[Counterexample] = _d(
        "Distinct re-checked states of negative margin it reached, worst first (also the "
        "feasibility block's counterexamples when the sampling found none)."
    )
    min_margin: float | None = _d("Smallest margin reached (null: nothing searched).")
    min_margin_start: float | None = absent("Smallest margin among the starts.")
    min_state: State | None = absent("The state of the smallest margin reached.")
    summary: str = _d("One line on the result.")


class FeasibilityBlock(_Block):
    """QP feasibility over the sampled states of C."""

    samples: Count = _d("States of C checked.")
    drawn: Count = _d("States drawn from K.")
    infeasible: Count = _d("States of C where the hard QP is infeasible.")
    infeasible_fraction: Fraction = _d("infeasible / samples.")
    marginal: Count = _d("States with a margin within the audit tolerance of 0.")
    min_margin: float | None = _d("Smallest margin (null: no states).")
    min_margin_away_from_D: float | None = _d("Smallest margin outside the tau-neighbourhood.")
    margin_note: str = _d("What the margin is.")
    binding_rows: dict[str, Count] = _d("Per constraint: infeasible states where it binds.")
    clusters: Clusters = _d("Infeasible states by distance to D.")
    counterexamples: list[Counterexample] = _d("Worst infeasible states, worst first.")
    margin_lipschitz: MarginLipschitz = _d("The margin's Lipschitz estimate.")
    worst_t: float | None = absent(
        "Time of the state of smallest margin (a constraint moves: states carry a time)."
    )
    falsification: FalsificationBlock | None = absent(
        "The falsification search (absent: switched off or no constraints)."
    )
    status: Status = _d("Outcome of the check.")
    summary: str = _d("One line on why.")


class NearD(_Block):
    """Fraction of the drawn states near a singular set, per threshold."""

    row: str = _d("The constraint (or CLF).")
    set: str = _d("The singular set.")
    tau: list[float] = _d("Thresholds.")
    count: list[Count] = _d("Drawn states with |phi0_i| < tau (|psi0| < tau for D_CLF).")
    fraction: list[Fraction] = _d("count / drawn.")
    exponent_fit: float | None = _d("Least-squares exponent of fraction vs tau (null: too few).")
    exponent_hill: float | None = _d("Hill estimate of the exponent (null: too few values).")
    expected_codimension: int | None = _d(
        "Codimension of the set (the expected exponent; the smallest of its components'); null: "
        "the constraint's D is empty (e.g. a halfspace)."
    )
    min_norm: float | None = _d("Smallest norm seen.")


class Component(_Block):
    """States drawn on a component of the singular set."""

    set: str = _d("The singular set.")
    component: str = _d("The component.")
    samples: Count = _d("States drawn on it.")
    in_C: Count = _d("Of those, states in C.")
    meets_C: bool = _d("The component meets C.")
    meets_boundary_of_C: bool = _d("The component meets the boundary of C.")
    infeasible: Count = _d("States in C where the hard QP is infeasible.")
    min_margin: float | None = _d("Smallest margin in C (null: none in C).")
    max_psi0_norm: float | None = absent_or_null("Largest |psi0| (D_CLF only).")
    speed_limit: float | None = absent(
        "Speed above which the hard row fails on this component for every input (a keep-inside "
        "ball's centre: sqrt(mu (gamma b)^3)); only where the shape has a closed form."
    )
    speed_limit_note: str | None = absent("The speed limit explained.")
    shape: str | None = absent(
        "The constraint's shape (written for sets beyond the paper's fixed balls)."
    )
    codimension: Positive | None = absent(
        "Codimension of the component (in Q; of the velocity part for a relative-degree-1 shape)."
    )
    expected_in_C: bool | None = absent_or_null(
        "The shape's own claim that the component lies in C (null: it depends on t)."
    )
    worst_t: float | None = absent("Time of the state of smallest margin (moving constraints).")


class DComponentName(_Block):
    """A component of a constraint's singular set."""

    component: str = _d("Its label.")
    codimension: Positive = _d("Its codimension.")


class PerConstraintD(_Block):
    """The singular set of one constraint: its shape, components and the hard QP there."""

    constraint: str = _d("The constraint.")
    shape: str = _d("Its shape.")
    moving: bool = _d("The constraint depends on t (D moves; sampled at drawn times).")
    components: list[DComponentName] = _d("Components of D_CBF,i (empty: D is empty).")
    D_empty: bool = _d("D_CBF,i is empty.")
    D_meets_C: bool = _d("Some sampled state of D_CBF,i is in C.")
    D_meets_boundary_of_C: bool = _d("D_CBF,i meets the boundary of C.")
    qp_feasible_on_D: bool = _d("The hard QP is feasible at every sampled state of D in C.")
    samples: Count = _d("States sampled on D_CBF,i (velocities up to velocity_bound).")


class SingularSetBlock(_Block):
    """The singular set D (Prop. 2 (ii)) and the QP on it."""

    near_D: list[NearD] = _d("Near-D fractions and scaling exponents, per row.")
    near_D_note: str = _d("What the near-D figures are.")
    components: list[Component] = _d("Per component of D: states drawn on it.")
    per_constraint: list[PerConstraintD] | None = absent(
        "Per constraint: shape, D's components and the QP there (sets beyond fixed balls)."
    )
    D_meets_C: bool = _d("D_CBF meets C.")
    D_meets_boundary_of_C: bool = _d("D_CBF meets the boundary of C.")
    D_CLF_meets_boundary_of_C: bool = _d("D_CLF meets the boundary of C.")
    infeasible_on_D: Count = _d("States on D in C where the hard QP is infeasible.")
    qp_feasible_on_D: bool = _d("No infeasible state on D.")
    counterexamples: list[Counterexample] = _d("Infeasible states on D, worst first.")
    status: Status = _d("Outcome of the check.")
    summary: str = _d("One line on why.")


class RhoRatios(_Block):
    """Ratios |du| / d of the controller at one perturbation radius."""

    rho: float = _d("Perturbation radius.")
    pairs: Count = _d("Pairs compared.")
    max_ratio: float | None = _d("Largest ratio (null: no pairs).")
    median_ratio: float | None = _d("Median ratio (null: no pairs).")


class WorstPair(_Block):
    """A pair of states with a large ratio |du| / d."""

    rho: float = _d("Perturbation radius.")
    ratio: float = _d("|u(x') - u(x)| / d(x, x').")
    x: State = _d("The base state.")
    x_prime: State = _d("The perturbed state.")
    distance: float = _d("d(x, x').")
    status: list[str] = _d("Controller statuses at x and x'.")


class JumpProbe(_Block):
    """Bisection of a pair's perturbation path looking for a jump of u."""

    rho: float = _d("Perturbation radius.")
    initial_change: float = _d("|du| over the whole path.")
    final_change: float = _d("|du| over the last interval.")
    final_distance: float = _d("Length of the last interval.")
    statuses: list[str] = _d("Controller statuses at the ends of the last interval.")
    x: State = _d("Start of the last interval.")
    x_prime: State = _d("End of the last interval.")
    jump: bool = _d("A jump is confirmed.")


class SwitchKinds(_Block):
    """Active-set switches by kind."""

    cbf: Count = _d("Only CBF rows entered or left the active set.")
    bound: Count = _d("Only input-bound rows entered or left.")
    bound_cbf: Count = _d("Both: an input-bound row and a CBF row traded places.")


class SwitchState(_Block):
    """A step of a closed loop where u jumps (the largest first)."""

    x: State = _d("The state before the step.")
    du: float = _d("|u_{k+1} - u_k|.", ge=0)
    ratio: float | None = _d("|du| / d(x_k, x_{k+1}) (null: not finite).")
    active_before: list[str] = _d("Active rows at x_k (CBF names, u[j] bounds).")
    active_after: list[str] = _d("Active rows at x_{k+1}.")
    switch: Literal["none", "cbf", "bound", "bound_cbf"] = _d("How the active set changed.")


class ClosedLoop(_Block):
    """One short closed loop of the controller."""

    start: str = _d("Where it starts (the spec's initial state or a state of C).")
    seconds: float = _d("Simulated time.", ge=0)
    steps: Count = _d("Recorded steps.")
    max_ratio: float | None = _d("Largest |du| / |dx| between consecutive steps (null: none).")
    max_jump: float = _d("Largest |du| between consecutive steps.", ge=0)
    jumps: Count = _d("Steps with |du| above the jump threshold.")
    reversals: Count = _d("Jumps followed by a jump the other way.")
    switches: Count = _d("Steps where the active set changes.")
    switch_kinds: SwitchKinds = _d("The switches by kind.")
    statuses: dict[str, Count] = _d("Controller statuses along the loop.")
    switch_states: list[SwitchState] = _d("The steps of the largest jumps.")
    chatter: bool = _d("The loop chatters (reversals at or above the limit).")
    note: str | None = absent("Why the loop was not simulated.")


class ClosedLoops(_Block):
    """Closed loops of the Lipschitz audit (the controller as it runs)."""

    what: str = _d("What is measured.")
    jump_threshold: float = _d("|du| above this between steps is a jump.", ge=0)
    dt: float = _d("Integration step.", gt=0)
    max_ratio: float | None = _d("Largest |du| / |dx| over every loop (null: none).")
    loops: list[ClosedLoop] = _d("The loops.")


class LipschitzBlock(_Block):
    """Finite-difference audit of the control law's Lipschitz continuity.

    Only ``controller``, ``backend``, ``times``, ``pairs``, ``status`` and ``summary`` are
    written when there are no states in C to audit.
    """

    controller: str = _d("The audited controller kind.")
    backend: str = _d("Its QP backend.")
    times: str = _d("How the times of the pairs are chosen.")
    pairs: Count = _d("Pairs compared.")
    base_states: Count | None = absent("Base states of the pairs.")
    per_rho: list[RhoRatios] | None = absent("Ratios per radius.")
    slope: float | None = absent_or_null("Slope of log(max ratio) vs log(rho).")
    slope_note: str | None = absent("How to read the slope.")
    licq_margin: float | None = absent_or_null("Smallest singular value of the active rows.")
    licq_states_with_active_rows: Count | None = absent("States with active rows.")
    licq_failures: Count | None = absent("States whose active rows are nearly dependent.")
    active_set_switches: Count | None = absent(
        "Pairs whose active sets (CBF and input-bound rows) differ."
    )
    switch_kinds: SwitchKinds | None = absent("The pairs' switches by kind.")
    statuses: dict[str, Count] | None = absent("Controller statuses seen, with counts.")
    worst_pairs: list[WorstPair] | None = absent("Pairs with the largest ratios.")
    ratio_spread: float | None = absent("Largest over smallest max ratio over rho.")
    jump_probes: list[JumpProbe] | None = absent("Bisections of the worst pairs.")
    jumps_confirmed: Count | None = absent("Confirmed jumps.")
    closed_loops: ClosedLoops | None = absent("Short closed loops of the controller.")
    flagged: list[Literal["chatter"]] | None = absent("Warnings raised (chatter along a loop).")
    status: Status = _d("Outcome of the check.")
    summary: str = _d("One line on why.")


class InitialStateBlock(_Block):
    """The initial state of the spec."""

    q: Point = _d("Initial configuration.")
    v: list[float] = _d("Initial velocity.", min_length=1)
    manifold_residual: float = _d("Distance of the state from the manifold.")
    g: list[float] | None = absent("g_i of every row (absent without constraints).")
    h: list[float] | None = absent("h_i of every row (absent without constraints).")
    min_g: float | None = _d("Smallest g_i (null: no constraints).")
    min_h: float | None = _d("Smallest h_i (null: no constraints).")
    on_manifold: bool = _d("The residual is within tolerance.")
    in_interior: bool = _d("min h > 0 and min g >= 0.")
    status: Literal["PASS", "FAIL"] = _d("Outcome of the check.")
    summary: str = _d("One line on why.")


class CertifyLevel(_Block):
    """One refinement depth of the branch and bound."""

    depth: Count = _d("Refinement depth (splits from the chart boxes).")
    cells: Count = _d("Cells evaluated at this depth.")
    undecided_after: Count = _d("Cells left undecided (split) at this depth.")
    certified_fraction: Fraction = _d("Certified share of the chart volume so far.")
    undecided_fraction: float = _d("Undecided share of the chart volume after it.", ge=0)


class CertifyCell(_Block):
    """An undecided cell: its chart, volume, centre state and coordinate widths."""

    chart: str = _d("The chart's name.")
    volume: float = _d("Chart-coordinate volume.", ge=0)
    q: Point = _d("Configuration at the centre.")
    v: list[float] = _d("Velocity at the centre.")
    widths: list[float] = _d("Widths of the cell's coordinates.")


class BranchAndBoundBlock(_Block):
    """The interval branch-and-bound certificate (``verify --certify``)."""

    status: Literal["PASS", "FAIL", "INCONCLUSIVE", "NOT_CERTIFIABLE"] = _d(
        "Certified, refuted, budget spent, or not certifiable here."
    )
    summary: str = _d("One line on why.")
    budget_cells: Positive = _d("The cell budget.")
    eps_D: float = _d("Radius of the excludable neighbourhood N_eps(D).", ge=0)
    elapsed_s: float = _d("Wall time, seconds.", ge=0)
    charts: list[str] | None = absent("Charts of the cover.")
    chart_volume: float | None = absent("Total chart-coordinate volume.")
    volume_note: str | None = absent("The measure of the volumes.")
    cells_evaluated: Count | None = absent("Cells evaluated.")
    max_depth: Count | None = absent("Deepest refinement reached.")
    counts: dict[str, Count] | None = absent("Cells per outcome.")
    volumes: dict[str, float] | None = absent("Chart volume per outcome.")
    levels: list[CertifyLevel] | None = absent("Per-depth refinement record.")
    cells_per_s: float | None = absent_or_null("Throughput (null: no time).")
    largest_undecided: list[CertifyCell] | None = absent("Largest undecided cells.")
    budget_estimate: int | None = absent_or_null(
        "Cells likely needed to close (null: the refinement does not close at its rate)."
    )


class CertificateBlock(_Block):
    """What the feasibility evidence proves: a certificate or a statistical bound."""

    statistical: str = _d("The statistical statement.")
    fraction_upper_bound: Fraction = _d("Upper bound of the infeasible fraction of C.")
    confidence: float = _d("Confidence of the bound.", gt=0, lt=1)
    L: float | None = _d("Estimated Lipschitz constant of the margin (null: none).")
    L_source: str = _d("Where L comes from.")
    covering_radius: float | None = _d("Covering radius r (null: unknown).")
    min_margin_away_from_D: float | None = _d("Smallest margin away from D.")
    tau: float = _d("Radius of the excluded neighbourhood of D.")
    bound: float | None = _d("min margin - L r (null: not computed).")
    assumptions: list[str] = _d("Assumptions of the certificate.", min_length=1)
    kind: Literal["certified", "statistical"] = _d("Certified or only statistical.")
    statement: str = _d("The conclusion in words.")
    branch_and_bound: BranchAndBoundBlock | None = absent(
        "The interval branch-and-bound certificate (verify --certify)."
    )


class RunBlock(_Block):
    """How the run was executed (does not change the results)."""

    workers: Positive = _d("Requested worker processes.")
    elapsed_s: float = _d("Wall time of the verification, seconds.", ge=0)
    feasibility_s: float = _d("Wall time of the feasibility sampling, seconds.", ge=0)
    feasibility_samples_per_s: float | None = _d("Drawn states per second (null: no time).")
    falsification_s: float | None = absent("Wall time of the falsification search, seconds.")
    shards: Positive = _d("Shards of the sampling.")
    shards_resumed: Count = _d("Shards reused from the shard folder.")
    shard_samples: Positive = _d("States per shard.")
    run_key: str = _d("Key of the run's shards.")
    executor: Literal["serial", "processes", "dask"] = _d("How the shards were run.")
    processes: Positive | None = absent("Processes that ran shards.")
    shard_dir: str | None = absent("Folder of the stored shards.")


class CampaignBlock(_Block):
    """The campaign's expectation and whether the report matches it (``verify CAMPAIGN``)."""

    name: str = _d("The campaign's name.")
    file: str = _d("The campaign file.")
    description: str = _d("The campaign's description.")
    expected_verdicts: list[Verdict] = _d("Accepted verdicts.", min_length=1)
    expected_checks: dict[CheckName, list[Status]] = _d("Accepted statuses per check.")
    matches: bool = _d("The report meets the expectation.")
    mismatches: list[str] = _d("Every unmet expectation.")


class SweepBlock(_Block):
    """The variant of a parameter sweep this report is of (``verify --sweep``)."""

    variant: Count = _d("Index of the variant.")
    parameters: dict[str, Any] = _d("The variant's parameter values.")


_FAIL_RULE: dict[str, Any] = {
    "if": {"properties": {"verdict": {"const": "fail"}}},
    "then": {
        "anyOf": [
            {
                "properties": {
                    "checks": {
                        "properties": {
                            "initial_state": {"properties": {"status": {"const": "FAIL"}}}
                        }
                    }
                }
            },
            {"properties": {"feasibility": {"properties": {"counterexamples": {"minItems": 1}}}}},
            {"properties": {"singular_set": {"properties": {"counterexamples": {"minItems": 1}}}}},
        ]
    },
}
"""A fail verdict needs a failed initial state or a counterexample (checked by the model too)."""


_DESCRIPTION = (
    "The JSON report of `geocbf verify` (SPEC.md 'Outputs the CLI promises'). A negative margin "
    "means infeasible; margins are in input units of unit-scaled rows."
)


class VerifyReportModel(_Block):
    """The JSON report of ``geocbf verify`` (the schema's description: :data:`_DESCRIPTION`)."""

    model_config = ConfigDict(
        title="geocbf verify report",
        json_schema_extra={"description": _DESCRIPTION, "allOf": [_FAIL_RULE]},
    )

    schema_version: Literal[1] = _d("Version of this schema.")
    verdict: Verdict = _d("The verdict (exit code 0 / 1 / 3).")
    verdict_rule: str = _d("How the verdict follows from the checks.")
    spec: SpecBlock = _d("The verified spec.")
    settings: SettingsBlock = _d("Settings of the run.")
    domain: DomainBlock = _d("The sampled domain.")
    checks: ChecksBlock = _d("Status of every check.")
    feasibility: FeasibilityBlock = _d("QP feasibility on C.")
    singular_set: SingularSetBlock = _d("The singular set D.")
    lipschitz: LipschitzBlock = _d("Lipschitz audit of the control law.")
    initial_state: InitialStateBlock = _d("The initial state.")
    certificate: CertificateBlock = _d("The feasibility certificate or bound.")
    run: RunBlock = _d("How the run was executed.")
    campaign: CampaignBlock | None = absent("Campaign expectation (verify CAMPAIGN).")
    sweep: SweepBlock | None = absent("Sweep variant (verify --sweep).")

    @field_validator("schema_version", mode="before")
    @classmethod
    def _not_a_bool(cls, v: Any) -> Any:
        if isinstance(v, bool):  # Literal[1] alone would take true
            raise ValueError("schema_version must be the integer 1")
        return v

    @model_validator(mode="after")
    def _fail_has_evidence(self) -> VerifyReportModel:
        if self.verdict == "fail" and not (
            self.checks.initial_state.status == "FAIL"
            or self.feasibility.counterexamples
            or self.singular_set.counterexamples
        ):
            raise ValueError("verdict fail without a failed initial state or a counterexample")
        return self


# --------------------------------------------------------------------------------- schema
class _NoFieldTitles(GenerateJsonSchema):
    """Pydantic's generator without the per-field titles (the descriptions say it)."""

    def field_title_should_be_set(self, schema: Any) -> bool:
        return False


def report_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a report, generated from :class:`VerifyReportModel`."""
    body = VerifyReportModel.model_json_schema(schema_generator=_NoFieldTitles)
    return {"$schema": SCHEMA_DIALECT, "$id": SCHEMA_ID, **body}


def schema_text() -> str:
    """The shipped file's text: :func:`report_json_schema` as indented JSON."""
    return json.dumps(report_json_schema(), indent=2) + "\n"


def check_report_data(text: str) -> VerifyReportModel:
    """Validate a report's JSON text against the model; raise ``pydantic.ValidationError``.

    The text is parsed by :mod:`json` (as a reader of the file would) and the values validated
    strictly: pydantic's own JSON parser refuses the ``\\udcXX`` escapes of a file name that is
    not UTF-8, which :func:`json.dumps` writes and :func:`json.loads` reads back.
    """
    return VerifyReportModel.model_validate(json.loads(text))


def _shipped_path() -> Path:
    return Path(str(resources.files("geocbf_spec").joinpath(SCHEMA_FILE)))


def main(argv: list[str] | None = None) -> int:
    """Write the shipped schema (``--check``: exit 1 if it differs from the generated one)."""
    args = sys.argv[1:] if argv is None else argv
    path = _shipped_path()
    text = schema_text()
    if args == ["--check"]:
        same = path.is_file() and path.read_text() == text
        print(f"{path}: {'up to date' if same else 'stale; run python -m ' + _MODULE}")
        return 0 if same else 1
    if args:
        print("usage: python -m geocbf_spec.verify.report_model [--check]", file=sys.stderr)
        return 2
    path.write_text(text)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
