"""The verification report: JSON data (checked against its typed model) and its text form.

The JSON Schema shipped in ``schemas/verify_report.schema.json`` is generated from the typed model
(:mod:`.report_model`); the report is checked against that model where it is produced and again
before it is written.
"""

from __future__ import annotations

import copy
import json
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

from ..io import json_text, write_text
from ..textsafe import for_terminal

__all__ = ["EXIT_CODES", "VerifyReport", "report_schema", "validate_report"]

EXIT_CODES = {"pass": 0, "fail": 1, "inconclusive": 3}
"""SPEC.md exit codes of a verdict."""
REPORT_COUNTEREXAMPLES_SHOWN = 5
"""Counterexamples printed in the text report (the JSON report keeps every one listed)."""


def report_schema() -> dict[str, Any]:
    """The JSON Schema of a verification report (``schemas/verify_report.schema.json``)."""
    text = resources.files("geocbf_spec").joinpath("schemas/verify_report.schema.json").read_text()
    return json.loads(text)


def validate_report(data: dict[str, Any]) -> None:
    """Raise ``jsonschema.ValidationError`` if ``data`` does not follow the shipped report schema.

    (The producer checks its reports against the typed model instead: :meth:`VerifyReport.check`.)
    """
    from jsonschema.exceptions import best_match

    # what jsonschema.validate does, with the schema checked and the validator built once per
    # process (checking the schema was 95 % of a call: 0.13 s -> 0.006 s a report)
    error = best_match(_report_validator().iter_errors(data))
    if error is not None:
        raise error


@lru_cache(maxsize=1)
def _report_validator() -> Any:
    """The validator of :func:`report_schema` (its schema checked first, as
    ``jsonschema.validate`` does)."""
    from jsonschema.validators import validator_for

    schema = report_schema()
    cls = validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _fmt(x: Any, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec)


class VerifyReport:
    """Result of :func:`geocbf_spec.verify.verify_spec`.

    Attributes
    ----------
    data
        The JSON-ready report (see ``verify_report.schema.json``).
    """

    def __init__(self, data: dict[str, Any]) -> None:
        self.data = data

    @property
    def verdict(self) -> str:
        """``"pass"``, ``"fail"`` or ``"inconclusive"``."""
        return self.data["verdict"]

    @property
    def exit_code(self) -> int:
        """SPEC.md exit code of the verdict (0 / 1 / 3)."""
        return EXIT_CODES[self.verdict]

    @property
    def checks(self) -> dict[str, str]:
        """Status of every check (``PASS`` / ``FAIL`` / ``INCONCLUSIVE``)."""
        return {k: v["status"] for k, v in self.data["checks"].items()}

    @property
    def counterexamples(self) -> list[dict[str, Any]]:
        """Every reported counterexample (feasibility, on D, initial state)."""
        out = list(self.data["feasibility"]["counterexamples"])
        out += self.data["singular_set"]["counterexamples"]
        return out

    def check(self) -> VerifyReport:
        """Check the JSON data against the typed model (:mod:`.report_model`); return self.

        Raises ``pydantic.ValidationError`` (a bug of geocbf, not of the input) when the data does
        not follow the model: a key the model does not know, a missing key or a wrong type. A
        NaN passes where the model sets no bound; writing refuses it (``io.write_json``).
        """
        from .report_model import check_report_data  # lazy: keeps `python -m` of it clean

        check_report_data(json_text(self.data, allow_nan=True))
        return self

    def to_json(self) -> dict[str, Any]:
        """A deep copy of the JSON data."""
        return copy.deepcopy(self.data)

    def write(self, path: str | Path) -> None:
        """Write the report as JSON (atomically), after checking it against the typed model."""
        from .report_model import check_report_data

        text = json_text(self.data)
        check_report_data(text)
        write_text(Path(path), text + "\n")

    def text(self, replay: str | None = None) -> str:
        """The readable report: a line per check, the worst counterexamples, the verdict.

        Parameters
        ----------
        replay
            Command prefix for replaying a state, e.g. ``"geocbf verify SPEC --replay"``; the
            state's JSON is appended in single quotes.

        Text from the spec or the campaign (names, file names) is shown with its control
        characters escaped (:func:`geocbf_spec.textsafe.for_terminal`): one line stays one line.
        """
        d = self.data
        dom = d["domain"]
        lines = [
            f"verify {for_terminal(repr(d['spec']['name']))} on {d['spec']['manifold']} "
            f"({d['spec']['source'] or '<spec>'})",
            f"domain      {dom['description']}; drawn {dom['drawn']}, in C {dom['accepted']} "
            f"(acceptance {dom['acceptance_ratio']:.3f}"
            + (
                f", ESS {dom['effective_sample_size']:.0f}"
                if "effective_sample_size" in dom
                else ""
            )
            + (
                f", sampled inside C: {dom['proposal_fraction']:.3g} of K"
                if "proposal" in dom
                else ""
            )
            + "), covering radius "
            f"{_fmt(dom['covering_radius'])}; input box {dom['input_box']['source']}",
        ]
        for name in ("feasibility", "singular_set", "lipschitz", "initial_state"):
            c = d["checks"][name]
            lines.append(f"{c['status']:<13}{name:<15}{c['summary']}")
        f = d["feasibility"]
        if f["infeasible"]:
            cl = f["clusters"]
            lines.append(
                "             infeasible states: distance to D in "
                f"[{_fmt(cl['min_distance_to_D'])}, "
                f"{_fmt(cl['max_distance_to_D'])}]; binding rows {f['binding_rows']}"
                + (f"; worst at t = {f['worst_t']:.4g}" if "worst_t" in f else "")
            )
        if "falsification" in f:
            lines.append(f"             falsification: {f['falsification']['summary']}")
        sing = d["singular_set"]
        for pc in sing.get("per_constraint", []):
            parts = ", ".join(
                f"{c['component']} (codim {c['codimension']})" for c in pc["components"]
            )
            moving = " (moving)" if pc["moving"] else ""
            lines.append(
                f"             {pc['constraint']}: {pc['shape']}{moving}, D = "
                f"{parts or 'empty'}; meets C {pc['D_meets_C']}, meets boundary "
                f"{pc['D_meets_boundary_of_C']}, QP feasible on D {pc['qp_feasible_on_D']}"
            )
        for comp in sing["components"]:
            extra = ""
            if "speed_limit" in comp:
                extra = f", speed limit {comp['speed_limit']:.4g}"
            if "worst_t" in comp:
                extra += f", worst at t = {comp['worst_t']:.4g}"
            lines.append(
                f"             {comp['set']} ({comp['component']}): {comp['in_C']}/"
                f"{comp['samples']} in C, meets boundary {comp['meets_boundary_of_C']}, "
                f"infeasible {comp['infeasible']}{extra}"
            )
        near = ", ".join(
            f"{n['set']} {_fmt(n['exponent_hill'], '.2f')} (codim {n['expected_codimension']})"
            for n in sing["near_D"]
            if n["expected_codimension"] is not None
        )
        lines.append(f"             near-D scaling exponents: {near}")
        lip = d["lipschitz"]
        if "per_rho" in lip:
            lines.append(
                "             ratios "
                + ", ".join(f"rho={p['rho']:g}: max {_fmt(p['max_ratio'])}" for p in lip["per_rho"])
                + f"; LICQ margin {_fmt(lip.get('licq_margin'))}, switches "
                f"{lip.get('active_set_switches')}"
            )
        for lp in lip.get("closed_loops", {}).get("loops", []):
            lines.append(
                f"             closed loop from the {lp['start']} ({lp['seconds']:g} s): max "
                f"|du|/|dx| {_fmt(lp['max_ratio'])}, {lp['jumps']} jumps, {lp['reversals']} "
                f"reversals, {lp['switches']} switches" + (" -- CHATTER" if lp["chatter"] else "")
            )
            if lp["chatter"]:
                for ss in lp["switch_states"][:3]:
                    lines.append(
                        f"               |du| {ss['du']:.4g} at t = {ss['x']['t']:.4g}, "
                        f"{ss['active_before']} -> {ss['active_after']}: "
                        + json.dumps({"q": ss["x"]["q"], "v": ss["x"]["v"], "t": ss["x"]["t"]})
                    )
        cert = d["certificate"]
        lines.append(f"certificate  {cert['statement']}")
        if cert["kind"] == "certified":
            lines.append("             assumptions:")
            lines.extend(f"               - {a}" for a in cert["assumptions"])
        ces = self.counterexamples
        if ces:
            shown = min(len(ces), REPORT_COUNTEREXAMPLES_SHOWN)
            if len(ces) > shown:
                lines.append(
                    f"worst counterexamples ({shown} shown of the {len(ces)} listed in the JSON "
                    "report):"
                )
            else:
                lines.append(f"worst counterexamples ({shown} listed):")
            for ce in ces[:shown]:
                lines.append(
                    f"  margin {ce['margin']:.4g} (linprog {_fmt(ce.get('linprog_margin'))}, QP "
                    f"{ce.get('qp_status')}) {ce['where']}, distance to D "
                    f"{_fmt(ce['distance_to_D'])}, rows {ce['binding_rows']}"
                )
                state = json.dumps({"q": ce["q"], "v": ce["v"], "t": ce["t"]})
                lines.append(f"    replay: {replay} '{state}'" if replay else f"    state: {state}")
        camp = d.get("campaign")
        verdict_line = f"verdict: {d['verdict'].upper()}"
        lines.append(verdict_line)
        if camp:
            lines.append(
                f"campaign {for_terminal(camp['name'])}: expected "
                f"{'/'.join(camp['expected_verdicts'])}, got "
                f"{d['verdict']} -- {'MATCHES' if camp['matches'] else 'DOES NOT MATCH'}"
                + ("" if not camp["mismatches"] else f" ({'; '.join(camp['mismatches'])})")
            )
        return "\n".join(for_terminal(line, None) for line in lines)
