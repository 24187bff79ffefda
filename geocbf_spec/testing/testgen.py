"""``geocbf testgen``: write a readable pytest module of property tests for one spec.

The module imports the properties of :mod:`geocbf_spec.testing.properties`, builds the spec's
harness once at import, and has one hypothesis test per property (settings from the active
hypothesis profile, ``geocbf-ci`` by default). It is written atomically and never overwrites an
existing file unless ``force`` is given.
"""

from __future__ import annotations

import os
import re
import textwrap
from pathlib import Path

from ..errors import UsageError

__all__ = ["default_output", "render_module", "write_module"]


def _properties(product: bool = False) -> dict:
    try:
        from .product import PRODUCT_PROPERTIES
        from .properties import PROPERTIES
    except ImportError as exc:  # hypothesis is a test dependency
        raise UsageError(
            f"testgen needs the test dependencies ({exc.name} is missing); "
            "install them with: pip install 'geocbf[test]'"
        ) from None
    return PRODUCT_PROPERTIES if product else PROPERTIES


MAX_IDENT_LENGTH = 60
"""Longest ``<name>`` part of a default output file ``test_<name>.py`` (file names stay far below
the 255-byte limit of common file systems)."""


def _ident(text: str) -> str:
    """``text`` as a safe module-name part: ASCII ``[a-z0-9_]``, no separators or dots, bounded."""
    s = re.sub(r"[^a-z0-9]+", "_", text.strip().lower())[:MAX_IDENT_LENGTH].strip("_")
    return s or "spec"


def default_output(spec_path: str | Path) -> Path:
    """``tests/test_<spec file stem>.py`` (the stem made an ASCII identifier, see ``_ident``)."""
    return Path("tests") / f"test_{_ident(Path(spec_path).stem)}.py"


def _literal(text: str) -> str:
    """``text`` as a Python string literal in pure ASCII (``ascii()``: quotes, backslashes, line
    breaks, NUL, bidirectional controls and every non-ASCII character are escapes).

    Double-quoted (the project's style) when the text has no double quote: ``ascii`` then
    single-quotes only text without any quote, whose escapes are the same in both forms.
    """
    text = str(text)
    lit = ascii(text)
    if lit.startswith("'") and '"' not in text:
        lit = f'"{lit[1:-1]}"'
    return lit


def _docstring(text: str) -> str:
    """A docstring of geocbf's own, triple-quoted when that is exactly the text (plain ASCII, no
    backslash, no quote at the end, no triple quote), else as :func:`_literal`."""
    if re.fullmatch(r"[ -~\n]*", text) and "\\" not in text and '"""' not in text:
        if not text.endswith('"'):
            return f'"""{text}"""'
    return _literal(text)


DOC_WIDTH = 90
"""Width of a generated test's docstring text: with the 4-space indent and the quotes, the
lines stay within 100 columns."""


def _wrapped(text: str) -> str:
    """``text`` wrapped at word boundaries for a docstring indented 4 spaces (whole sentences:
    nothing is cut), never inside a ````code```` span."""
    keep = "\x00"  # a space inside a code span: not a break point
    parts = text.split("``")
    joined = "``".join(p.replace(" ", keep) if k % 2 else p for k, p in enumerate(parts))
    out = textwrap.fill(joined, width=DOC_WIDTH, subsequent_indent="    ")
    return out.replace(keep, " ")


def _code_name(text: str) -> str:
    """A name of geocbf's own (property, check function) spliced as code: checked, not trusted."""
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", text):
        raise UsageError(f"testgen: {text!r} is not a plain Python identifier")
    return text


_DOC_SINGLE = (
    "Each test draws cases (states in C, near each constraint's boundary, near the singular",
    "set D of each constraint shape, times along the reference: moving shapes are sampled",
    "where they are at t) from strategies built from the spec and checks one property of",
    "geocbf_spec.testing.properties. A failure prints the shrunk case with t, q, v as lists",
    "and a one-line replay command. More cases: --hypothesis-profile geocbf-thorough.",
)
_DOC_PRODUCT = (
    "A product system: each test draws cases (states per body, stacked in body order; states",
    "in C, on each constraint's boundary, anywhere; times along the reference) from strategies",
    "built from the spec and checks one property of",
    "geocbf_spec.testing.product.PRODUCT_PROPERTIES. A failure prints the shrunk case with t,",
    "q, v as stacked lists and a one-line replay command. More cases:",
    "--hypothesis-profile geocbf-thorough.",
)
"""The generated module's docstring paragraph (geocbf's own text, never the spec's)."""


def render_module(
    spec_path: str | Path,
    out_path: str | Path,
    name: str,
    properties: list[str] | None = None,
    shapes: tuple[str, ...] = (),
    product: bool = False,
) -> str:
    """The source of the generated module (spec referenced relative to the module's folder).

    Nothing taken from the spec or its path is spliced into code, comments or docstrings: the
    spec's name, file and constraint shapes appear only as the string literals ``SPEC_NAME``,
    ``SPEC_FILE`` and ``SPEC_SHAPES`` (:func:`_literal`), so the module is the same code for
    every spec. The full module (no ``properties`` chosen) also checks that the strategies reach
    every constraint's boundary, whatever its shape.

    ``product``: the spec is a product system; the module runs the properties of
    :data:`~geocbf_spec.testing.product.PRODUCT_PROPERTIES` (the harness is a
    :class:`~geocbf_spec.testing.product.ProductHarness`, states stacked per body).
    """
    props = _properties(product)
    chosen = list(props) if not properties else list(properties)
    unknown = [p for p in chosen if p not in props]
    if unknown:
        raise UsageError(
            f"--properties: unknown {', '.join(map(repr, unknown))}; expected some of "
            f"{', '.join(props)}"
        )
    spec_abs = Path(spec_path).resolve()
    out_dir = Path(out_path).resolve().parent
    rel = Path(os.path.relpath(spec_abs, out_dir)).as_posix()
    lines = [
        '"""Property tests for one geocbf spec: the spec named SPEC_NAME in the file SPEC_FILE.',
        "",
        "Generated by `geocbf testgen`; regenerate with --force.",
        *(_DOC_PRODUCT if product else _DOC_SINGLE),
        '"""',
        "",
        "from pathlib import Path",
        "",
        "from hypothesis import event, given",
        "",
        "from geocbf_spec.testing import SpecHarness, property_settings",
        "from geocbf_spec.testing import properties as P",
        *(["from geocbf_spec.testing import product as PP"] if product else []),
        "",
        f"SPEC_NAME = {_literal(name)}",
        f"SPEC_FILE = {_literal(rel)}",
        f"SPEC_SHAPES = ({', '.join(map(_literal, shapes))}{',' if len(shapes) == 1 else ''})",
        "SPEC = Path(__file__).resolve().parent / SPEC_FILE",
        "H = SpecHarness.from_path(SPEC)",
        "",
        "",
        "def _applicable(why: str | None) -> None:",
        '    """Cases a property does not apply to are reported as hypothesis events."""',
        "    if why is not None:",
        '        event(f"not applicable: {why}")',
    ]
    if not properties and product:
        lines += [
            "",
            "",
            "def test_strategies_reach_every_constraint():",
            '    """The boundary states of the product reach each constraint (g_i = 0)."""',
            "    missed = H.strategies.unreached()",
            '    assert not missed, f"no boundary state was drawn near {missed}"',
        ]
    elif not properties:
        lines += [
            "",
            "",
            "def test_strategies_reach_every_constraint():",
            '    """The spec has the shapes SPEC_SHAPES; boundary states reach each constraint."""',
            "    assert {b.shape.name for b in H.ctrl.constraints.blocks} == set(SPEC_SHAPES)",
            "    missed = H.strategies.unreached()",
            '    assert not missed, f"no boundary state was drawn near {missed}"',
        ]
    table = "PP.PRODUCT_PROPERTIES" if product else "P.PROPERTIES"
    for p in chosen:
        prop = props[p]
        key = _literal(p)
        mod = "PP" if product and prop.check.__module__.endswith(".product") else "P"
        lines += [
            "",
            "",
            f"@property_settings({table}[{key}])" if product else f"@property_settings({key})",
            f"@given(case={table}[{key}].strategy(H))",
            f"def test_{_code_name(p)}(case):",
            f"    {_docstring(_wrapped(prop.doc))}",
            f"    _applicable({mod}.{_code_name(prop.check.__name__)}(H, case))",
        ]
    return "\n".join(lines) + "\n"


def _shape_name(c: object) -> str:
    """The shape of a spec constraint (a product's one-body constraint wraps its own)."""
    inner = getattr(c, "constraint", None)
    return str(getattr(inner if inner is not None else c, "shape", "ball"))


def write_module(
    spec_path: str | Path,
    out_path: str | Path | None = None,
    *,
    force: bool = False,
    properties: list[str] | None = None,
) -> Path:
    """Load ``spec_path`` (SpecError if invalid) and write its test module.

    Raises
    ------
    UsageError
        If the output exists and ``force`` is false, is not a ``.py`` file, or its folder
        cannot be created.
    """
    from ..api import load_any_spec
    from ..io import ensure_writable_dir, write_text
    from ..spec.product import ProductSpec

    spec = load_any_spec(spec_path)
    product = isinstance(spec, ProductSpec)
    out = Path(out_path) if out_path is not None else default_output(spec_path)
    if out.suffix != ".py":
        raise UsageError(f"-o: expected a .py file, got {out}; e.g. {default_output(spec_path)}")
    if out.exists() and not force:
        raise UsageError(f"-o: {out} exists; pass --force to overwrite it")
    if out.exists() and not out.is_file():
        raise UsageError(f"-o: {out} exists and is not a file; choose another path")
    ensure_writable_dir(out.parent if str(out.parent) else Path("."), "-o")
    shapes = tuple(dict.fromkeys(_shape_name(c) for c in spec.constraints))
    text = render_module(spec_path, out, spec.name, properties, shapes, product)
    compile(text, "<geocbf testgen>", "exec")  # never write a module that does not parse
    write_text(out, text)
    return out
