"""Verification campaigns: YAML files naming a spec, overrides, settings and the expected verdict.

```yaml
name: fig2-unequal-gamma
description: concentric spheres with unequal gamma (MATH.md 6): infeasible on a set of positive
  measure
spec: ../specs/paper_fig2_point_mass.yaml      # relative to this file
overrides:                                     # deep-merged into the spec before validation
  constraints: [...]                           # (mappings merge key by key; lists are replaced)
settings: {samples: 20000, seed: 0}            # any VerifySettings field
expect:
  verdict: fail                                # or a list: [pass, inconclusive]
  checks: {feasibility: FAIL}                  # optional, per check (a status or a list)
  counterexamples: true                        # optional: at least one (true) / none (false)
sweep: {gamma: [1, 2, 4], clf.eta: [0.5, 1]}   # optional: a grid of variants (module .sweep)
```

``geocbf verify verify/X.yaml`` runs the campaign and exits 0 when the result matches the
expectation and 1 when it does not (a campaign is a test with a known answer); the verdict itself
is in the report and its JSON.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveInt, ValidationError, field_validator

from ..errors import SpecError
from ..spec import parse_yaml, validate_spec_data
from .limits import MAX_FALSIFY_EVALUATIONS, MAX_SAMPLES, MAX_SEED

__all__ = [
    "Campaign",
    "campaign_base_data",
    "compare",
    "deep_merge",
    "is_campaign",
    "load_campaign",
    "read_input",
]

Verdict = Literal["pass", "fail", "inconclusive"]
Status = Literal["PASS", "FAIL", "INCONCLUSIVE"]
CheckName = Literal["feasibility", "singular_set", "lipschitz", "initial_state"]


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CampaignSettings(_M):
    """Verification settings of a campaign (see :class:`~geocbf_spec.verify.VerifySettings`).

    Strict: ``seed: true`` or ``samples: "100"`` are refused, not converted."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    samples: PositiveInt | None = Field(default=None, le=MAX_SAMPLES)
    seed: int | None = Field(default=None, ge=0, le=MAX_SEED)
    probes: PositiveInt | None = None
    lipschitz_pairs: int | None = Field(default=None, ge=0)
    margin_pairs: int | None = Field(default=None, ge=0)
    on_d_samples: PositiveInt | None = None
    confidence: float | None = Field(default=None, gt=0, lt=1)
    falsify_evaluations: int | None = Field(default=None, ge=0, le=MAX_FALSIFY_EVALUATIONS)

    def options(self) -> dict[str, Any]:
        """The non-null settings as keyword arguments of ``verify_spec``."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


class Expectation(_M):
    """What a campaign expects."""

    verdict: Verdict | list[Verdict]
    checks: dict[CheckName, Status | list[Status]] = Field(default_factory=dict)
    counterexamples: bool | None = None

    @field_validator("verdict")
    @classmethod
    def _nonempty(cls, v: Any) -> Any:
        if isinstance(v, list) and not v:
            raise ValueError("expected at least one verdict")
        return v

    def verdicts(self) -> list[str]:
        """The accepted verdicts."""
        return [self.verdict] if isinstance(self.verdict, str) else list(self.verdict)


class Campaign(_M):
    """A verification campaign file (module doc)."""

    name: str | None = None
    description: str = ""
    spec: str
    overrides: dict[str, Any] = Field(default_factory=dict)
    settings: CampaignSettings = Field(default_factory=CampaignSettings)
    expect: Expectation
    sweep: dict[str, list[Any]] = Field(default_factory=dict)
    """Optional grid ``{key: [values]}`` (module :mod:`.sweep`): every variant is verified and
    compared with ``expect``; the exit code is then the sweep's (0 all pass / 1 any fail / 3)."""

    @field_validator("sweep")
    @classmethod
    def _sweep_values(cls, v: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for k, vals in v.items():
            if not vals:
                raise ValueError(f"sweep.{k}: expected at least one value")
        return v


def read_input(path: str | Path, what: str = "spec or campaign") -> bytes:
    """The bytes of a spec or campaign file (:func:`geocbf_spec.spec.read_spec_bytes`: a regular
    file of bounded size, checked before reading)."""
    from ..spec import read_spec_bytes

    return read_spec_bytes(path, what)


def deep_merge(base: Any, over: Any) -> Any:
    """``over`` merged into ``base``: mappings key by key (recursively); anything else replaces."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = deep_merge(base[k], v) if k in base else copy.deepcopy(v)
        return out
    return copy.deepcopy(over)


def is_campaign(data: Any) -> bool:
    """A YAML mapping is a campaign when it has ``spec`` and ``expect`` and no ``system``."""
    return isinstance(data, dict) and "spec" in data and "expect" in data and "system" not in data


def _errors(err: ValidationError) -> str:
    parts = []
    for e in err.errors(include_url=False):
        loc = ".".join(str(x) for x in e["loc"])
        parts.append(f"{loc}: {e['msg']}" if loc else e["msg"])
    return "; ".join(parts)


def campaign_base_data(path: str | Path, camp: Campaign) -> dict[str, Any]:
    """The raw spec mapping of a campaign (its spec file with the overrides merged)."""
    spec_path = (Path(path).parent / camp.spec).resolve()
    base, _ = parse_yaml(read_input(spec_path), source=str(spec_path))
    return deep_merge(base, camp.overrides)


def load_campaign(path: str | Path, data: Any = None) -> tuple[Campaign, Any, str]:
    """Load a campaign and build its spec (overrides merged, then the full spec validation).

    Returns
    -------
    campaign, spec, spec_source
        The spec source reads ``"<spec file> + overrides of <campaign>"``.

    Raises
    ------
    SpecError
        The campaign is malformed (unknown keys, bad values, missing spec file) or the merged
        spec is invalid.
    """
    path = Path(path)
    if data is None:
        data, _ = parse_yaml(read_input(path), source=str(path))
    try:
        camp = Campaign.model_validate(data)
    except ValidationError as err:
        raise SpecError(f"{path}: invalid campaign: {_errors(err)}", file=str(path)) from None
    spec_path = (path.parent / camp.spec).resolve()
    if not spec_path.exists():
        raise SpecError(
            f"{path}: spec: the spec file {camp.spec} (resolved to {spec_path}) does not exist; "
            "paths are relative to the campaign file",
            path="spec",
            file=str(path),
        )
    base, _ = parse_yaml(read_input(spec_path), source=str(spec_path))
    merged = deep_merge(base, camp.overrides)
    from ..build import initial_state_problems

    # the spec as the user can open it from here (the campaign's path is relative to the file)
    shown = str(camp.spec) if Path(camp.spec).is_absolute() else os.path.relpath(spec_path)
    if shown.startswith(os.pardir):  # outside the working directory: the absolute path
        shown = str(spec_path)
    source = f"{shown} + overrides of {path}" if camp.overrides else shown
    spec = validate_spec_data(merged, source=source, validators=(initial_state_problems,))
    return camp, spec, source


def compare(camp: Campaign, report: Any, path: str | Path) -> dict[str, Any]:
    """Compare a report with the campaign's expectation; the ``campaign`` block of the report."""
    exp = camp.expect
    mismatches = []
    if report.verdict not in exp.verdicts():
        mismatches.append(f"verdict {report.verdict} not in {exp.verdicts()}")
    checks = report.checks
    for name, want in exp.checks.items():
        allowed = [want] if isinstance(want, str) else list(want)
        if checks[name] not in allowed:
            mismatches.append(f"{name} {checks[name]} not in {allowed}")
    n_ce = len(report.counterexamples)
    if exp.counterexamples is True and n_ce == 0:
        mismatches.append("expected counterexamples, found none")
    if exp.counterexamples is False and n_ce:
        mismatches.append(f"expected no counterexample, found {n_ce}")
    return {
        "name": camp.name or Path(path).stem,
        "file": str(path),
        "description": camp.description,
        "expected_verdicts": exp.verdicts(),
        "expected_checks": {
            k: [v] if isinstance(v, str) else list(v) for k, v in exp.checks.items()
        },
        "matches": not mismatches,
        "mismatches": mismatches,
    }
