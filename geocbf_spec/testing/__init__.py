"""Spec-driven tests: hypothesis strategies and reusable properties built from any spec.

>>> from geocbf_spec.testing import SpecHarness, run_property
>>> H = SpecHarness.from_path("specs/paper_fig2_point_mass.yaml")  # doctest: +SKIP
>>> run_property(H, "forward_invariance")  # doctest: +SKIP

Two front ends: the pytest plugin (``pytest --geocbf-specs specs/``, see
:mod:`geocbf_spec.testing.plugin`) and ``geocbf testgen SPEC -o tests/test_<name>.py``
(:mod:`geocbf_spec.testing.testgen`). Needs the ``test`` extra (hypothesis).
"""

from .harness import Case, PropertyFailure, SpecHarness, rebuild
from .properties import PROPERTIES, TOL, Property, Tol, closed_loop
from .runner import PROFILES, property_settings, register_profiles, replay, run_property
from .strategies import SpecStrategies, unit_floats

__all__ = [
    "PROFILES",
    "PROPERTIES",
    "TOL",
    "Case",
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
