"""Issue 11, spec loader and CLI inputs: tags at the top level, YAML 1.1 readings that change
meaning, special files (FIFOs, loops, devices), long error lists, long simulations, --version,
and hostile initial states. Every case must be one clean SpecError / UsageError (exit 2).
"""

from __future__ import annotations

import errno
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_spec_bad_inputs import R3

import geocbf_spec
from geocbf_spec import cli
from geocbf_spec.errors import SpecError, UsageError
from geocbf_spec.fast.cdaqp import status_line
from geocbf_spec.io import package_version
from geocbf_spec.spec import (
    MAX_BYTES,
    MAX_LISTED_PROBLEMS,
    load_spec,
    parse_spec_text,
    parse_yaml,
    read_spec_bytes,
    validate_spec_data,
)
from geocbf_spec.spec import loader as loader_mod
from geocbf_spec.spec.models import INTERACTIVE_MAX_STEPS, MAX_RECORDS

ROOT = Path(__file__).resolve().parents[1]
FAST = R3.replace("t_final: 5.0", "t_final: 0.1")  # 100 steps of dt = 1e-3
assert FAST != R3


def run_cli(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-m", "geocbf_spec.cli", *argv],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def spec_error(text: str) -> SpecError:
    with pytest.raises(SpecError) as info:
        parse_spec_text(text, source="s.yaml")
    return info.value


# --- item 6: a tag on the top-level node ---

TOP_TAGS = [  # (id, text, the tag as the message shows it, line)
    ("apply", "!!python/object/apply:os.system ['touch {m}']\n", "!!python/object/apply:os", 1),
    ("object", "!!python/object:os.Foo {a: 1}\n", "!!python/object:os.Foo", 1),
    ("custom-map", "\n!custom\nname: x\n", "!custom", 2),
    ("verbatim", "!<tag:yaml.org,2002:python/object/apply:os.system> ['touch {m}']\n", "python", 1),
    (
        "directive",
        "%TAG !p! tag:yaml.org,2002:python/\n---\n!p!object/apply:os.system [x]\n",
        "",
        3,
    ),
    ("set", "!!set {name, system}\n", "!!set", 1),
    ("omap", "!!omap [name: x]\n", "!!omap", 1),
    ("binary", "!!binary aGVsbG8=\n", "!!binary", 1),
]


@pytest.mark.parametrize(
    ("text", "shown", "line"), [t[1:] for t in TOP_TAGS], ids=[t[0] for t in TOP_TAGS]
)
def test_top_level_tag_is_reported_as_a_tag(
    tmp_path: Path, text: str, shown: str, line: int
) -> None:
    marker = tmp_path / "pwned"
    err = spec_error(text.replace("{m}", str(marker)))
    msg = str(err)
    assert "tag" in msg and "only plain YAML is accepted" in msg, msg
    assert shown in msg, msg
    assert "expected a mapping" not in msg, msg
    assert err.line == line and "\n" not in msg
    assert not marker.exists()


def test_top_level_tag_message_matches_the_nested_one() -> None:
    top = str(spec_error("!!python/object/apply:os.system ['true']\n"))
    nested = str(spec_error("name: !!python/object/apply:os.system ['true']\n"))
    assert top == nested  # same text, same line (1)


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("name: !!set {a, b}\n", 1),
        ("name: x\nq: !!omap [a: 1]\n", 2),
        ("name: x\nq: !!pairs [a: 1]\n", 2),
        ("name: !!binary aGVsbG8=\n", 1),
        ("name: !!timestamp 2001-12-14\n", 1),
        ("? !!python/name:os.system x\n: 1\n", 1),  # a tag on a key
        ("a: [1, {b: !!python/tuple [1, 2]}]\n", 1),
    ],
)
def test_nested_non_plain_tags_are_refused(text: str, line: int) -> None:
    err = spec_error(text)
    assert "tag" in str(err) and "only plain YAML" in str(err), str(err)
    assert err.line == line


def test_plain_tags_and_merge_keys_still_work() -> None:
    data, _ = parse_yaml("a: !!str 5\nb: !!float 2\nc: &x {d: 1}\ne:\n  <<: *x\n  f: !!bool true\n")
    assert data == {"a": "5", "b": 2.0, "c": {"d": 1}, "e": {"d": 1, "f": True}}


# --- item 11: YAML 1.1 readings that silently change meaning ---

PHASE = "terms: [{amplitude: 0.5, frequency: 1.0}]"
assert PHASE in R3


@pytest.mark.parametrize(
    ("value", "meant"),
    [("1:30", "90"), ("-1:30", "-90"), ("1:30.5", "90.5"), ("!!int '1:30'", "90")],
)
def test_sexagesimal_is_refused_with_key_and_line(value: str, meant: str) -> None:
    text = R3.replace(PHASE, f"terms: [{{amplitude: 0.5, frequency: 1.0, phase: {value}}}]")
    err = spec_error(text)
    assert err.path == "reference.x.terms[0].phase"
    assert err.line == 7
    msg = str(err)
    assert "decimal" in msg and "base 60" in msg and meant in msg, msg
    assert msg.startswith("s.yaml:7: reference.x.terms[0].phase: expected a decimal number")


@pytest.mark.parametrize(
    ("value", "fix"), [("010", "10"), ("-010", "-10"), ("09", "9"), ("00", "0")]
)
def test_leading_zero_integers_are_refused(value: str, fix: str) -> None:
    err = spec_error(R3.replace("seed: 0", f"seed: {value}"))
    assert err.path == "verification.seed"
    assert "decimal" in str(err) and f"write {fix} " in str(err), str(err)


@pytest.mark.parametrize(
    ("value", "expected"),
    [("0x1F", 31), ("0b101", 5), ("1_000", 1000), ("0", 0), ("7", 7), ("+7", 7)],
)
def test_unambiguous_integer_forms_are_kept(value: str, expected: int) -> None:
    spec = parse_spec_text(R3.replace("seed: 0", f"seed: {value}"))
    assert spec.verification.seed == expected


def test_decimal_floats_with_a_leading_zero_are_kept() -> None:
    spec = parse_spec_text(R3.replace("mass: 1.0", "mass: 01.5"))
    assert spec.system.mass == 1.5


@pytest.mark.parametrize("word", ["yes", "no", "on", "off", "Yes", "OFF"])
def test_yes_no_on_off_are_text(word: str) -> None:
    # as a bool field: refused (YAML 1.1 read it as a bool, YAML 1.2 as text)
    err = spec_error(
        R3.replace("simulation: {t_final: 5.0", f"simulation: {{project: {word}, t_final: 5.0")
    )
    assert err.path == "simulation.project"
    assert f"expected true or false, got {word!r}" in str(err), str(err)
    # as a number: the text is named as written
    err = spec_error(R3.replace("mass: 1.0", f"mass: {word}"))
    assert err.path == "system.mass" and repr(word) in str(err), str(err)
    # as a name: it is the name
    spec = parse_spec_text(R3.replace("name: ball", f"name: {word}"))
    assert spec.constraints[0].name == word


@pytest.mark.parametrize("word", ["true", "True", "TRUE", "false", "False", "FALSE"])
def test_true_false_are_still_booleans(word: str) -> None:
    spec = parse_spec_text(
        R3.replace("simulation: {t_final: 5.0", f"simulation: {{project: {word}, t_final: 5.0")
    )
    assert spec.simulation.project is (word.lower() == "true")


def test_on_as_a_key_is_a_key_name() -> None:
    err = spec_error(R3 + "on: 1\n")
    assert err.path == "on" and "unknown key 'on'" in str(err), str(err)
    assert err.line == R3.count("\n") + 1


def test_dates_and_equals_are_text() -> None:
    spec = parse_spec_text(
        R3.replace("name: base-r3", "name: 2001-12-14").replace("name: ball", "name: '='")
    )
    assert spec.name == "2001-12-14"
    data, _ = parse_yaml("=: 1\na: =\n")
    assert data == {"=": 1, "a": "="}


@pytest.mark.parametrize(
    ("old", "new", "path", "word"),
    [
        ("mass: 1.0", "mass: .nan", "system.mass", "finite"),
        ("mass: 1.0", "mass: .inf", "system.mass", ""),
        ("t_final: 5.0", "t_final: .inf", "simulation.t_final", ""),
        ("q: [0.5, 0, 0]", "q: [.nan, 0, 0]", "initial.q[0]", "finite"),
        ("mass: 1.0", "mass: 1e400", "system.mass", "double-precision"),
        ("mass: 1.0", "mass: -1.5e999", "system.mass", "double-precision"),
    ],
)
def test_non_finite_numbers_are_refused(old: str, new: str, path: str, word: str) -> None:
    err = spec_error(R3.replace(old, new))
    assert err.path == path, str(err)
    assert word in str(err)


# --- items 3 and 11: special files, size bound before reading ---


@pytest.fixture
def spec_file(tmp_path: Path) -> Path:
    p = tmp_path / "spec.yaml"
    p.write_text(FAST)
    return p


def test_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "spec.yaml"
    os.mkfifo(fifo)
    for argv in (("check", str(fifo)), ("simulate", str(fifo), "--out", str(tmp_path / "o"))):
        res = run_cli(*argv, timeout=60)  # before the fix: blocked forever on open()
        assert res.returncode == 2, res.stderr
        assert res.stderr.startswith("error: ") and res.stderr.count("\n") == 1, res.stderr
        assert "is a FIFO (named pipe), not a regular file" in res.stderr
    with pytest.raises(SpecError, match="FIFO"):
        read_spec_bytes(fifo)


def test_fifo_swapped_in_after_the_stat_is_caught_by_fstat(
    tmp_path: Path, monkeypatch, spec_file: Path
) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    regular = os.stat(spec_file)
    monkeypatch.setattr(loader_mod.os, "stat", lambda p, *a, **k: regular)  # the race
    with pytest.raises(SpecError, match="FIFO"):  # opened non-blocking, fstat refuses
        read_spec_bytes(fifo)


def test_symlinks(tmp_path: Path, spec_file: Path) -> None:
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    with pytest.raises(SpecError, match="symlink loop") as info:
        load_spec(tmp_path / "a")
    assert "does not exist" not in str(info.value)
    (tmp_path / "dangling").symlink_to(tmp_path / "missing.yaml")
    with pytest.raises(SpecError, match="symlink to a missing file"):
        load_spec(tmp_path / "dangling")
    (tmp_path / "good").symlink_to(spec_file)
    assert load_spec(tmp_path / "good").name == "base-r3"


def test_folder_device_socket(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match="is a folder"):
        load_spec(tmp_path)
    with pytest.raises(SpecError, match="character device"):
        load_spec("/dev/null")
    sock = tmp_path / "s"
    s = socket.socket(socket.AF_UNIX)
    try:
        s.bind(str(sock))
        with pytest.raises(SpecError, match="socket"):
            load_spec(sock)
    finally:
        s.close()


def test_missing_and_not_a_folder(tmp_path: Path, spec_file: Path) -> None:
    with pytest.raises(SpecError, match="does not exist"):
        load_spec(tmp_path / "nope.yaml")
    with pytest.raises(SpecError, match="not a folder"):
        load_spec(spec_file / "x.yaml")


def test_permission_denied(monkeypatch, spec_file: Path) -> None:
    def denied(*a, **k):  # the tests may run as root, who reads everything
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(loader_mod.os, "open", denied)
    with pytest.raises(SpecError, match="permission denied") as info:
        load_spec(spec_file)
    assert info.value.file == str(spec_file)


@pytest.mark.parametrize("bad", ["spec\x00.yaml", "", 123, None, 1.5])
def test_bad_path_values(bad: object) -> None:
    with pytest.raises(SpecError) as info:
        load_spec(bad)  # type: ignore[arg-type]
    assert "\x00" not in str(info.value)


def test_nul_in_path_through_the_cli() -> None:
    res = cli.main(["check", "a\x00b.yaml"])
    assert res == 2


def test_size_is_checked_before_reading(tmp_path: Path, monkeypatch) -> None:
    big = tmp_path / "big.yaml"
    with open(big, "wb") as fh:  # sparse: 5 GB that take no disk
        fh.truncate(5 * 1024**3)
    reads: list[int] = []
    real_read = os.read
    monkeypatch.setattr(loader_mod.os, "read", lambda fd, n: reads.append(n) or real_read(fd, n))
    with pytest.raises(SpecError, match="too large") as info:
        read_spec_bytes(big, "verify target")
    assert reads == []
    assert str(5 * 1024**3) in str(info.value) and "verify target" in str(info.value)


def test_read_is_bounded_even_if_the_file_grows(tmp_path: Path, monkeypatch) -> None:
    p = tmp_path / "grows.yaml"
    p.write_bytes(b"x" * 1000)
    small = os.stat(p)
    monkeypatch.setattr(loader_mod.os, "fstat", lambda fd: small)
    p.write_bytes(b"x" * 5000)  # grew after the stat
    monkeypatch.setattr(loader_mod.os, "stat", lambda *a, **k: small)
    with pytest.raises(SpecError, match="too large"):
        read_spec_bytes(p, max_bytes=2000)
    assert read_spec_bytes(p, max_bytes=5000) == b"x" * 5000


def test_read_spec_bytes_names_what_it_reads(tmp_path: Path, spec_file: Path) -> None:
    assert read_spec_bytes(spec_file) == FAST.encode()
    assert read_spec_bytes(os.fsencode(spec_file)) == FAST.encode()  # type: ignore[arg-type]
    with pytest.raises(SpecError, match="the campaign file does not exist") as info:
        read_spec_bytes(tmp_path / "c.yaml", what="campaign")
    assert info.value.file == str(tmp_path / "c.yaml")
    assert MAX_BYTES == 2 * 1024 * 1024


# --- item 11: a capped problem list ---


def many_bad_constraints(n: int) -> str:
    i, j = R3.index("constraints:"), R3.index("clf:")
    items = "".join(
        f"  - {{name: c{k}, center: [0, 0, 0], keep: inside, radius: -1, gamma: 1, mu: 1}}\n"
        for k in range(n)
    )
    return R3[:i] + "constraints:\n" + items + R3[j:]


def test_long_problem_lists_are_capped() -> None:
    err = spec_error(many_bad_constraints(10_000))
    lines = str(err).splitlines()
    assert lines[0] == "s.yaml: 10000 problems in the spec:"
    assert len(lines) == 1 + MAX_LISTED_PROBLEMS + 1
    assert lines[-1] == f"  ... and {10_000 - MAX_LISTED_PROBLEMS} more problems"
    assert len(err.errors) == 10_000  # the API keeps them all


@pytest.mark.parametrize(
    ("n", "tail"),
    [(MAX_LISTED_PROBLEMS, None), (MAX_LISTED_PROBLEMS + 1, "  ... and 1 more problem")],
)
def test_problem_cap_boundary(n: int, tail: str | None) -> None:
    lines = str(spec_error(many_bad_constraints(n))).splitlines()
    if tail is None:
        assert len(lines) == 1 + n and "more problem" not in lines[-1]
    else:
        assert lines[-1] == tail and len(lines) == 1 + MAX_LISTED_PROBLEMS + 1


def test_problem_cap_through_the_cli(tmp_path: Path, capsys) -> None:
    p = tmp_path / "many.yaml"
    p.write_text(many_bad_constraints(500))
    assert cli.main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 + MAX_LISTED_PROBLEMS + 1
    assert "... and 480 more problems" in err


# --- item 3: long simulations are refused up front, overridable, and show their size ---


def test_long_simulation_is_refused_with_its_estimate(
    spec_file: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "o"
    assert cli.main(["simulate", str(spec_file), "--out", str(out), "--t-final", "1e5"]) == 2
    err = capsys.readouterr().err
    assert "1e+08 steps" in err and "--max-steps 100000000" in err, err
    assert err.count("\n") == 1 and not out.exists()
    # every controller counts
    argv = [
        "simulate",
        str(spec_file),
        "--out",
        str(out),
        "--t-final",
        "5e3",
        "--controller",
        "all",
    ]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "for each of 5 controller(s)" in err and "--max-steps 25000000" in err, err
    assert INTERACTIVE_MAX_STEPS == 2 * 10**7


def test_max_steps_overrides_the_limit(spec_file: Path, tmp_path: Path, capsys) -> None:
    base = ["simulate", str(spec_file), "--no-plots"]
    assert cli.main([*base, "--out", str(tmp_path / "a"), "--max-steps", "99"]) == 2
    assert "the run needs about 100 steps" in capsys.readouterr().err
    assert cli.main([*base, "--out", str(tmp_path / "b"), "--max-steps", "1e2"]) == 0
    err = capsys.readouterr().err
    assert "simulate clf_cbf_qp: 100 steps" in err  # the size is shown before it runs
    assert (tmp_path / "b" / "summary.json").exists()
    assert cli.main([*base, "--out", str(tmp_path / "c"), "--quiet"]) == 0
    assert "steps" not in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["0", "-5", "abc", "1.5", "nan", "inf", "1e400", ""])
def test_max_steps_values(spec_file: Path, tmp_path: Path, bad: str, capsys) -> None:
    argv = ["simulate", str(spec_file), "--out", str(tmp_path / "o"), "--max-steps", bad]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "--max-steps" in err and "positive integer" in err and err.count("\n") == 1, err


def test_too_many_recorded_states_are_refused(spec_file: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "o"
    argv = ["simulate", str(spec_file), "--out", str(out), "--t-final", "1e4", "--max-steps", "1e7"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "--record-every 3 or more" in err and f"{MAX_RECORDS:.3g}" in err, err
    assert not out.exists()


def test_max_steps_is_passed_to_an_api_that_takes_it() -> None:
    def with_limit(spec, *, max_steps=None): ...

    def without(spec): ...

    assert cli._max_steps_option(with_limit, 7) == {"max_steps": 7}
    assert cli._max_steps_option(without, 7) == {}


# --- item 12: --version ---


def test_version() -> None:
    res = run_cli("--version")
    assert res.returncode == 0, res.stderr
    # issue 17: the one-line note on which solve the compiled step uses
    assert res.stdout.strip() == f"geocbf {package_version()} ({status_line()})"
    assert res.stdout.strip().split()[1] == geocbf_spec.__version__


def test_version_without_installed_metadata(monkeypatch) -> None:
    import importlib.metadata as md

    def missing(name: str) -> str:
        raise md.PackageNotFoundError(name)

    monkeypatch.setattr(md, "version", missing)
    assert package_version() == geocbf_spec.__version__


# --- item 10: hostile initial states are SpecErrors with the right path ---


@pytest.mark.parametrize(
    ("q", "path", "word"),
    [
        (["1", 0, 0], "initial.q[0]", "remove the quotes"),
        ("abc", "initial.q", "3-vector"),
        ([True, 0, 0], "initial.q[0]", "true/false"),
        (True, "initial.q", "3-vector"),
        ([1 + 2j, 0, 0], "initial.q[0]", "complex"),
        (1j, "initial.q", "3-vector"),
        (np.array([1 + 0j, 0, 0]), "initial.q[0]", "complex"),
        (np.array([True, False, False]), "initial.q[0]", "true/false"),
        (np.array(["1", "2", "3"]), "initial.q[0]", "remove the quotes"),
        (np.array([[0.5, 0, 0]]), "initial.q", "expected a list of 3 items"),
        (b"abc", "initial.q", "3-vector"),
        ([float("nan"), 0, 0], "initial.q[0]", "finite"),
    ],
    ids=lambda x: repr(x)[:20],
)
def test_hostile_initial_states(q: object, path: str, word: str) -> None:
    data, _ = parse_yaml(R3)
    data["initial"]["q"] = q
    with pytest.raises(SpecError) as info:
        validate_spec_data(data)
    err = info.value
    assert err.path == path, str(err)
    assert word in str(err) and "missing required key" not in str(err), str(err)


@pytest.mark.parametrize(
    ("q", "path"),
    [("['1', 0, 0]", "initial.q[0]"), ("[true, 0, 0]", "initial.q[0]"), ("yes", "initial.q")],
)
def test_hostile_initial_states_in_yaml(q: str, path: str) -> None:
    err = spec_error(R3.replace("q: [0.5, 0, 0]", f"q: {q}"))
    assert err.path == path and err.line == 22, str(err)


def test_usage_error_is_the_type_of_cli_refusals(spec_file: Path, tmp_path: Path) -> None:
    args = cli.build_parser().parse_args(
        ["simulate", str(spec_file), "--out", str(tmp_path / "o"), "--t-final", "1e5"]
    )
    with pytest.raises(UsageError):
        cli.cmd_simulate(args)
