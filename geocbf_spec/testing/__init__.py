"""Spec-driven tests: hypothesis strategies and reusable properties built from any spec.

>>> from geocbf_spec.testing import SpecHarness, run_property
>>> H = SpecHarness.from_path("specs/paper_fig2_point_mass.yaml")  # doctest: +SKIP
>>> run_property(H, "forward_invariance")  # doctest: +SKIP

Two front ends: the pytest plugin (``pytest --geocbf-specs specs/``, see
:mod:`geocbf_spec.testing.plugin`) and ``geocbf testgen SPEC -o tests/test_<name>.py``
(:mod:`geocbf_spec.testing.testgen`). Needs the ``test`` extra (hypothesis).

The names below are imported lazily: the pytest plugin lives in this package and is loaded by
every pytest run, which must not pay for hypothesis and the strategies unless they are used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_exports

if TYPE_CHECKING:
    from .harness import Case, PropertyFailure, SpecHarness, rebuild
    from .product import PRODUCT_PROPERTIES, ProductHarness, ProductStrategies
    from .properties import PROPERTIES, TOL, Property, Tol, closed_loop
    from .runner import PROFILES, property_settings, register_profiles, replay, run_property
    from .strategies import SpecStrategies, unit_floats

_EXPORTS = {
    "Case": "harness",
    "PropertyFailure": "harness",
    "SpecHarness": "harness",
    "rebuild": "harness",
    "PRODUCT_PROPERTIES": "product",
    "ProductHarness": "product",
    "ProductStrategies": "product",
    "PROPERTIES": "properties",
    "TOL": "properties",
    "Property": "properties",
    "Tol": "properties",
    "closed_loop": "properties",
    "PROFILES": "runner",
    "property_settings": "runner",
    "register_profiles": "runner",
    "replay": "runner",
    "run_property": "runner",
    "SpecStrategies": "strategies",
    "unit_floats": "strategies",
}

__all__ = [
    "PRODUCT_PROPERTIES",
    "PROFILES",
    "PROPERTIES",
    "TOL",
    "Case",
    "ProductHarness",
    "ProductStrategies",
    "Property",
    "PropertyFailure",
    "SpecHarness",
    "SpecStrategies",
    "Tol",
    "closed_loop",
    "property_settings",
    "rebuild",
    "register_profiles",
    "replay",
    "run_property",
    "unit_floats",
]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
