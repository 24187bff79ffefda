"""mkdocs hook: fill the generated reference pages at build time (nothing generated is committed).

A page containing a marker line gets the generated text in its place:

* ``<!-- geocbf:spec-reference -->``: every spec key, from the pydantic models and
  ``geocbf_spec/spec/fielddocs.py`` (:func:`geocbf_spec.spec.fielddocs.spec_reference_markdown`);
* ``<!-- geocbf:cli-reference -->``: the ``--help`` of ``geocbf`` and of every subcommand, from
  the argparse parser of ``geocbf_spec/cli.py`` (:func:`cli_markdown`);
* ``<!-- geocbf:verify-report-reference -->``: every key of the ``geocbf verify`` JSON report,
  from the field descriptions of ``geocbf_spec/verify/report_model.py``
  (:func:`verify_report_markdown`).

This module imports nothing from mkdocs, so ``tests/test_docs.py`` can call it without mkdocs.
"""

from __future__ import annotations

from typing import Any

SPEC_MARKER = "<!-- geocbf:spec-reference -->"
REPORT_MARKER = "<!-- geocbf:verify-report-reference -->"
CLI_MARKER = "<!-- geocbf:cli-reference -->"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _type_name(annotation: Any) -> str:
    text = getattr(annotation, "__name__", None) or str(annotation)
    return text.replace("typing.", "").replace("geocbf_spec.verify.report_model.", "")


def verify_report_markdown() -> str:
    """One table per block of the verify report: key, type, description (from the model)."""
    from pydantic import BaseModel

    from geocbf_spec.verify.report_model import VerifyReportModel

    out: list[str] = []
    seen: set[type] = set()
    todo: list[tuple[type[BaseModel], str]] = [(VerifyReportModel, "(top level)")]
    while todo:
        cls, where = todo.pop(0)
        if cls in seen:
            continue
        seen.add(cls)
        doc = " ".join((cls.__doc__ or "").strip().split("\n\n", 1)[0].split())
        out += [f"### {cls.__name__}", "", _cell(doc.replace("``", "`")), "", f"Key: `{where}`", ""]
        out += ["| key | type | description |", "|---|---|---|"]
        for name, info in cls.model_fields.items():
            out.append(
                f"| `{name}` | {_cell(_type_name(info.annotation))} | "
                f"{_cell(info.description or '')} |"
            )
            for sub in _submodels(info.annotation):
                todo.append((sub, f"{where}.{name}" if where != "(top level)" else name))
        out.append("")
    return "\n".join(out)


def _submodels(annotation: Any) -> list[type]:
    """The pydantic models inside an annotation (``X``, ``X | None``, ``list[X]``, ...)."""
    from typing import get_args

    from pydantic import BaseModel

    found: list[type] = []
    stack = [annotation]
    while stack:
        a = stack.pop()
        if isinstance(a, type) and issubclass(a, BaseModel):
            found.append(a)
        else:
            stack.extend(get_args(a))
    return found


def cli_markdown() -> str:
    """``geocbf --help`` and each subcommand's ``--help``, as text blocks (80 columns)."""
    import argparse
    import os

    from geocbf_spec.cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "80"  # argparse wraps to the terminal width: fix it
    try:
        parser = build_parser()
        out = ["## geocbf", "", "```text", parser.format_help().rstrip(), "```", ""]
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    out += [
                        f"## geocbf {name}",
                        "",
                        "```text",
                        sub.format_help().rstrip(),
                        "```",
                        "",
                    ]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(out)


def render(markdown: str) -> str:
    """Replace the marker lines of a page by the generated references."""
    if SPEC_MARKER in markdown:
        from geocbf_spec.spec.fielddocs import spec_reference_markdown

        markdown = markdown.replace(SPEC_MARKER, spec_reference_markdown())
    if CLI_MARKER in markdown:
        markdown = markdown.replace(CLI_MARKER, cli_markdown())
    if REPORT_MARKER in markdown:
        markdown = markdown.replace(REPORT_MARKER, verify_report_markdown())
    return markdown


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    """mkdocs event: called for every page's markdown source before it is rendered."""
    return render(markdown)
