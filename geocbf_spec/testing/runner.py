"""Run a property under hypothesis, and replay one case.

Hypothesis profiles (:func:`register_profiles`): ``geocbf-ci`` (fast, derandomised, no example
database: the same cases on every run) and ``geocbf-thorough`` (many more cases). Select one
with pytest's ``--hypothesis-profile``; without one, the properties run with ``geocbf-ci``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, Phase, event, given, settings

from .harness import Case, SpecHarness
from .properties import PROPERTIES, TOL, Property, Tol

__all__ = [
    "PROFILES",
    "property_settings",
    "register_profiles",
    "replay",
    "run_property",
]

_SUPPRESS = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
_PHASES = [Phase.explicit, Phase.reuse, Phase.generate, Phase.target, Phase.shrink]  # no explain

PROFILES: dict[str, dict[str, Any]] = {
    "geocbf-ci": {
        "max_examples": 20,
        "deadline": None,
        "derandomize": True,
        "database": None,
        "suppress_health_check": _SUPPRESS,
        "print_blob": False,
        "report_multiple_bugs": False,
        "phases": _PHASES,
    },
    "geocbf-thorough": {
        "max_examples": 400,
        "deadline": None,
        "report_multiple_bugs": False,
        "phases": _PHASES,
        "suppress_health_check": _SUPPRESS,
    },
}


def register_profiles() -> None:
    """Register the geocbf profiles unless a profile of that name already exists (idempotent;
    a user's own definition, e.g. in a conftest, wins)."""
    for name, kw in PROFILES.items():
        try:
            settings.get_profile(name)
        except Exception:  # hypothesis raises InvalidArgument for unknown profiles
            settings.register_profile(name, **kw)


def _active_profile() -> str:
    name = settings.get_current_profile_name()  # public since hypothesis 6.121 (we need 6.170)
    return str(name or "default")


def _by_name(prop: str) -> Property:
    """A property by name: a single-body one, else a product one
    (:data:`~geocbf_spec.testing.product.PRODUCT_PROPERTIES`)."""
    if prop in PROPERTIES:
        return PROPERTIES[prop]
    from .product import PRODUCT_PROPERTIES

    return PRODUCT_PROPERTIES[prop]


def property_settings(prop: str | Property, base: settings | None = None) -> settings:
    """Settings for one property: ``base`` (default: the loaded profile, or ``geocbf-ci`` when
    hypothesis' own default profile is active), with the example count divided by the
    property's cost and the deadline / slow-data health checks off."""
    register_profiles()
    p = _by_name(prop) if isinstance(prop, str) else prop
    if base is None:
        name = _active_profile()
        base = settings.get_profile("geocbf-ci") if name == "default" else settings.default
    assert base is not None
    n = max(3, round(base.max_examples / p.cost))
    return settings(
        base,
        max_examples=n,
        deadline=None,
        report_multiple_bugs=False,
        suppress_health_check=list(base.suppress_health_check) + _SUPPRESS,
    )


def run_property(
    harness: SpecHarness,
    prop: str | Property,
    settings_: settings | None = None,
    *,
    tol: Tol = TOL,
    strategy: Any = None,
    require_applicable: bool = True,
) -> dict[str, int]:
    """Run one property over its strategy with hypothesis (shrinking on failure).

    ``tol`` replaces the properties' tolerances and horizons (:class:`Tol`); ``strategy``
    replaces the property's strategy of cases (e.g. a narrower one, to shrink faster).

    Raises
    ------
    PropertyFailure
        The shrunk counterexample's replayable report (hypothesis also prints the
        "Falsifying example").
    AssertionError
        When ``require_applicable`` and no drawn case was applicable (a vacuous run).

    Returns
    -------
    dict
        ``{"examples": n, "applicable": k}``.
    """
    p = harness.properties[prop] if isinstance(prop, str) else prop
    s = settings_ if settings_ is not None else property_settings(p)
    counts = {"examples": 0, "applicable": 0}
    if strategy is None:
        strategy = p.strategy(harness)

    # why the cases did not apply, for the vacuous-run message; counted around the property's
    # check, so that ``check`` below (whose source seeds hypothesis' draws) stays as it is
    reasons: dict[str, int] = {}
    own = p.check

    def counted(*args: Any, **kw: Any) -> str | None:
        why = own(*args, **kw)
        if why is not None:
            reasons[why] = reasons.get(why, 0) + 1
        return why

    p = dataclasses.replace(p, check=counted)

    def check(case: Case) -> None:
        counts["examples"] += 1
        why = p.check(harness, case, tol)
        if why is None:
            counts["applicable"] += 1
        else:
            event(f"not applicable: {why}")

    safe = "".join(ch if ch.isalnum() else "_" for ch in harness.name)
    check.__name__ = check.__qualname__ = f"{p.name}__{safe}"
    given(case=strategy)(s(check))()
    phases = s.phases
    if (
        require_applicable
        and Phase.generate in phases
        and counts["examples"] >= 5
        and counts["applicable"] == 0
    ):
        why, k = max(reasons.items(), key=lambda kv: kv[1]) if reasons else ("?", 0)
        raise AssertionError(
            f"geocbf property {p.name!r} checked nothing on spec {harness.name!r}: it did not "
            f"apply to any of the {counts['examples']} states drawn from the spec (most often: "
            f"{why}; {k} times). The property does not fit this spec as written: deselect it "
            "(--geocbf-properties, or -k), or change the spec so that it applies; with a "
            "strategy of your own (strategy=...), widen it"
        )
    return counts


def replay(
    spec_path: str | Path,
    prop: str,
    *,
    t: float,
    q: Any,
    v: Any,
    params: dict[str, Any] | None = None,
) -> str | None:
    """Re-run ``prop`` on one case of the spec at ``spec_path`` (as printed by a failure).

    Returns what the check returned (None: it held); raises its PropertyFailure otherwise.
    """
    harness = SpecHarness.from_path(spec_path)  # a ProductHarness for a product spec
    return harness.properties[prop].check(harness, Case.from_kwargs(t, q, v, params))
