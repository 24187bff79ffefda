"""``geocbf verify``: check Proposition 2's assumptions and Remark 5 on the safe set, with evidence.

>>> import geocbf_spec as gc
>>> from geocbf_spec.verify import verify_spec
>>> spec = gc.load_spec("specs/paper_fig2_point_mass.yaml")  # doctest: +SKIP
>>> rep = verify_spec(spec, samples=20000)  # doctest: +SKIP
>>> rep.verdict, rep.to_json()["feasibility"]["min_margin"]  # doctest: +SKIP
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_exports

if TYPE_CHECKING:
    from .core import VerifySettings, recheck_state, verify_spec
    from .margin import box_margin, margin_linprog, scaled_rows
    from .report import EXIT_CODES, VerifyReport, report_schema, validate_report

# The names below are imported on first use (PEP 562), as the package's own: building the
# ``geocbf`` parser imports ``verify.cli``, and so this package, for every command (``--help``,
# a mistyped option), which must not pay for numba and scipy (tests/test_cli_startup.py).
_EXPORTS = {
    "VerifySettings": "core",
    "recheck_state": "core",
    "verify_spec": "core",
    "box_margin": "margin",
    "margin_linprog": "margin",
    "scaled_rows": "margin",
    "EXIT_CODES": "report",
    "VerifyReport": "report",
    "report_schema": "report",
    "validate_report": "report",
}

__all__ = [
    "EXIT_CODES",
    "VerifyReport",
    "VerifySettings",
    "box_margin",
    "margin_linprog",
    "recheck_state",
    "report_schema",
    "scaled_rows",
    "validate_report",
    "verify_spec",
]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
