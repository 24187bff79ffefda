"""Issue 7 item 5: fuzz the spec loader and ``geocbf check``.

Inputs come from the package's own JSON Schema (``hypothesis-jsonschema``; whole specs, and one
section of a valid spec replaced by a schema-generated one) and from mutations of valid specs
(keys deleted / inserted, types changed, NaN, inf, huge and tiny numbers, deep nesting, lists for
mappings and back, text-level edits, random bytes and YAML-ish token soup).

Every input must either load or raise :class:`SpecError` -- never anything else -- and
``geocbf check`` on it must exit 0 (when it loaded) or 2, without a traceback. Every case is
counted (tried / accepted / rejected cleanly / uncaught); ``test_fixed_seed_batch`` runs a
reproducible batch of 1000 cases and prints its counts, ``test_zz_counts`` the module's totals.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import math
import random
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.internal.conjecture import utils as _cu
from test_spec_bad_inputs import R3, S2, SO3

import geocbf_spec as gc
from geocbf_spec import cli
from geocbf_spec.build import initial_state
from geocbf_spec.spec import spec_json_schema

ROOT = Path(__file__).resolve().parents[1]


# --- hypothesis-jsonschema 0.23 on current hypothesis ----------------------------------------
class _LegacyMany:
    """``hypothesis.internal.conjecture.utils.many`` (removed from hypothesis in 2025), as
    hypothesis-jsonschema 0.23.1 -- its latest release -- still calls it."""

    def __init__(self, data: Any, min_size: int, max_size: float, average_size: float) -> None:
        self.data, self.min_size, self.max_size = data, min_size, max_size
        self.p = _cu._calc_p_continue(average_size - min_size, max_size - min_size)
        self.count = self.rejections = 0
        self.force_stop = False

    def more(self) -> bool:
        if self.min_size == self.max_size:
            go = self.count < self.min_size
        else:
            forced = None
            if self.force_stop or self.count >= self.max_size:
                forced = False
            elif self.count < self.min_size:
                forced = True
            p = self.p
            if (forced is True and p <= 0) or (forced is False and p >= 1):
                p = 0.5
            go = self.data.draw_boolean(p, forced=forced)
        if go:
            self.count += 1
        return go

    def reject(self, why: Any = None) -> None:
        self.count -= 1
        self.rejections += 1
        if self.rejections > max(3, 2 * self.count):
            if self.count < self.min_size:
                self.data.mark_invalid(why)
            else:
                self.force_stop = True


if not hasattr(_cu, "many"):
    _cu.many = _LegacyMany  # type: ignore[attr-defined]

from hypothesis_jsonschema import from_schema  # noqa: E402  (needs the shim above)


def generation_schema(node: Any) -> Any:
    """The spec schema in the dialect hypothesis-jsonschema generates efficiently.

    Draft 2020-12 ``prefixItems`` become draft-7 tuple ``items``; ``oneOf`` becomes ``anyOf``;
    ``not`` / ``allOf`` (the "not both twins" and "one level" rules) are dropped. The generated
    specs are therefore a superset of the valid ones -- exactly what a fuzzer wants.
    """
    if isinstance(node, list):
        return [generation_schema(x) for x in node]
    if not isinstance(node, dict):
        return node
    out = {}
    for k, v in node.items():
        if k in ("not", "allOf", "title", "description", "default"):
            continue
        if k == "items" and "prefixItems" in node:
            continue
        out[{"oneOf": "anyOf", "prefixItems": "items"}.get(k, k)] = generation_schema(v)
    return out


DRAFT7 = "http://json-schema.org/draft-07/schema#"
SCHEMA = {**generation_schema(spec_json_schema()), "$schema": DRAFT7}
SECTIONS = list(SCHEMA["properties"])

# --- the corpus of valid specs ---------------------------------------------------------------
BASE_TEXTS = [R3, S2, SO3] + [
    p.read_text() for d in ("specs", "tests/data") for p in sorted((ROOT / d).glob("*.yaml"))
]
BASE_DATA = [yaml.safe_load(t) for t in BASE_TEXTS]

COUNTS: Counter[str] = Counter()
"""Module totals: tried, accepted, rejected (SpecError), uncaught (anything else)."""


# --- running one case ------------------------------------------------------------------------
_TMP = Path(tempfile.mkdtemp(prefix="geocbf-fuzz-"))


def run_case(content: str | bytes, counts: Counter[str] | None = None) -> str:
    """Load ``content`` through the API and ``geocbf check``; returns "accepted" / "rejected".

    Raises AssertionError (after counting it as uncaught) on any other exception, a traceback,
    or an exit code other than 0 (loaded) / 2 (rejected).
    """
    tallies = [COUNTS] + ([counts] if counts is not None else [])
    for c in tallies:
        c["tried"] += 1
    path = _TMP / "spec.yaml"
    if isinstance(content, str):
        content = content.encode("utf-8", "surrogatepass")
    path.write_bytes(content)
    try:
        spec = gc.load_spec(path)
        outcome = "accepted"
        # a loaded spec compiles and gives a finite control at its initial state
        res = gc.compile_spec(spec).step(0.0, *initial_state(spec))
        assert all(math.isfinite(x) for x in res.u), res
    except gc.SpecError as exc:
        assert str(exc) and exc.errors, "a SpecError must carry a message and its problems"
        outcome = "rejected"
    except BaseException as exc:  # this is what the fuzzer looks for
        for c in tallies:
            c["uncaught"] += 1
        raise AssertionError(
            f"uncaught {type(exc).__name__}: {exc} on input {content[:300]!r}"
        ) from exc
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(["check", str(path)])
    problem = None
    if "Traceback" in out.getvalue() + err.getvalue():
        problem = "traceback"
    elif rc != (0 if outcome == "accepted" else 2):
        problem = f"exit code {rc}"
    elif outcome == "rejected" and not err.getvalue().startswith("error: "):
        problem = "no 'error:' line"
    if problem:
        for c in tallies:
            c["uncaught"] += 1
        raise AssertionError(
            f"geocbf check ({outcome}): {problem}; stderr {err.getvalue()[-500:]!r} on input "
            f"{content[:300]!r}"
        )
    for c in tallies:
        c[outcome] += 1
    return outcome


def dump(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True)


# --- mutations -------------------------------------------------------------------------------
NUMBERS = [
    math.nan,
    math.inf,
    -math.inf,
    1e308,
    -1e308,
    1e300,
    1e13,
    1e12,
    -1e12,
    1e-320,
    1e-13,
    0,
    0.0,
    -0.0,
    -1,
    -1.5,
    2,
    3.14159,
    10**400,
    -(10**30),
    True,
    False,
]


def random_value(rng: random.Random, depth: int = 0) -> Any:
    r = rng.random()
    if r < 0.35 or depth > 3:
        return rng.choice(NUMBERS)
    if r < 0.5:
        return rng.choice(
            ["", "identity", "R3", "S2", "SO3", "inside", "circle", "x" * 300, "é∑\u200b"]
        )
    if r < 0.6:
        return None
    if r < 0.8:
        return [random_value(rng, depth + 1) for _ in range(rng.choice([0, 1, 2, 3, 3, 4, 9]))]
    keys = ["axis", "angle", "b", "kind", "manifold", "lower", "upper", "terms", "q", "zz"]
    return {rng.choice(keys): random_value(rng, depth + 1) for _ in range(rng.randint(0, 3))}


def _nodes(data: Any, path: tuple = ()) -> list[tuple[tuple, Any]]:
    out = [(path, data)]
    if isinstance(data, dict):
        for k, v in data.items():
            out += _nodes(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += _nodes(v, (*path, i))
    return out


def _set(data: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    cur = data
    for p in path[:-1]:
        cur = cur[p]
    cur[path[-1]] = value
    return data


def mutate_data(data: Any, rng: random.Random) -> Any:
    """One structural mutation of parsed spec data (in place where possible)."""
    nodes = _nodes(data)
    path, node = rng.choice(nodes)
    op = rng.randrange(12)
    if op == 0 and isinstance(node, dict) and node:  # delete a key
        del node[rng.choice(list(node))]
    elif op == 1 and isinstance(node, dict):  # insert an (often unknown) key
        key = rng.choice(
            ["colour", "mass", "b", "radius", "half_angle", "angle_deg", "rate_deg", "x"]
        )
        node[key] = random_value(rng)
    elif op == 2:  # change the type / value of any node
        data = _set(data, path, random_value(rng))
    elif op == 3:  # a number
        data = _set(data, path, rng.choice(NUMBERS))
    elif op == 4 and isinstance(node, dict):  # a mapping becomes a list (of its values)
        data = _set(data, path, list(node.values()))
    elif op == 5 and isinstance(node, list):  # a list becomes a mapping
        data = _set(data, path, {f"k{i}": v for i, v in enumerate(node)})
    elif op == 6:  # deep nesting
        deep: Any = node
        for _ in range(rng.choice([5, 20, 40])):
            deep = [deep]
        data = _set(data, path, deep)
    elif op == 7 and isinstance(node, list):  # resize a list
        if node and rng.random() < 0.5:
            node.pop(rng.randrange(len(node)))
        else:
            node.append(node[0] if node and rng.random() < 0.5 else random_value(rng))
    elif op == 8 and isinstance(data, dict):  # swap the manifold
        sysd = data.get("system")
        if isinstance(sysd, dict):
            sysd["manifold"] = rng.choice(["R3", "S2", "SO3", "s2", "S3"])
    elif (
        op == 9
        and isinstance(node, int | float)
        and not isinstance(node, bool)
        and abs(node) < 1e300
    ):
        data = _set(data, path, node * rng.choice([-1, 0.5, 1.0000001, 10, 1e6, 1e-6]))
    elif op == 10 and isinstance(node, str):
        data = _set(data, path, rng.choice([node.upper(), node + "_deg", node[:-1], " " + node]))
    else:  # the whole document replaced by a random value
        data = random_value(rng) if rng.random() < 0.1 else data
    return data


TOKENS = [": ", "\n", "  ", "- ", "[", "]", "{", "}", ",", "&a ", "*a", "!!python/object:os.system",
          "!!binary", "!!set", "? ", "---", "...", "'", '"', "#", "|", ">", "\t", "\x00", "\x07",
          "mass", "system", "manifold", "S2", "1e-3", ".nan", ".inf", "null", "~", "yes", "0x1F",
          "1_000", "2001-01-01", "<<: *a", "%YAML 1.1", "\ufeff", "é", "9" * 5000,
          "0x" + "f" * 300, "1" + "0" * 400]  # fmt: skip


def mutate_text(text: str, rng: random.Random) -> str | bytes:
    """One text-level mutation of YAML text (sometimes returned as bytes)."""
    op = rng.randrange(10)
    n = len(text)
    i, j = sorted(rng.randrange(n + 1) for _ in range(2))
    if op == 0:
        return text[:i] + text[j:]
    if op == 1:
        return text[:i] + rng.choice(TOKENS) + text[i:]
    if op == 2:
        lines = text.splitlines(keepends=True)
        k = rng.randrange(len(lines))
        return "".join(lines[: k + 1] + lines[k:])  # duplicate a line (duplicate keys)
    if op == 3:
        lines = text.splitlines(keepends=True)
        k = rng.randrange(len(lines))
        lines[k] = " " * rng.choice([1, 3, 8]) + lines[k]
        return "".join(lines)
    if op == 4:
        return text[:i]
    if op == 5:
        raw = bytearray(text.encode())
        for _ in range(rng.randint(1, 4)):
            raw[rng.randrange(len(raw))] = rng.randrange(256)
        return bytes(raw)
    if op == 6:
        return text.encode(rng.choice(["utf-16", "utf-32", "latin-1"]), "replace")
    if op == 7:
        return text.replace(": ", ":", rng.randint(1, 5))
    if op == 8:
        return (
            "x: &a [" + ", ".join(["*a"] * 3) + "]\n" + text if rng.random() < 0.3 else text + text
        )
    return "".join(rng.choice(TOKENS) for _ in range(rng.randint(1, 60)))


def random_case(rng: random.Random) -> str | bytes:
    """One fuzz input: a mutated valid spec (data or text level), garbage, or a valid spec."""
    r = rng.random()
    base = rng.randrange(len(BASE_TEXTS))
    if r < 0.55:
        data = json.loads(json.dumps(BASE_DATA[base]))
        for _ in range(rng.choice([1, 1, 1, 2, 3])):
            data = mutate_data(data, rng)
        return dump(data)
    if r < 0.85:
        return mutate_text(BASE_TEXTS[base], rng)
    if r < 0.95:
        if rng.random() < 0.5:
            return bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))
        return "".join(rng.choice(TOKENS) for _ in range(rng.randint(0, 80)))
    return BASE_TEXTS[base]


FUZZ = settings(
    max_examples=200,
    deadline=None,
    database=None,
    suppress_health_check=list(HealthCheck),
)


# --- the tests -------------------------------------------------------------------------------
@pytest.mark.parametrize("text", BASE_TEXTS, ids=range(len(BASE_TEXTS)))
def test_corpus_is_valid(text: str) -> None:
    assert run_case(text) == "accepted"


# hypothesis-jsonschema needs ~0.3 s per whole spec (its object strategy is slow on a schema of
# this size), so the two schema-driven tests draw fewer examples than the mutation tests.
@settings(FUZZ, max_examples=25)
@given(st.deferred(lambda: from_schema(SCHEMA)))  # built when first drawn, not at import
def test_specs_from_the_json_schema(data: dict[str, Any]) -> None:
    run_case(dump(data))


@functools.cache
def _section_strategy(key: str) -> st.SearchStrategy[tuple[str, Any]]:
    """One section's strategy, built once per section (hypothesis-jsonschema canonicalises
    the schema when the strategy is built: that took most of the test's time when the
    strategy was rebuilt on every draw; the drawn values are the same)."""
    sub = {**SCHEMA["properties"][key], "$defs": SCHEMA["$defs"], "$schema": DRAFT7}
    return st.tuples(st.just(key), from_schema(sub))


_SECTION = st.sampled_from(SECTIONS).flatmap(_section_strategy)


@settings(FUZZ, max_examples=60)
@given(st.integers(0, len(BASE_DATA) - 1), _SECTION)
def test_one_schema_section_in_a_valid_spec(base: int, section: tuple[str, Any]) -> None:
    data = json.loads(json.dumps(BASE_DATA[base]))
    key, value = section
    data[key] = value
    run_case(dump(data))


@FUZZ
@given(st.integers(0, len(BASE_DATA) - 1), st.randoms(use_true_random=False), st.integers(1, 4))
def test_mutated_specs(base: int, rng: random.Random, n: int) -> None:
    data = json.loads(json.dumps(BASE_DATA[base]))
    for _ in range(n):
        data = mutate_data(data, rng)
    run_case(dump(data))


@FUZZ
@given(st.integers(0, len(BASE_TEXTS) - 1), st.randoms(use_true_random=False))
def test_mutated_text(base: int, rng: random.Random) -> None:
    run_case(mutate_text(BASE_TEXTS[base], rng))


@FUZZ
@given(st.one_of(st.binary(max_size=300), st.text(max_size=300), st.lists(st.sampled_from(TOKENS))))
def test_random_input(value: bytes | str | list[str]) -> None:
    run_case("".join(value) if isinstance(value, list) else value)


N_BATCH = 1000
SEED = 20261215


def test_fixed_seed_batch(capsys: pytest.CaptureFixture[str]) -> None:
    """A reproducible batch: N inputs from one seed; every one loads or is rejected cleanly."""
    rng = random.Random(SEED)
    counts: Counter[str] = Counter()
    failures = []
    for _ in range(N_BATCH):
        case = random_case(rng)
        try:
            run_case(case, counts)
        except AssertionError as exc:
            failures.append(str(exc)[:400])
    with capsys.disabled():
        print(
            f"\n[fuzz batch seed={SEED}] tried {counts['tried']}, accepted {counts['accepted']}, "
            f"rejected cleanly {counts['rejected']}, uncaught {counts['uncaught']}"
        )
    assert counts["tried"] == N_BATCH
    assert counts["uncaught"] == 0, failures[:5]
    assert counts["accepted"] + counts["rejected"] == N_BATCH
    assert counts["accepted"] >= 30 and counts["rejected"] >= 600  # both sides exercised


def test_zz_counts(capsys: pytest.CaptureFixture[str]) -> None:
    """The module's totals (every fuzz test above, when run together)."""
    with capsys.disabled():
        print(
            f"\n[fuzz total] tried {COUNTS['tried']}, accepted {COUNTS['accepted']}, rejected "
            f"cleanly {COUNTS['rejected']}, uncaught {COUNTS['uncaught']}"
        )
    assert COUNTS["uncaught"] == 0
    assert COUNTS["tried"] == COUNTS["accepted"] + COUNTS["rejected"]
