"""Load a spec from YAML: safe parsing, line numbers, one :class:`SpecError` for all problems.

The YAML is read with a :class:`yaml.SafeLoader` subclass (never ``full_load``) that records the
1-based line of every key path, rejects duplicate keys, bounds alias expansion ("billion laughs"),
and accepts YAML 1.2 floats such as ``1e-3`` (PyYAML alone reads them as strings). Every problem
becomes one line ``FILE:LINE: KEY.PATH: message`` of a single :class:`SpecError` (the message lists
at most :data:`MAX_LISTED_PROBLEMS` of them).

YAML 1.1 readings that would silently change what was written are not used: only ``true`` /
``false`` are booleans (``yes``, ``no``, ``on``, ``off`` are text, so ``on:`` is a key and
``name: no`` a name), dates and ``=`` are text, and base-60 numbers (``1:30``, which YAML 1.1 reads
as 90) and integers with a leading zero (``010``, octal 8 in YAML 1.1, 10 in YAML 1.2) are
refused: numbers are written in decimal. Hex (``0x1F``), binary (``0b101``) and underscores
(``1_000``) mean the same in every reading and are accepted. Only plain YAML tags are accepted
(``!!str``, ``!!int``, ``!!float``, ``!!bool``, ``!!null``, ``!!map``, ``!!seq``), at every
level including the top. Files are read by :func:`read_spec_bytes`: regular files only, size
checked before reading, never blocking on a FIFO.
"""

from __future__ import annotations

import errno
import math
import os
import re
import reprlib
import stat
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import yaml
from pydantic import ValidationError

from ..errors import SpecError
from ..manifolds.registry import body_names
from .models import (
    MANIFOLDS,
    MAX_MAGNITUDE,
    MIN_POSITIVE,
    PROBLEM,
    REFERENCE_KINDS,
    SHAPES,
    ProductSpec,
    Spec,
    all_keys,
    format_path,
    show,
)

__all__ = [
    "MAX_ALIASES",
    "MAX_BYTES",
    "MAX_LISTED_PROBLEMS",
    "MAX_NODES",
    "Validator",
    "load_spec",
    "parse_spec_text",
    "parse_yaml",
    "read_spec_bytes",
    "spec_json_schema",
    "validate_spec_data",
    "validation_problems",
]

MAX_BYTES = 2 * 1024 * 1024
"""Largest accepted spec file (bytes)."""
MAX_ALIASES = 1000
"""Most alias uses (``*name``) in one document."""
MAX_NODES = 1_000_000
"""Most YAML nodes in one document once aliases are expanded."""
MAX_LISTED_PROBLEMS = 20
"""Most problems listed in one :class:`SpecError` message (the rest are counted as "... and N
more problems"; ``SpecError.errors`` keeps them all)."""

Validator = Callable[[Spec], Sequence[tuple[str, str]]]
"""A semantic check ``(spec) -> [(key path, message), ...]`` run after the models validate."""

LineMap = dict[str, int]
_MISSING = object()
_DISCRIMINATORS = {
    "manifold": MANIFOLDS,
    "kind": tuple(dict.fromkeys(k for ks in REFERENCE_KINDS.values() for k in ks)),
}


# --------------------------------------------------------------------------------------------
# YAML
# --------------------------------------------------------------------------------------------


class _SpecYamlLoader(yaml.SafeLoader):
    """SafeLoader that counts alias uses (everything else is checked on the composed node tree)."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.alias_uses = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self.alias_uses += 1
        return super().compose_node(parent, index)


# YAML 1.2 floats PyYAML misses (1e-3, 1.0e3, .5e1): resolve them as floats (safe: scalars only).
_SpecYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+"
        r"|[-+]?\.[0-9][0-9_]*[eE][-+]?[0-9]+)$"
    ),
    list("-+0123456789."),
)

_BOOL_TAG = "tag:yaml.org,2002:bool"
_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"
# YAML 1.1 resolutions that silently change what was written: yes/no/on/off as booleans, dates,
# '=' as a "value" key. Drop them (the scalars stay text); booleans are YAML 1.2's true/false.
_DROPPED = {_BOOL_TAG, "tag:yaml.org,2002:timestamp", "tag:yaml.org,2002:value"}
_SpecYamlLoader.yaml_implicit_resolvers = {
    ch: [(tag, rx) for tag, rx in resolvers if tag not in _DROPPED]
    for ch, resolvers in _SpecYamlLoader.yaml_implicit_resolvers.items()
}
_SpecYamlLoader.add_implicit_resolver(
    _BOOL_TAG, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)
# Integers with a leading zero that are not octal (09, 0189) resolve as integers too, so that the
# constructor refuses them like 010 instead of reading them as the text "09".
_SpecYamlLoader.add_implicit_resolver(_INT_TAG, re.compile(r"^[-+]?0[0-9_]+$"), list("-+0"))

_PLAIN_TAGS = frozenset(
    f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null", "map", "seq")
)
"""The only tags a spec node may carry (the merge key ``<<`` is handled by the constructor)."""

MAX_SCALAR = 1000
"""Longest number literal accepted (characters): a spec number is at most 1e12 anyway, and Python
refuses to convert integer literals beyond 4300 digits."""


def _node_fail(message: str, node: yaml.Node) -> _Fail:
    fail = _Fail(message, node.start_mark.line + 1)
    fail.node = node
    return fail


def _not_decimal(node: yaml.ScalarNode, loader: yaml.SafeLoader) -> _Fail | None:
    """A problem if the number is written in base 60 or with a leading zero (None if fine)."""
    text = str(node.value)
    body = text.replace("_", "").lstrip("+-")
    sign = "-" if text.startswith("-") else ""
    if ":" in body:
        try:
            if node.tag == _INT_TAG:
                meant = f"{yaml.SafeLoader.construct_yaml_int(loader, node)}"
            else:
                meant = f"{yaml.SafeLoader.construct_yaml_float(loader, node)!r}"
        except ValueError:
            meant = "a base-60 number"
        return _node_fail(
            f"expected a decimal number, got {text} (YAML 1.1 reads it as base 60: {meant}); "
            f"numbers must be written in decimal: write {meant}, or quote the text if it is a "
            "name",
            node,
        )
    if node.tag == _INT_TAG and len(body) > 1 and body[0] == "0" and body[1].isdigit():
        decimal = f"{sign}{int(body, 10)}"
        return _node_fail(
            f"expected a decimal number, got {text} (a leading zero: YAML 1.1 reads it as "
            f"octal, YAML 1.2 as {decimal}); numbers must be written in decimal: write "
            f"{decimal} without the leading zero, or quote the text if it is a name",
            node,
        )
    return None


def _check_number_literal(loader: yaml.SafeLoader, node: yaml.ScalarNode, what: str) -> None:
    """Refuse an over-long or non-decimal number literal before YAML converts it."""
    if len(node.value) > MAX_SCALAR:
        raise _node_fail(
            f"expected a number, got {what} literal of {len(node.value)} characters "
            f"(a spec number is at most {MAX_MAGNITUDE:g} in magnitude)",
            node,
        )
    fail = _not_decimal(node, loader)
    if fail is not None:
        raise fail


def _construct_int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> Any:
    _check_number_literal(loader, node, "an integer")
    return yaml.SafeLoader.construct_yaml_int(loader, node)


def _construct_float(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> Any:
    _check_number_literal(loader, node, "a number")
    value = yaml.SafeLoader.construct_yaml_float(loader, node)
    if math.isinf(value) and "inf" not in str(node.value).lower():
        raise _node_fail(
            f"expected a number, got {node.value} (beyond the double-precision range: it would "
            f"read as infinity); spec numbers are at most {MAX_MAGNITUDE:g} in magnitude",
            node,
        )
    return value


_SpecYamlLoader.add_constructor(_INT_TAG, _construct_int)
_SpecYamlLoader.add_constructor(_FLOAT_TAG, _construct_float)

_MERGE_TAG = "tag:yaml.org,2002:merge"


class _Fail(Exception):
    def __init__(self, message: str, line: int | None = None, path: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.line = line
        self.path = path
        self.node: yaml.Node | None = None


def _node_path(root: yaml.Node, target: yaml.Node) -> tuple[str | int, ...]:
    """The key path of ``target`` in the tree under ``root`` (() if not found)."""
    stack: list[tuple[yaml.Node, tuple[str | int, ...]]] = [(root, ())]
    seen: set[int] = set()
    while stack:
        node, loc = stack.pop()
        if node is target:
            return loc
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, yaml.MappingNode):
            stack.extend((v, (*loc, _key_text(k))) for k, v in node.value)
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, (*loc, i)) for i, v in enumerate(node.value))
    return ()


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for kv in node.value for n in kv]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _check_expansion(root: yaml.Node, alias_uses: int) -> None:
    """Reject recursive aliases and documents that expand to more than MAX_NODES nodes."""
    if alias_uses > MAX_ALIASES:
        raise _Fail(
            f"the YAML uses {alias_uses} aliases (more than {MAX_ALIASES}); refusing to expand it "
            "(possible alias bomb); write the values out"
        )
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        nid = id(node)
        if done:
            on_path.discard(nid)
            total = 1 + sum(size[id(c)] for c in _children(node))
            if total > MAX_NODES:
                raise _Fail(
                    f"the YAML expands to more than {MAX_NODES} nodes through aliases; refusing "
                    "to expand it (possible alias bomb)",
                    node.start_mark.line + 1,
                )
            size[nid] = total
            continue
        if nid in size:
            continue
        on_path.add(nid)
        stack.append((node, True))
        for c in _children(node):
            if id(c) in on_path:
                raise _Fail(
                    "recursive YAML alias (a node contains itself); write the value out",
                    c.start_mark.line + 1,
                )
            if id(c) not in size:
                stack.append((c, False))


def _check_tags(root: yaml.Node) -> None:
    """Refuse any node (the top-level one included) whose tag is not plain YAML."""
    stack = [root]
    seen: set[int] = set()
    while stack:
        node = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        tag = node.tag
        if tag not in _PLAIN_TAGS and tag != _MERGE_TAG:
            shown = repr(f"!!{tag[18:]}" if tag.startswith("tag:yaml.org,2002:") else tag)
            what = (
                f"the tag {shown} is not accepted in a spec"
                if tag in yaml.SafeLoader.yaml_constructors
                else f"could not determine a constructor for the tag {shown}"
            )
            raise _Fail(f"YAML error: {what}{_TAG_HINT}", node.start_mark.line + 1)
        stack.extend(reversed(_children(node)))


_TAG_HINT = " (only plain YAML is accepted: no !!python or custom tags)"


_STR_TAG = "tag:yaml.org,2002:str"


def _describe_key(node: yaml.Node) -> str:
    if isinstance(node, yaml.ScalarNode):
        kind = node.tag.rsplit(":", 1)[-1]
        return f"the {kind} {node.value!r}"
    return "a list" if isinstance(node, yaml.SequenceNode) else "a mapping"


def _key_text(node: yaml.Node) -> str:
    return str(node.value) if isinstance(node, yaml.ScalarNode) else f"<{node.id} key>"


def _line_map(root: yaml.Node) -> LineMap:
    """Line of every key path (and list item); rejects duplicate keys."""
    lines: LineMap = {"": root.start_mark.line + 1}
    stack: list[tuple[yaml.Node, tuple[str | int, ...]]] = [(root, ())]
    while stack:
        node, loc = stack.pop()
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            for k, v in node.value:
                if k.tag == _MERGE_TAG:
                    merged = v.value if isinstance(v, yaml.SequenceNode) else [v]
                    for mnode in merged:
                        if isinstance(mnode, yaml.MappingNode):
                            for mk, _mv in mnode.value:
                                p = format_path((*loc, _key_text(mk)))
                                lines.setdefault(p, k.start_mark.line + 1)
                    continue
                text = _key_text(k)
                line = k.start_mark.line + 1
                child = (*loc, text)
                path = format_path(child)
                if not (isinstance(k, yaml.ScalarNode) and k.tag == _STR_TAG):
                    where = format_path(loc) or "the top level"
                    raise _Fail(
                        f"expected a key name (text) in {where}, got {_describe_key(k)}; "
                        "keys are names such as 'mass' (quote it if it must be a number)",
                        line,
                        path if isinstance(k, yaml.ScalarNode) else format_path(loc),
                    )
                if text in seen:
                    raise _Fail(
                        f"duplicate key {text!r} (first at line {seen[text]}, again at line "
                        f"{line}); YAML would silently keep only the last one: remove one",
                        line,
                        path,
                    )
                seen[text] = line
                lines[path] = line
                stack.append((v, child))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                child = (*loc, i)
                lines.setdefault(format_path(child), item.start_mark.line + 1)
                stack.append((item, child))
    return lines


_BOMS = (
    (b"\x00\x00\xfe\xff", "UTF-32"),
    (b"\xff\xfe\x00\x00", "UTF-32"),
    (b"\xfe\xff", "UTF-16"),
    (b"\xff\xfe", "UTF-16"),
)


def _decode(raw: bytes) -> str:
    if len(raw) > MAX_BYTES:
        raise _Fail(f"the file is too large ({len(raw)} bytes > {MAX_BYTES}); a spec is small text")
    for bom, enc in _BOMS:
        if raw.startswith(bom):
            raise _Fail(f"the file is {enc} text (byte-order mark); save it as UTF-8", 1)
    if b"\x00" in raw:
        line = raw.count(b"\n", 0, raw.index(b"\x00")) + 1
        raise _Fail("this is a binary file (it contains NUL bytes), not a YAML spec", line)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise _Fail(
            f"the file is not UTF-8 text (invalid byte 0x{raw[e.start]:02x} at byte {e.start}); "
            "save it as UTF-8",
            line,
        ) from None
    return text.removeprefix("\ufeff")


def _reader_fail(e: yaml.reader.ReaderError, text: str) -> _Fail:
    ch = e.character
    code = ord(ch) if isinstance(ch, str) else ch if isinstance(ch, int) else None
    shown = f"U+{code:04X}" if code is not None else repr(ch)
    return _Fail(
        f"the text contains a character YAML does not accept ({shown}, a control character); "
        "a spec is plain UTF-8 text: remove it",
        text.count("\n", 0, e.position) + 1,
    )


def parse_yaml(text: str | bytes, *, source: str = "<string>") -> tuple[Any, LineMap]:
    """Parse YAML safely (the spec loader's rules) without validating it as a spec.

    Returns
    -------
    tuple
        The data (a dict) and the 1-based line of every key path
        (``{"constraints[1].half_angle": 14, ...}``).

    Raises
    ------
    SpecError
        Binary / non-UTF-8 / oversized input, YAML errors, duplicate keys, alias bombs, an empty
        document or a top level that is not a mapping.
    """
    try:
        if isinstance(text, bytes | bytearray):
            text = _decode(bytes(text))
        return _parse_yaml(text)
    except _Fail as f:
        raise _fail_to_spec_error(f, source) from None


def _parse_yaml(text: str) -> tuple[Any, LineMap]:
    if len(text) > MAX_BYTES:
        raise _Fail(f"the text is too large ({len(text)} characters > {MAX_BYTES})")
    if "\x00" in text:
        raise _Fail(
            "this is binary data (it contains NUL characters), not a YAML spec",
            text.count("\n", 0, text.index("\x00")) + 1,
        )
    try:
        # The reader checks the characters already in the constructor (ReaderError).
        loader = _SpecYamlLoader(text)
    except yaml.reader.ReaderError as e:
        raise _reader_fail(e, text) from None
    try:
        node = loader.get_single_node()
        if node is None:
            raise _Fail("the spec is empty; it must be a YAML mapping (name: ..., system: ...)")
        _check_expansion(node, loader.alias_uses)
        _check_tags(node)
        if not isinstance(node, yaml.MappingNode):
            kind = "a list" if isinstance(node, yaml.SequenceNode) else "a single value"
            raise _Fail(
                f"expected a mapping at the top level (name: ..., system: ...), got {kind}",
                node.start_mark.line + 1,
            )
        lines = _line_map(node)
        try:
            data = loader.construct_document(node)
        except _Fail as f:  # a constructor's problem: name the key path of its node
            if not f.path and f.node is not None:
                f.path = format_path(_node_path(node, f.node))
            raise
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        parts = "; ".join(p for p in (e.context, e.problem) if p)
        if isinstance(e, yaml.constructor.ConstructorError):
            msg = f"YAML error: {parts}{_TAG_HINT}"
        elif isinstance(e, yaml.composer.ComposerError):
            msg = f"YAML error: {parts} (a spec is one YAML document)"
        else:
            msg = f"YAML syntax error: {parts} (check indentation, colons, brackets and quotes)"
        raise _Fail(msg, mark.line + 1 if mark else None) from None
    except yaml.reader.ReaderError as e:
        raise _reader_fail(e, text) from None
    except yaml.YAMLError as e:
        raise _Fail(f"YAML error: {e}") from None
    except RecursionError:
        raise _Fail("the YAML is nested too deeply") from None
    except ValueError as e:  # e.g. a scalar the YAML constructors cannot convert
        raise _Fail(f"YAML error: a value cannot be read ({e})") from None
    finally:
        loader.dispose()
    return data, lines


# --------------------------------------------------------------------------------------------
# error translation
# --------------------------------------------------------------------------------------------

_KNOWN_KEYS: set[str] | None = None


def _known_keys() -> set[str]:
    global _KNOWN_KEYS
    if _KNOWN_KEYS is None:
        _KNOWN_KEYS = all_keys()
    return _KNOWN_KEYS


def _resolve_loc(loc: Iterable[Any], data: Any) -> tuple[str | int, ...]:
    """Map a pydantic loc onto the user's data: drop union tags, keep keys the user wrote.

    A key that was given as its ``_deg`` twin is named by the twin; once the walk reaches a scalar
    (e.g. a bare-number signal that was expanded), the rest of the loc is dropped.
    """
    out: list[str | int] = []
    cur: Any = data
    keys = _known_keys()
    for el in loc:
        if isinstance(cur, dict):
            if el in cur:
                out.append(el)
                cur = cur[el]
                continue
            if isinstance(el, str) and f"{el}_deg" in cur:
                out.append(f"{el}_deg")
                cur = cur[f"{el}_deg"]
                continue
        elif isinstance(cur, list | tuple) or _is_array(cur):
            if isinstance(el, int) and 0 <= el < len(cur):
                out.append(el)
                cur = cur[el]
                continue
        elif cur is not _MISSING:
            break  # a scalar the models expanded: its inner loc is not the user's
        if isinstance(el, int) or el in keys:
            out.append(el)
            cur = _MISSING
        # else: a union tag (S2, circle, rotation-input, H-matrix ...): not part of the path
    return tuple(out)


def _is_array(x: Any) -> bool:
    """A numpy array with at least one axis (the API accepts arrays where YAML has lists)."""
    return type(x).__module__ == "numpy" and getattr(x, "ndim", 0) > 0


def _lookup(data: Any, loc: Sequence[Any]) -> Any:
    cur = data
    for el in loc:
        try:
            cur = cur[el]
        except (KeyError, IndexError, TypeError):
            return _MISSING
    return cur


def _describe(
    err: Mapping[str, Any], loc: tuple[str | int, ...], data: Any, lengths: dict[tuple, int]
) -> tuple[tuple, str]:
    """(resolved loc, message) of one pydantic error (``lengths``: expected tuple lengths)."""
    t = err["type"]
    ctx = err.get("ctx") or {}
    inp = err.get("input")
    got = show(inp)
    if t == PROBLEM:
        return loc, str(err["msg"])
    if t == "missing":
        if loc and isinstance(loc[-1], int):  # a fixed-length tuple that is too short
            vec = _lookup(data, loc[:-1])
            n = len(vec) if isinstance(vec, list | tuple) or _is_array(vec) else "fewer"
            want = lengths.get(loc[:-1], loc[-1] + 1)
            return loc[:-1], f"expected a list of {want} items, got {n}: {show(vec)}"
        key = loc[-1] if loc else "?"
        parent = format_path(loc[:-1]) or "the top level"
        return loc, f"missing required key {key!r}; add '{key}: ...' to {parent}"
    if t == "extra_forbidden":
        return loc, f"unknown key {loc[-1]!r}" if loc else "unknown key"
    if t in ("float_type", "float_parsing"):
        msg = f"expected a number, got {got}"
        if isinstance(inp, bool):
            msg += " (true/false is not a number)"
        elif isinstance(inp, complex):
            msg += " (a complex number; spec values are real numbers)"
        elif isinstance(inp, str) and _parses_as_float(inp):
            msg += " (a quoted string: remove the quotes)"
        return loc, msg
    if t == "finite_number":
        return loc, f"expected a finite number, got {got}"
    if t in ("int_type", "int_parsing", "int_from_float"):
        return loc, f"expected an integer, got {got}"
    if t in ("bool_type", "bool_parsing"):
        return loc, f"expected true or false, got {got}"
    if t in ("string_type", "string_sub_type"):
        return loc, f"expected a string, got {got} (quote it)"
    if t == "literal_error":
        return loc, f"expected one of {ctx.get('expected')}, got {got}"
    bounds = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<"}
    bounds["less_than_equal"] = "<="
    if t in bounds:
        limit = next((ctx[k] for k in ("gt", "ge", "lt", "le") if k in ctx), "?")
        shown = f"{limit:g}" if isinstance(limit, int | float) else show(limit)
        msg = f"expected a number {bounds[t]} {shown}, got {got}"
        if isinstance(limit, float) and abs(limit) == MAX_MAGNITUDE:
            msg += (
                f" (|x| <= {MAX_MAGNITUDE:g}: spec values are physical quantities in SI units; "
                "larger ones overflow the CLF/CBF rows)"
            )
        return loc, msg
    if t in ("tuple_type", "list_type"):
        return loc, f"expected a list, got {got}"
    if t in ("too_long", "too_short"):
        length = ctx.get("max_length") if t == "too_long" else ctx.get("min_length")
        return loc, f"expected a list of {length} items, got {ctx.get('actual_length')}: {got}"
    if t in ("model_type", "model_attributes_type", "dict_type"):
        return loc, f"expected a mapping (key: value, ...), got {got}"
    if t == "union_tag_invalid":
        key = str(ctx.get("discriminator", "")).strip("'\"")
        return (*loc, key), f"expected one of {ctx.get('expected_tags')}, got {ctx.get('tag')!r}"
    if t == "union_tag_not_found":
        key = str(ctx.get("discriminator", "")).strip("'\"")
        options = ", ".join(_DISCRIMINATORS.get(key, ()))
        return (*loc, key), f"missing required key {key!r}; add it (one of {options})"
    if t.startswith("geocbf"):
        return loc, f"{err['msg']}, got {got}"
    msg = str(err.get("msg", t)).removeprefix("Value error, ")
    return loc, f"{msg}, got {got}"


def _parses_as_float(s: str) -> bool:
    try:
        return math.isfinite(float(s))
    except ValueError:
        return False


def _flatten(err: Mapping[str, Any], prefix: tuple = ()) -> list[tuple[tuple, Mapping[str, Any]]]:
    loc = prefix + tuple(err.get("loc", ()))
    ctx = err.get("ctx") or {}
    if err.get("type") == PROBLEM and "problems" in ctx:
        out = []
        for p in ctx["problems"]:
            out.extend(_flatten(p, loc))
        return out
    return [(loc, err)]


def _path_loc(path: str) -> tuple[str | int, ...]:
    """``"constraints[1].center"`` -> ``("constraints", 1, "center")``."""
    out: list[str | int] = []
    for m in re.finditer(r"([^.\[\]]+)|\[(\d+)\]", path):
        out.append(int(m.group(2)) if m.group(2) is not None else m.group(1))
    return tuple(out)


def _line_of(loc: tuple[str | int, ...], lines: LineMap) -> int | None:
    for n in range(len(loc), -1, -1):
        p = format_path(loc[:n])
        if p in lines:
            return lines[p]
    return None


def _raise(problems: list[dict[str, Any]], source: str) -> None:
    problems.sort(key=lambda p: (p["line"] is None, p["line"] or 0))
    rendered = [_render(p, source) for p in problems[:MAX_LISTED_PROBLEMS]]
    if len(problems) == 1:
        message = rendered[0]
    else:
        message = f"{source}: {len(problems)} problems in the spec:\n" + "\n".join(
            "  " + r for r in rendered
        )
        more = len(problems) - len(rendered)
        if more:
            message += f"\n  ... and {more} more problem{'s' if more > 1 else ''}"
    first = problems[0]
    raise SpecError(
        message,
        path=first["path"],
        file=source,
        line=first["line"],
        errors=[{"path": p["path"], "line": p["line"], "message": p["message"]} for p in problems],
    )


def _render(p: dict[str, Any], source: str) -> str:
    where = f"{source}:{p['line']}" if p["line"] is not None else source
    return f"{where}: {p['path']}: {p['message']}" if p["path"] else f"{where}: {p['message']}"


def validation_problems(
    err: ValidationError, data: Any, lines: LineMap | None = None
) -> list[dict[str, Any]]:
    """The problems of a pydantic ``ValidationError`` of ``data``, in the loader's words.

    One ``{"path", "line", "message"}`` per problem (duplicates dropped), exactly what a
    :class:`SpecError` lists in ``.errors``: ``path`` is the spec key path (YAML names),
    ``line`` its line in ``lines`` (None without one). :class:`~geocbf_spec.Controller` checks
    its arguments with the spec's own models and reports them through this.
    """
    lines = {} if lines is None else lines
    out = []
    seen = set()
    flat = [x for top in err.errors(include_url=False) for x in _flatten(top)]
    resolved = [(_resolve_loc(loc, data), e) for loc, e in flat]
    lengths: dict[tuple, int] = {}  # a short fixed-length tuple reports every missing index
    for loc, e in resolved:
        if e["type"] == "missing" and loc and isinstance(loc[-1], int):
            lengths[loc[:-1]] = max(lengths.get(loc[:-1], 0), loc[-1] + 1)
    for loc, e in resolved:
        rloc, msg = _describe(e, loc, data, lengths)
        rloc = _resolve_loc(rloc, data)
        path = format_path(rloc)
        if (path, msg) in seen:
            continue
        seen.add((path, msg))
        out.append({"path": path, "line": _line_of(rloc, lines), "message": msg})
    return out


PRODUCT_FORM = "product"
"""``system.manifold`` of a product of bodies (:mod:`geocbf_spec.spec.product`)."""


def product_manifold_names() -> tuple[str, ...]:
    """``system.manifold`` values of the product spec form: ``product`` and every registered
    composite body (one body alone, e.g. ``SE3``), from the registry."""
    return (PRODUCT_FORM, *body_names())


def is_product_data(data: Any) -> bool:
    """Whether parsed spec data is of the product form (``system.manifold`` in
    :func:`product_manifold_names`): the one place that tells the two spec forms apart."""
    system = data.get("system") if isinstance(data, dict) else None
    m = system.get("manifold") if isinstance(system, dict) else None
    return isinstance(m, str) and m in product_manifold_names()


def _validate(data: Any, lines: LineMap, source: str, validators: Iterable[Validator]) -> Spec:
    if is_product_data(data):
        m = data["system"]["manifold"]
        _raise(
            [
                {
                    "path": "system.manifold",
                    "line": _line_of(("system", "manifold"), lines),
                    "message": f"{m!r} is a product system (MATH.md 9): read the spec with "
                    "geocbf_spec.spec.product.load_product_spec and build it with "
                    "geocbf_spec.products.build_product, or use geocbf_spec.load_any_spec (the "
                    "command line reads both forms)",
                }
            ],
            source,
        )
    try:
        spec = Spec.model_validate(data)
    except ValidationError as err:
        _raise(validation_problems(err, data, lines), source)
    problems = []
    for check in validators:
        for path, msg in check(spec) or ():
            rloc = _resolve_loc(_path_loc(path), data)
            problems.append(
                {"path": format_path(rloc), "line": _line_of(rloc, lines), "message": msg}
            )
    if problems:
        _raise(problems, source)
    return spec


def _fail_to_spec_error(f: _Fail, source: str) -> SpecError:
    p = {"path": f.path, "line": f.line, "message": f.message}
    return SpecError(_render(p, source), path=f.path, file=source, line=f.line, errors=[p])


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------


def parse_spec_text(
    text: str | bytes, *, source: str = "<string>", validators: Iterable[Validator] = ()
) -> Spec:
    """Parse and validate a spec from YAML text.

    Parameters
    ----------
    text
        The YAML (``bytes`` must be UTF-8).
    source
        The name used in messages and as ``SpecError.file``.
    validators
        Extra semantic checks ``(spec) -> [(key path, message), ...]``, reported like the
        models' own problems (with lines).

    Raises
    ------
    SpecError
        On any problem; ``.errors`` lists every problem as ``{path, line, message}``.
    """
    try:
        if isinstance(text, bytes | bytearray):
            text = _decode(bytes(text))
        data, lines = _parse_yaml(text)
    except _Fail as f:
        raise _fail_to_spec_error(f, source) from None
    return _validate(data, lines, source, validators)


def _path_text(path: Any) -> str:
    """``path`` as text for messages and ``SpecError.file`` (a bad path type is a SpecError)."""
    try:
        raw = os.fspath(path)
    except TypeError:
        raise SpecError(
            f"expected a file path (str or os.PathLike), got {type(path).__name__} "
            f"{reprlib.repr(path)}"
        ) from None
    return os.fsdecode(raw)


def _open_problem(e: OSError, source: str, what: str) -> str:
    code = e.errno
    if code == errno.ENOENT:
        if os.path.islink(source):
            return (
                f"the {what} file is a symlink to a missing file ({os.readlink(source)}); "
                "fix the link or give the file itself"
            )
        return f"the {what} file does not exist; check the path"
    if code == errno.ELOOP:
        return (
            "the path is a symlink loop (too many levels of symbolic links); "
            f"give the {what} file itself"
        )
    if code in (errno.EACCES, errno.EPERM):
        return f"permission denied: cannot read the {what} file; check its permissions"
    if code == errno.ENOTDIR:
        return "a component of the path is not a folder; check the path"
    if code == errno.ENAMETOOLONG:
        return "the path is too long (File name too long); check the path"
    return f"cannot open the {what} file: {e.strerror or e}"


_KINDS = (
    (stat.S_ISDIR, "a folder (directory)"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _not_regular(mode: int, what: str) -> _Fail | None:
    if stat.S_ISREG(mode):
        return None
    kind = next((k for test, k in _KINDS if test(mode)), "not a regular file")
    return _Fail(f"this is {kind}, not a regular file; give the {what} file itself")


def read_spec_bytes(
    path: str | os.PathLike[str], what: str = "spec", *, max_bytes: int = MAX_BYTES
) -> bytes:
    """Read a small input file (a spec, a campaign, a verify target) safely, as bytes.

    Only a regular file is read: folders, FIFOs, devices and sockets are refused from a ``stat``
    before opening (a FIFO would block forever), and the file is then opened non-blocking and
    checked again with ``fstat`` (no race with a swap). The size is checked before reading, and at
    most ``max_bytes + 1`` bytes are ever read.

    Parameters
    ----------
    path
        The file.
    what
        What the file is, for messages ("spec", "campaign", ...).
    max_bytes
        Largest accepted size (default :data:`MAX_BYTES`).

    Raises
    ------
    SpecError
        The path is malformed (NUL byte), the file is missing, a dangling symlink or a symlink
        loop, unreadable, not a regular file, or too large. ``.file`` is the path.
    """
    source = _path_text(path)
    shown = source
    try:
        if "\x00" in source:
            shown = repr(source)
            raise _Fail(f"the {what} path contains a NUL byte; give a valid file path")
        if not source:
            shown = repr(source)
            raise _Fail(f"the {what} path is empty; give a file path")
        try:
            st = os.stat(source)
        except OSError as e:
            raise _Fail(_open_problem(e, source, what)) from None
        except ValueError as e:  # e.g. a path the OS cannot encode
            raise _Fail(f"the {what} path is not valid ({e}); give a valid file path") from None
        fail = _not_regular(st.st_mode, what)
        if fail is not None:
            raise fail
        if st.st_size > max_bytes:
            raise _Fail(
                f"the file is too large ({st.st_size} bytes > {max_bytes}); a {what} is small text"
            )
        flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
        flags |= getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
        try:
            fd = os.open(source, flags)
        except OSError as e:
            raise _Fail(_open_problem(e, source, what)) from None
        try:
            fail = _not_regular(os.fstat(fd).st_mode, what)  # swapped since the stat?
            if fail is not None:
                raise fail
            chunks: list[bytes] = []
            total = 0
            while total <= max_bytes:
                chunk = os.read(fd, max_bytes + 1 - total)
                if not chunk:
                    break
                chunks.append(chunk)
                total += len(chunk)
        except OSError as e:
            raise _Fail(f"cannot read the {what} file: {e.strerror or e}") from None
        finally:
            os.close(fd)
        if total > max_bytes:
            raise _Fail(
                f"the file is too large (more than {max_bytes} bytes); a {what} is small text"
            )
    except _Fail as f:
        raise _fail_to_spec_error(f, shown) from None
    return b"".join(chunks)


def load_spec(path: str | os.PathLike[str], *, validators: Iterable[Validator] = ()) -> Spec:
    """Load and validate a spec file (see :func:`parse_spec_text` and :func:`read_spec_bytes`).

    Raises
    ------
    SpecError
        The file is missing, unreadable, not a regular file, too large, binary, not UTF-8, not
        YAML, or the spec is invalid.
    """
    raw = read_spec_bytes(path)
    source = _path_text(path)
    try:
        data, lines = _parse_yaml(_decode(raw))
    except _Fail as f:
        raise _fail_to_spec_error(f, source) from None
    return _validate(data, lines, source, validators)


def validate_spec_data(
    data: Any, *, source: str = "<data>", validators: Iterable[Validator] = ()
) -> Spec:
    """Validate already-parsed data (e.g. a dict) into a :class:`Spec`, raising :class:`SpecError`
    (without line numbers) instead of a pydantic ``ValidationError``."""
    if not isinstance(data, dict):
        raise _fail_to_spec_error(
            _Fail(f"expected a mapping at the top level, got {show(data)}"), source
        )
    return _validate(data, {}, source, validators)


def _with_min_positive(node: Any) -> Any:
    """Every positive quantity (``exclusiveMinimum: 0``) is also ``>= MIN_POSITIVE``."""
    if isinstance(node, list):
        return [_with_min_positive(x) for x in node]
    if not isinstance(node, dict):
        return node
    out = {k: _with_min_positive(v) for k, v in node.items()}
    if out.get("exclusiveMinimum") == 0 and out.get("type") == "number":
        out["minimum"] = MIN_POSITIVE
    return out


def spec_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a spec file, keys by their YAML names.

    It accepts every input form the loader accepts (``lambda``, rotation forms, bare-number
    signals, ``_deg`` twins, ``max_abs`` ...). Checks that need numerics (unit vectors, SO(3)
    membership, SPD, c1 > 0, manifold-dependent rules) are left to :func:`load_spec`.
    """
    body = _with_min_positive(Spec.model_json_schema(by_alias=True, mode="validation"))
    body.pop("title", None)
    body.pop("description", None)
    # the product form (geocbf_spec.spec.product) as $defs.ProductSpec: documented, not the root
    prod = _with_min_positive(ProductSpec.model_json_schema(by_alias=True, mode="validation"))
    defs = body.setdefault("$defs", {})
    for key, sub in prod.pop("$defs", {}).items():
        defs.setdefault(key, sub)
    defs.setdefault("ProductSpec", prod)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "geocbf spec",
        "description": (
            "A geocbf spec: a geometric CLF-CBF QP controller on R3, S2 or SO3 "
            "(system, reference, constraints (shapes: " + ", ".join(SHAPES) + "), clf, qp, "
            "controller, initial state, simulation and verification settings). See SPEC.md."
        ),
        **body,
    }


raise_problems = _raise
"""Raise one :class:`SpecError` listing ``[{"path", "line", "message"}, ...]`` problems of a
``source`` (sorted by line), as the loader does (other spec forms: geocbf_spec.spec.product)."""
path_text = _path_text
"""The text of a path argument, for messages."""
