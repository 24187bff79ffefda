"""``geocbf verify``: check Proposition 2's assumptions and Remark 5 on the safe set, with evidence.

>>> import geocbf_spec as gc
>>> from geocbf_spec.verify import verify_spec
>>> spec = gc.load_spec("specs/paper_fig2_point_mass.yaml")  # doctest: +SKIP
>>> rep = verify_spec(spec, samples=20000)  # doctest: +SKIP
>>> rep.verdict, rep.to_json()["feasibility"]["min_margin"]  # doctest: +SKIP
"""

from .core import VerifySettings, recheck_state, verify_spec
from .margin import box_margin, margin_linprog, scaled_rows
from .report import EXIT_CODES, VerifyReport, report_schema, validate_report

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
