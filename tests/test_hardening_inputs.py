"""Issue 7: bad inputs through the command line -- one clean line, exit 2, never a traceback.

Every row of :data:`TABLE` is run twice:

* through the Python API (the command's function with the parsed arguments), asserting the exact
  error class (``type(exc) is ...``, not a subclass) and, for spec problems, the key path;
* through ``geocbf_spec.cli.main`` (stderr captured), asserting exit code 2, stderr is one line per
  problem, the first starting with ``error:``, and no ``Traceback`` on stdout or stderr.

A few rows also go through a real subprocess (``python -m geocbf_spec.cli`` and the installed
``geocbf`` script). The malformed specs of ``test_spec_bad_inputs.CASES`` are reused whole (they
assert the loader's paths and lines); the rows added here cover the remaining categories of issue
7: untrusted YAML in files, incompatible constraints, missing files, unwritable output folders
and bad command-line options.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from test_spec_bad_inputs import CASES as SPEC_CASES
from test_spec_bad_inputs import R3, S2, SO3

from geocbf_spec import cli
from geocbf_spec.errors import GeocbfError, OutputError, SpecError, StateError, UsageError

# A spec that simulates in a few milliseconds (for the output-folder and option rows).
FAST = R3.replace("t_final: 5.0", "t_final: 0.01")
assert FAST != R3


@dataclass(frozen=True)
class Row:
    """One bad input: files to create in a fresh folder, then the CLI arguments.

    ``files`` maps a file name to its content (``str`` is written as UTF-8, ``bytes`` as is, a
    callable gets the folder and creates whatever it needs). ``argv`` may use ``{d}`` for the
    folder. ``path`` is the expected ``SpecError.path`` (None: not a SpecError, or not checked).
    ``problems``: how many problem lines stderr has (one per problem).
    """

    id: str
    argv: tuple[str, ...]
    error: type[GeocbfError]
    path: str | None = None
    files: dict[str, str | bytes | Callable[[Path], None]] = field(default_factory=dict)
    problems: int = 1
    contains: str = ""

    def setup(self, d: Path) -> list[str]:
        for name, content in self.files.items():
            p = d / name
            if callable(content):
                content(d)
            elif isinstance(content, bytes):
                p.write_bytes(content)
            else:
                p.write_text(content, encoding="utf-8")
        return [a.format(d=d) for a in self.argv]


def check(text: str | bytes, rid: str, path: str, *, contains: str = "", problems: int = 1) -> Row:
    return Row(
        rid, ("check", "{d}/spec.yaml"), SpecError, path, {"spec.yaml": text}, problems, contains
    )


def simulate(*extra: str, files: dict | None = None, **kw) -> tuple[tuple[str, ...], dict]:
    argv = ("simulate", "{d}/spec.yaml", "--quiet", "--no-plots", *extra)
    return argv, {"spec.yaml": FAST, **(files or {})}


# --- rows reused from the loader's table: every malformed spec, now through the CLI -------------
REUSED = [check(c.text(), f"spec:{c.id}", c.path) for c in SPEC_CASES]

# --- untrusted YAML in real files ----------------------------------------------------------------
PNG = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x10\x00\x00\x00\x10\x08\x06\x00\x00\x00"
ELF = b"\x7fELF\x02\x01\x01\x00" + bytes(range(256))
BOMB = "\n".join(
    ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 10)]
    + ["name: *a9", ""]
)
UNTRUSTED = [
    check("name: !!python/object/apply:os.system ['touch {d}/pwned']\n", "python-apply", ""),
    check("name: !!python/object:collections.OrderedDict {}\n", "python-object", ""),
    check("name: !!python/object/new:builtins.int [1]\n", "python-object-new", ""),
    check("name: !!python/name:os.system\n", "python-name", ""),
    check("name: !!python/module:os\n", "python-module", ""),
    check("name: !!python/tuple [1, 2]\n", "python-tuple", ""),
    check(R3.replace("name: base-r3", "name: !custom x"), "custom-tag", ""),
    check(BOMB, "alias-bomb-file", "", contains="alias"),
    check("a: &a [*a]\n" + R3, "recursive-alias-file", "", contains="recursive"),
    check(S2.replace("mass: 1.0", "mass: 1.0\n  mass: 1.0"), "duplicate-key-same", "system.mass"),
    check(R3 + "clf: {alpha: 5.0, eps: 1.0, eta: 1.0}\n", "duplicate-section", "clf"),
    check(S2.encode().replace(b"base-s2", b"base-\xff\xfes2"), "not-utf8", "", contains="UTF-8"),
    check(S2.encode("latin-1").replace(b"base-s2", b"caf\xe9"), "latin-1", "", contains="UTF-8"),
    check(S2.encode("utf-16"), "utf-16", "", contains="UTF-16"),
    check(S2.encode("utf-32"), "utf-32", "", contains="UTF-32"),
    check(PNG, "binary-png", "", contains="binary"),
    check(ELF, "binary-elf", "", contains="binary"),
    check(R3 + "# " + "x" * (3 * 1024 * 1024) + "\n", "too-large", "", contains="too large"),
    check("name: a\x1bb\n", "escape-character", "", contains="U+001B"),
    check("", "empty-file", "", contains="empty"),
    check("\ufeff", "bom-only", "", contains="empty"),
    check("---\n...\n", "empty-document", "", contains="empty"),
    check(R3 + "---\n" + R3, "two-documents", "", contains="one YAML document"),
    check("name: " + "[" * 3000 + "]" * 3000 + "\n", "deep-nesting", "", contains="deeply"),
    check("{{{{", "yaml-garbage", "", contains="YAML"),
]

# --- bad values beyond the loader's table (the Python API adds the initial-state checks) --------
BOUNDED_R3 = R3.replace(
    "input_bounds: {lower: [-10, -10, -10], upper: [10, 10, 10]}", "input_bounds: {max_abs: 0.1}"
)
VALUES = [
    # incompatible constraints: B (the hard rows within the input box) empty at the initial state
    check(
        BOUNDED_R3.replace("q: [0.5, 0, 0]", "q: [2.9, 0, 0]").replace(
            "v: [0, 0, 0]", "v: [0.2, 0, 0]"
        ),
        "incompatible-B-empty",
        "constraints",
        contains="incompatible",
    ),
    # the g's jointly unsatisfiable at the initial state: two disjoint keep-inside balls
    check(
        R3.replace(
            "clf:",
            "  - {name: far, center: [10, 0, 0], keep: inside, radius: 1, gamma: 1, mu: 1}\nclf:",
        ),
        "disjoint-balls",
        "constraints[1]",
        contains="violates constraint 'far'",
    ),
    check(S2.replace("keep: outside", "keep: inside"), "s2-initial-outside", "constraints[0]"),
    check(
        S2.replace("v: [0, 3, 0]", "v: [0, 0, -30]").replace("q: [1, 0, 0]", "q: [0, 1, 0]"),
        "s2-initial-h-negative",
        "constraints[0]",
        contains="h = gamma g",
    ),
    # a list where a mapping is expected, and the other way round
    check(
        R3.replace("clf: {alpha: 4.0, eps: 1.0, eta: 1.0}", "clf: [4.0, 1.0, 1.0]"),
        "clf-list",
        "clf",
    ),
    check(
        R3.replace("initial:\n  q: [0.5, 0, 0]\n  v: [0, 0, 0]", "initial: [[0.5, 0, 0]]"),
        "initial-list",
        "initial",
    ),
    check(
        R3.replace(R3[R3.index("qp:") : R3.index("initial:")], "qp: [H, lambda]\n"), "qp-list", "qp"
    ),
    check(
        R3.replace("  - name: ball", "  - [ball]\n  - name: ball"),
        "constraint-item-list",
        "constraints[0]",
    ),
    check(
        R3.replace("x: {offset: 1.0, terms: [{amplitude: 0.5, frequency: 1.0}]}", "x: [1.0]"),
        "signal-list",
        "reference.x",
    ),
    check(
        R3.replace(R3[R3.index("constraints:") : R3.index("clf:")], "constraints: {ball: 1}\n"),
        "constraints-mapping",
        "constraints",
    ),
    # dimension mismatches
    check(
        SO3.replace("inertia: [1.0, 1.2, 1.5]", "inertia: [[1, 0], [0, 1]]"),
        "inertia-2x2",
        "system.inertia[0]",
        problems=3,
    ),
    check(
        SO3.replace("inertia: [1.0, 1.2, 1.5]", "inertia: [1.0, 1.2]"),
        "inertia-2",
        "system.inertia",
    ),
    check(S2.replace("H: identity", "H: [1, 2, 3, 4]"), "H-4", "qp.H"),
    check(S2.replace("H: identity", "H: [[1, 0, 0], [0, 1, 0]]"), "H-2x3", "qp.H"),
    check(
        SO3.replace("angle_deg: 10}", "angle_deg: 10}").replace(
            "q: {axis: [0, 0, 1], angle_deg: 10}", "q: [[1, 0, 0], [0, 1], [0, 0, 1]]"
        ),
        "rotation-ragged",
        "initial.q[1]",
    ),
    check(
        SO3.replace("q: {axis: [0, 0, 1], angle_deg: 10}", "q: {quaternion: [1, 0, 0, 0, 0]}"),
        "quaternion-5",
        "initial.q.quaternion",
    ),
    check(
        R3.replace("upper: [10, 10, 10]", "upper: [10, 10]"), "bounds-2", "qp.input_bounds.upper"
    ),
    check(S2.replace("v: [0, 3, 0]", "v: [0, 3, 0, 0]"), "velocity-4", "initial.v"),
    check(
        SO3.replace(
            "center: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
            "center: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]",
        ),
        "rotation-3x4",
        "constraints[0].center[0]",
        problems=3,
    ),
    # NaN / inf in more places
    check(
        SO3.replace("omega: [0, 0, 1]", "omega: [0, .nan, 1]"), "omega-nan", "reference.omega[1]"
    ),
    check(
        SO3.replace("inertia: [1.0, 1.2, 1.5]", "inertia: [1.0, .inf, 1.5]"),
        "inertia-inf",
        "system.inertia[1]",
    ),
    check(
        R3.replace("upper: [10, 10, 10]", "upper: [10, .inf, 10]"),
        "bound-inf",
        "qp.input_bounds.upper[1]",
    ),
    check(S2.replace("rate: -1.5", "rate_deg: .nan"), "rate-deg-nan", "reference.rate_deg"),
    check(R3.replace("dt: 0.001", "dt: .NaN"), "dt-nan", "simulation.dt"),
    check(
        R3.replace("frequency: 1.0", "frequency: -.Inf"),
        "frequency-inf",
        "reference.x.terms[0].frequency",
    ),
    # out-of-range angles and levels
    check(
        S2.replace("half_angle_deg: 30", "half_angle_deg: 180"),
        "s2-cone-180",
        "constraints[0].half_angle_deg",
    ),
    check(S2.replace("half_angle_deg: 30", "b: 0"), "s2-b-zero", "constraints[0].b"),
    check(S2.replace("half_angle_deg: 30", "b: 3.5"), "s2-b-3.5", "constraints[0].b"),
    check(SO3.replace("half_angle_deg: 90", "b: -1"), "so3-b-negative", "constraints[0].b"),
    check(
        S2.replace("half_angle_deg: 45", "half_angle_deg: 181"),
        "circle-181",
        "reference.half_angle_deg",
    ),
]

# --- files and folders ---------------------------------------------------------------------------


def _make_file_in_the_way(d: Path) -> None:
    (d / "blocker").write_text("not a folder\n")


def _make_results(d: Path) -> None:
    (d / "out").mkdir()
    (d / "out" / "summary.json").write_text('{"controller": "previous"}\n')


FILES = [
    Row("missing-spec", ("check", "{d}/nope.yaml"), SpecError, "", contains="does not exist"),
    Row("spec-is-a-folder", ("check", "{d}"), SpecError, "", contains="directory"),
    Row(
        "simulate-missing-spec",
        ("simulate", "{d}/nope.yaml", "--out", "{d}/out"),
        SpecError,
        "",
        contains="does not exist",
    ),
    Row(
        "out-is-a-file",
        simulate("--out", "{d}/blocker")[0],
        UsageError,
        files={**simulate()[1], "x": _make_file_in_the_way},
        contains="not a folder",
    ),
    Row(
        "out-under-a-file",
        simulate("--out", "{d}/blocker/sub")[0],
        UsageError,
        files={**simulate()[1], "x": _make_file_in_the_way},
        contains="cannot create folder",
    ),
    Row(
        "out-in-proc",
        simulate("--out", "/proc/geocbf-hardening-test/out")[0],
        UsageError,
        files=simulate()[1],
        contains="cannot create folder",
    ),
    Row(
        "out-has-results",
        simulate("--out", "{d}/out")[0],
        UsageError,
        files={**simulate()[1], "x": _make_results},
        contains="--force",
    ),
    Row(
        "schema-out-under-a-file",
        ("schema", "--out", "{d}/blocker/schema.json"),
        OutputError,
        files={"x": _make_file_in_the_way},
        contains="cannot write",
    ),
]

# --- bad command-line options --------------------------------------------------------------------
OPTIONS = [
    Row("no-command", (), UsageError, contains="required"),
    Row("unknown-command", ("frobnicate",), UsageError, contains="invalid choice"),
    Row("unknown-option", ("check", "--colour", "x.yaml"), UsageError, contains="unrecognized"),
    Row("check-no-spec", ("check",), UsageError, contains="required"),
    Row("simulate-no-out", ("simulate", "{d}/spec.yaml"), UsageError, files={"spec.yaml": FAST}),
    Row(
        "dt-not-a-number",
        simulate("--out", "{d}/o", "--dt", "fast")[0],
        UsageError,
        files=simulate()[1],
        contains="--dt",
    ),
    Row(
        "dt-negative",
        simulate("--out", "{d}/o", "--dt", "-1")[0],
        UsageError,
        files=simulate()[1],
        contains="--dt",
    ),
    Row(
        "option-dt-nan",
        simulate("--out", "{d}/o", "--dt", "nan")[0],
        UsageError,
        files=simulate()[1],
        contains="--dt",
    ),
    Row(
        "t-final-zero",
        simulate("--out", "{d}/o", "--t-final", "0")[0],
        UsageError,
        files=simulate()[1],
        contains="--t-final",
    ),
    Row(
        "t-final-inf",
        simulate("--out", "{d}/o", "--t-final", "inf")[0],
        UsageError,
        files=simulate()[1],
        contains="--t-final",
    ),
    Row(
        "record-every-zero",
        simulate("--out", "{d}/o", "--record-every", "0")[0],
        UsageError,
        files=simulate()[1],
        contains="--record-every",
    ),
    Row(
        "record-every-float",
        simulate("--out", "{d}/o", "--record-every", "1.5")[0],
        UsageError,
        files=simulate()[1],
        contains="--record-every",
    ),
    Row(
        "controller-unknown",
        simulate("--out", "{d}/o", "--controller", "lqr")[0],
        UsageError,
        files=simulate()[1],
        contains="--controller",
    ),
    Row(
        "controller-empty",
        simulate("--out", "{d}/o", "--controller", "")[0],
        UsageError,
        files=simulate()[1],
        contains="--controller",
    ),
    Row(
        "controller-no-value",
        simulate("--out", "{d}/o", "--controller")[0],
        UsageError,
        files=simulate()[1],
        contains="--controller",
    ),
    Row(
        "dt-above-t-final",
        simulate("--out", "{d}/o", "--dt", "1", "--t-final", "0.5")[0],
        UsageError,
        files=simulate()[1],
        contains="--dt",
    ),
    Row(
        "too-many-steps",
        simulate("--out", "{d}/o", "--dt", "1e-12", "--t-final", "10")[0],
        UsageError,
        files=simulate()[1],
        contains="steps",
    ),
]

VERIFY_SPEC = {"spec.yaml": FAST.replace("samples: 100", "samples: 50")}


def verify(*extra: str) -> tuple[str, ...]:
    return ("verify", "{d}/spec.yaml", "--quiet", *extra)


OPTIONS += [
    Row("verify-missing-spec", ("verify", "{d}/nope.yaml"), SpecError, "", contains="not exist"),
    Row("verify-samples-zero", verify("--samples", "0"), UsageError, files=VERIFY_SPEC),
    Row("verify-samples-text", verify("--samples", "x"), UsageError, files=VERIFY_SPEC),
    Row("verify-seed-negative", verify("--seed", "-1"), UsageError, files=VERIFY_SPEC),
    Row("verify-workers-zero", verify("--workers", "0"), UsageError, files=VERIFY_SPEC),
    Row(
        "verify-json-missing-folder",
        verify("--json", "{d}/missing/report.json"),
        UsageError,
        files=VERIFY_SPEC,
        contains="--json",
    ),
    Row("verify-replay-not-json", verify("--replay", "{{x"), UsageError, files=VERIFY_SPEC),
    Row("verify-replay-list", verify("--replay", "[1]"), UsageError, files=VERIFY_SPEC),
    Row(
        "verify-replay-nan-state",
        verify("--replay", '{{"q": [NaN, 0, 0], "v": [0, 0, 0]}}'),
        StateError,
        files=VERIFY_SPEC,
        contains="finite",
    ),
    Row("schema-out-is-a-folder", ("schema", "--out", "{d}"), OutputError, contains="folder"),
]

TABLE: list[Row] = REUSED + UNTRUSTED + VALUES + FILES + OPTIONS


def test_table_size_and_ids() -> None:
    ids = [r.id for r in TABLE]
    assert len(ids) == len(set(ids))
    assert len(TABLE) - len(REUSED) >= 60  # the new rows alone
    assert len(TABLE) >= 60 + len(REUSED)


def api_error(argv: list[str]) -> GeocbfError:
    """Run the command through the Python API (parser + command function); return its error."""
    try:
        args = cli.build_parser().parse_args(argv)
        args.func(args)
    except GeocbfError as exc:
        return exc
    raise AssertionError(f"{argv}: no error raised")


def assert_clean(rc: int, out: str, err: str, row: Row) -> list[str]:
    assert "Traceback" not in out and "Traceback" not in err, err
    assert rc == 2, (rc, err)
    lines = err.splitlines()
    assert lines and lines[0].startswith("error: "), err
    if row.problems == 1:
        assert len(lines) == 1, err
    else:  # one line per problem, each indented under the header
        assert len(lines) == row.problems + 1, err
        assert all(x.startswith("  ") for x in lines[1:]), err
    return lines


@pytest.mark.parametrize("row", TABLE, ids=lambda r: r.id)
def test_bad_input(row: Row, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = row.setup(tmp_path)
    exc = api_error(argv)
    assert type(exc) is row.error, (type(exc), exc)
    if row.path is not None:
        assert isinstance(exc, SpecError)
        assert exc.path == row.path, str(exc)
    if row.contains:
        assert row.contains in str(exc), str(exc)
    capsys.readouterr()
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    lines = assert_clean(rc, out, err, row)
    if isinstance(exc, SpecError) and exc.file:
        assert exc.file in lines[0] or exc.file in err
        if exc.line is not None:  # FILE:LINE: PATH: message
            head = f"{exc.file}:{exc.line}: " + (f"{exc.path}: " if exc.path else "")
            assert head in err, err
    assert not (tmp_path / "pwned").exists()


def test_nothing_is_executed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A python/object/apply tag is rejected before anything is constructed."""
    marker = tmp_path / "pwned"
    spec = tmp_path / "spec.yaml"
    spec.write_text(f"name: !!python/object/apply:os.system ['touch {marker}']\n" + R3[15:])
    assert cli.main(["check", str(spec)]) == 2
    assert "python" in capsys.readouterr().err
    assert not marker.exists()


def test_debug_shows_the_traceback(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(["--debug", "check", str(tmp_path / "nope.yaml")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "Traceback" in err and err.splitlines()[-1].startswith("error: ")


def test_good_spec_still_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "spec.yaml").write_text(FAST)
    assert cli.main(["check", str(tmp_path / "spec.yaml")]) == 0
    assert "OK" in capsys.readouterr().out


# --- real processes ------------------------------------------------------------------------------
SUBPROCESS_ROWS = [
    "python-apply",
    "alias-bomb-file",
    "binary-png",
    "not-utf8",
    "missing-spec",
    "incompatible-B-empty",
    "out-under-a-file",
    "unknown-option",
    "dt-negative",
]


def _geocbf_script() -> str | None:
    exe = Path(sys.executable).with_name("geocbf")
    return str(exe) if exe.exists() else shutil.which("geocbf")


@pytest.mark.parametrize("rid", SUBPROCESS_ROWS)
@pytest.mark.parametrize("how", ["module", "script"])
def test_bad_input_in_a_real_process(rid: str, how: str, tmp_path: Path) -> None:
    row = next(r for r in TABLE if r.id == rid)
    argv = row.setup(tmp_path)
    if how == "module":
        cmd = [sys.executable, "-m", "geocbf_spec.cli", *argv]
    else:
        script = _geocbf_script()
        assert script is not None, "the geocbf console script is not installed (pip install -e .)"
        cmd = [script, *argv]
    env = {**os.environ, "PYTHONWARNINGS": "error::RuntimeWarning"}
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, check=False)
    assert_clean(p.returncode, p.stdout, p.stderr, row)
    assert not (tmp_path / "pwned").exists()
