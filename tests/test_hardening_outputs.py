"""Issue 11, the output side: special files, a full disk, overwrite and mixing, locks, stdout.

* item 4: the atomic write replaces only regular files; devices, FIFOs, ``-`` and /dev/stdout
  are written into; a symlink is followed (the link stays); sockets, folders, dangling links and
  link loops are refused;
* item 2: a full disk is "no space left on device while writing PATH", leaves no partial or
  temporary file, and keeps every finished verify shard (a rerun resumes);
* item 5: ``simulate`` / ``verify --out`` refuse a folder holding another run (any file), write a
  manifest, and replace a run whole with ``--force`` (no mix of old and new files); ``--json``
  never replaces an unrelated file; a second run into a folder in use fails naming the first;
* item 11: empty paths and NUL bytes are refused for every path option; ``| head`` and stdout
  on /dev/full are clean.
"""

from __future__ import annotations

import errno
import fcntl
import functools
import hashlib
import json
import os
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_spec_bad_inputs import R3

from geocbf_spec import cli, io
from geocbf_spec.errors import OutputError
from geocbf_spec.spec import spec_json_schema
from geocbf_spec.verify import core as verify_core

ROOT = Path(__file__).resolve().parents[1]
FAST = R3.replace("t_final: 5.0", "t_final: 0.02")
OTHER = FAST.replace("name: base-r3", "name: other-r3").replace("radius: 3.0", "radius: 2.5")
SCHEMA = json.dumps(spec_json_schema(), indent=2) + "\n"


def _geocbf(*args: str, stdout: Any = subprocess.PIPE) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-m", "geocbf_spec.cli", *args],
        cwd=ROOT,
        env=env,
        timeout=120,
        stdout=stdout,
        stderr=subprocess.PIPE,
        text=True,
    )


def _one_error(err: str, *parts: str) -> None:
    assert err.count("\n") == 1 and err.startswith("error: "), err
    assert "Traceback" not in err and "internal error" not in err, err
    for p in parts:
        assert p in err, (p, err)


def _tree(d: Path) -> dict[str, bytes]:
    return {
        p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()
    }


def _no_leftovers(d: Path) -> None:
    left = [p.name for p in d.rglob("*") if p.name.startswith(".") or p.name.endswith(".tmp")]
    assert not left, left


@pytest.fixture
def specs(tmp_path: Path) -> tuple[Path, Path]:
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text(FAST)
    b.write_text(OTHER)
    return a, b


def _sim(spec: Path, out: Path, *extra: str) -> int:
    return cli.main(["simulate", str(spec), "--out", str(out), "--quiet", "--no-plots", *extra])


# ------------------------------------------------------------------ item 4: special targets
def test_schema_into_dev_full_is_disk_full_and_the_device_stays(capsys) -> None:
    assert cli.main(["schema", "--out", "/dev/full"]) == 2
    _one_error(capsys.readouterr().err, "no space left on device while writing /dev/full")
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_dev_null_is_written_into_not_replaced(tmp_path: Path, capsys) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(FAST)
    before = os.stat("/dev/null")
    assert cli.main(["schema", "--out", "/dev/null"]) == 0
    assert cli.main(["verify", str(spec), "--quiet", "--json", "/dev/null"]) in (0, 1, 3)
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino


def test_fifo_with_a_reader_receives_the_output(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    try:
        assert cli.main(["schema", "--out", str(fifo)]) == 0
    finally:
        if reader.is_alive():  # never leave the reader blocked (only if the write failed)
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        reader.join(30)
    assert got == [SCHEMA.encode()]
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_fifo_without_a_reader_is_refused_at_once(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    r = _geocbf("schema", "--out", str(fifo))  # a hang would hit the subprocess timeout
    assert r.returncode == 2
    _one_error(r.stderr, "FIFO with no reader")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_symlink_to_a_regular_file_updates_the_target_and_keeps_the_link(tmp_path: Path) -> None:
    target = tmp_path / "real.json"
    target.write_text("old\n")
    target.chmod(0o640)
    link = tmp_path / "link.json"
    link.symlink_to("real.json")
    assert cli.main(["schema", "--out", str(link)]) == 0
    assert link.is_symlink() and os.readlink(link) == "real.json"
    assert target.read_text() == SCHEMA and stat.S_IMODE(target.stat().st_mode) == 0o640
    _no_leftovers(tmp_path)


@pytest.mark.parametrize("kind", ["dangling", "loop", "socket", "folder"])
def test_other_special_targets_are_refused_and_left_alone(
    tmp_path: Path, kind: str, capsys
) -> None:
    p = tmp_path / "x.json"
    sock = None
    if kind == "dangling":
        p.symlink_to(tmp_path / "nowhere.json")
    elif kind == "loop":
        p.symlink_to(tmp_path / "y.json")
        (tmp_path / "y.json").symlink_to(p)
    elif kind == "socket":
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(p))
    else:
        p.mkdir()
    before = os.lstat(p)
    try:
        assert cli.main(["schema", "--out", str(p)]) == 2
    finally:
        if sock is not None:
            sock.close()
    words = {"dangling": "does not exist", "loop": "loop", "socket": "socket", "folder": "folder"}
    _one_error(capsys.readouterr().err, words[kind], str(p))
    after = os.lstat(p)
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)
    assert not (tmp_path / "nowhere.json").exists()
    _no_leftovers(tmp_path)


def test_dev_stdout_redirected_to_a_file_is_appended_never_replaced(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    log.write_text("earlier lines\n")
    with log.open("a") as fh:
        r = _geocbf("schema", "--out", "/dev/stdout", stdout=fh)
    assert r.returncode == 0, r.stderr
    assert log.read_text() == "earlier lines\n" + SCHEMA


def test_dash_is_stdout(capsys) -> None:
    assert cli.main(["schema", "--out", "-"]) == 0
    assert capsys.readouterr().out == SCHEMA


def test_a_special_file_in_the_shard_folder_is_refused(tmp_path: Path) -> None:
    from geocbf_spec.verify.shards import ShardStore

    store = ShardStore(tmp_path, "k" * 64, "spec", 0)
    shard = [(0, 16)]
    os.mkfifo(store.path(shard))
    with pytest.raises(OutputError, match="not a regular file"):
        store.save(shard, [])


# ----------------------------------------------------------------------- item 2: disk full
def _enospc_on(monkeypatch, name: str) -> None:
    """The write of files called ``name`` writes a few bytes, then the disk is full."""
    real = io.atomic_write

    def failing(path: Any, writer: Any, mode: str = "w", **kw: Any) -> None:
        if Path(path).name != name:
            return real(path, writer, mode, **kw)

        def half(fh: Any) -> None:
            fh.write(b"PK\x03\x04" if "b" in mode else '{"a": ')
            raise OSError(errno.ENOSPC, "No space left on device")

        return real(path, half, mode, **kw)

    monkeypatch.setattr(io, "atomic_write", failing)


def test_disk_full_on_a_fresh_simulate_leaves_nothing(
    tmp_path: Path, specs, monkeypatch, capsys
) -> None:
    out = tmp_path / "new" / "out"
    _enospc_on(monkeypatch, "summary.json")
    assert _sim(specs[0], out) == 2
    _one_error(capsys.readouterr().err, f"no space left on device while writing {out}/summary")
    assert not (tmp_path / "new").exists()  # the folders it created are gone again
    _no_leftovers(tmp_path)


def test_disk_full_in_a_plot_is_clean_and_keeps_the_previous_run(
    tmp_path: Path, specs, monkeypatch, capsys
) -> None:
    import matplotlib.figure

    out = tmp_path / "out"
    assert _sim(specs[0], out) == 0
    before = _tree(out)

    def full(self: Any, *a: Any, **k: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    capsys.readouterr()
    rc = cli.main(["simulate", str(specs[0]), "--out", str(out), "--quiet", "--force"])
    _one_error(capsys.readouterr().err, "no space left on device while writing", str(out))
    assert rc == 2 and _tree(out) == before
    _no_leftovers(tmp_path)


def _small_shards(monkeypatch) -> None:
    """verify with 1024-sample shards (several shards for a few thousand samples)."""
    monkeypatch.setattr(
        verify_core,
        "verify_spec",
        functools.partial(verify_core.verify_spec, chunk=1024, shard_chunks=1),
    )


def test_disk_full_in_a_verify_shard_keeps_finished_shards_and_resumes(
    tmp_path: Path, specs, monkeypatch, capsys
) -> None:
    _small_shards(monkeypatch)
    out = tmp_path / "v"
    argv = ["verify", str(specs[0]), "--samples", "6000", "--quiet", "--out", str(out)]
    real_savez = np.savez
    calls = {"n": 0}

    def savez(fh: Any, **arrays: Any) -> None:
        calls["n"] += 1
        if calls["n"] == 4:
            fh.write(b"PK\x03\x04 torn")
            raise OSError(errno.ENOSPC, "No space left on device")
        real_savez(fh, **arrays)

    monkeypatch.setattr(np, "savez", savez)
    assert cli.main(argv) == 2
    _one_error(capsys.readouterr().err, f"no space left on device while writing {out}/shards/")
    kept = sorted(p.name for p in (out / "shards").iterdir())
    assert len(kept) == 3 and all(n.endswith(".npz") for n in kept)
    assert sorted(p.name for p in out.iterdir()) == ["shards"]  # no report, no manifest
    _no_leftovers(tmp_path)
    monkeypatch.setattr(np, "savez", real_savez)
    assert cli.main(argv) in (0, 1, 3)  # the folder of the failed run is accepted: resume
    rep = json.loads((out / "report.json").read_text())
    assert rep["run"]["shards"] == 6 and rep["run"]["shards_resumed"] == 3
    assert rep["run"]["shard_dir"] == str(out / "shards")


# ---------------------------------------------------------- item 5: overwrite and mixing
def test_any_file_of_another_run_is_refused(tmp_path: Path, specs, capsys) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "trajectory.npz").write_bytes(b"an older run")  # no summary.json
    assert _sim(specs[0], out) == 2
    _one_error(capsys.readouterr().err, "trajectory.npz", "--force")
    assert _tree(out) == {"trajectory.npz": b"an older run"}


def test_another_specs_run_is_refused_then_replaced_whole(tmp_path: Path, specs, capsys) -> None:
    a, b = specs
    out = tmp_path / "out"
    assert _sim(a, out, "--controller", "geometric_pd,clf_qp") == 0
    before = _tree(out)
    assert {"comparison.json", "geometric_pd/summary.json", "clf_qp/trajectory.npz"} <= set(before)
    capsys.readouterr()
    assert _sim(b, out) == 2
    _one_error(capsys.readouterr().err, "another run", str(a), "--force")
    assert _tree(out) == before
    assert _sim(b, out, "--force") == 0
    after = _tree(out)
    # the whole previous run is gone: no fig-a subfolder or comparison beside fig-b's files
    assert sorted(after) == ["geocbf-run.json", "index.html", "summary.json", "trajectory.npz"]
    assert json.loads(after["summary.json"])["spec"] == str(b)
    _no_leftovers(tmp_path)


def test_the_manifest_names_the_run(tmp_path: Path, specs) -> None:
    out = tmp_path / "out"
    assert _sim(specs[0], out, "--controller", "geometric_pd,clf_qp") == 0
    m = json.loads((out / io.RUN_MANIFEST).read_text())
    assert m["geocbf_run"] == io.MANIFEST_FORMAT and m["command"] == "simulate"
    assert m["spec_sha256"] == hashlib.sha256(specs[0].read_bytes()).hexdigest()
    assert m["argv"][:3] == ["geocbf", "simulate", str(specs[0])]
    assert m["controllers"] == ["geometric_pd", "clf_qp"] and m["version"]
    assert m["files"] == sorted(_tree(out))
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~io._UMASK  # not mkdtemp's 0700


def test_a_previous_run_of_the_same_spec_needs_force(tmp_path: Path, specs, capsys) -> None:
    out = tmp_path / "out"
    assert _sim(specs[0], out) == 0
    capsys.readouterr()
    assert _sim(specs[0], out) == 2
    _one_error(capsys.readouterr().err, "previous simulate run of this spec", "--force")


def test_force_never_deletes_files_that_are_not_geocbf_outputs(
    tmp_path: Path, specs, capsys
) -> None:
    out = tmp_path / "out"
    assert _sim(specs[0], out) == 0
    (out / "notes.txt").write_text("mine\n")
    (out / "clf_qp").mkdir()
    (out / "clf_qp" / "thesis.tex").write_text("mine too\n")
    before = _tree(out)
    capsys.readouterr()
    assert _sim(specs[0], out, "--force") == 2
    _one_error(capsys.readouterr().err, "not geocbf outputs", "notes.txt", "clf_qp/thesis.tex")
    assert _tree(out) == before


def test_force_in_place_when_the_folder_is_the_current_directory(
    tmp_path: Path, specs, monkeypatch
) -> None:
    out = tmp_path / "out"
    assert _sim(specs[0], out, "--controller", "geometric_pd,clf_qp") == 0
    monkeypatch.chdir(out)
    assert _sim(specs[1], Path("."), "--force") == 0
    assert sorted(_tree(out)) == ["geocbf-run.json", "index.html", "summary.json", "trajectory.npz"]
    _no_leftovers(tmp_path)


def test_force_without_an_atomic_exchange_still_leaves_one_run(
    tmp_path: Path, specs, monkeypatch
) -> None:
    out = tmp_path / "out"
    assert _sim(specs[0], out, "--controller", "geometric_pd,clf_qp") == 0
    monkeypatch.setattr(io, "_exchange", lambda a, b: False)
    assert _sim(specs[1], out, "--force") == 0
    assert sorted(_tree(out)) == ["geocbf-run.json", "index.html", "summary.json", "trajectory.npz"]
    _no_leftovers(tmp_path)


def test_verify_out_refuses_another_specs_report(tmp_path: Path, specs, capsys) -> None:
    a, b = specs
    out = tmp_path / "v"
    assert cli.main(["verify", str(a), "--quiet", "--out", str(out)]) in (0, 1, 3)
    before = _tree(out)
    assert "report.json" in before and any(k.startswith("shards/") for k in before)
    capsys.readouterr()
    assert cli.main(["verify", str(b), "--quiet", "--out", str(out)]) == 2
    _one_error(capsys.readouterr().err, "another run", str(a), "--force")
    assert _tree(out) == before
    # the same spec again: accepted, its shards reused
    assert cli.main(["verify", str(a), "--quiet", "--out", str(out)]) in (0, 1, 3)
    rep = json.loads((out / "report.json").read_text())
    assert rep["run"]["shards_resumed"] == rep["run"]["shards"]
    # --force replaces the whole run, the other spec's shards included
    assert cli.main(["verify", str(b), "--quiet", "--out", str(out), "--force"]) in (0, 1, 3)
    rep = json.loads((out / "report.json").read_text())
    assert rep["spec"]["name"] == "other-r3" and rep["run"]["shard_dir"] == str(out / "shards")
    assert not set(before) & {k for k in _tree(out) if k.startswith("shards/")}
    _no_leftovers(tmp_path)


def test_verify_json_never_replaces_an_unrelated_file(tmp_path: Path, specs, capsys) -> None:
    a = specs[0]
    other = tmp_path / "notes.json"
    other.write_text('{"my": "data"}\n')
    argv = ["verify", str(a), "--quiet", "--json"]
    assert cli.main([*argv, str(other)]) == 2
    _one_error(capsys.readouterr().err, "--json", "not a geocbf verify report", "--force")
    assert other.read_text() == '{"my": "data"}\n'
    rep = tmp_path / "report.json"
    assert cli.main([*argv, str(rep)]) in (0, 1, 3)
    assert cli.main([*argv, str(rep)]) in (0, 1, 3)  # a previous report is replaced
    assert cli.main([*argv, str(other), "--force"]) in (0, 1, 3)
    assert json.loads(other.read_text())["verdict"] in ("pass", "fail", "inconclusive")
    capsys.readouterr()
    out = tmp_path / "v"
    out.mkdir()
    assert cli.main([*argv, str(out / "r.json"), "--out", str(out)]) == 2
    _one_error(capsys.readouterr().err, "inside --out")


def test_out_inside_another_run_is_refused(tmp_path: Path, specs, capsys) -> None:
    out = tmp_path / "out"
    assert _sim(specs[0], out, "--controller", "geometric_pd,clf_qp") == 0
    before = _tree(out)
    capsys.readouterr()
    assert _sim(specs[1], out / "clf_qp", "--force") == 2
    _one_error(capsys.readouterr().err, "inside the geocbf run folder", str(out))
    assert cli.main(["verify", str(specs[0]), "--quiet", "--out", str(out / "shards")]) == 2
    assert _tree(out) == before


def test_out_through_a_symlink_replaces_the_folder_and_keeps_the_link(
    tmp_path: Path, specs
) -> None:
    (tmp_path / "real").mkdir()
    link = tmp_path / "link"
    link.symlink_to("real")
    assert _sim(specs[0], link) == 0
    assert _sim(specs[1], link, "--force") == 0
    assert link.is_symlink() and os.readlink(link) == "real"
    assert json.loads((tmp_path / "real" / "summary.json").read_text())["spec"] == str(specs[1])
    _no_leftovers(tmp_path)


def test_staging_left_by_a_killed_run_is_removed_by_the_next(tmp_path: Path, specs) -> None:
    out = tmp_path / "out"
    assert _sim(specs[0], out) == 0
    before = _tree(out)
    stale = tmp_path / ".out.geocbf-stage-killed"  # what kill -9 mid-run leaves
    (stale / "clf_qp").mkdir(parents=True)
    (stale / "clf_qp" / "summary.json").write_text("{}")
    assert _tree(out) == before  # the killed run never touched the folder itself
    assert _sim(specs[1], out, "--force") == 0
    assert not stale.exists()
    _no_leftovers(tmp_path)


def test_names_of_255_bytes_still_work(tmp_path: Path, specs) -> None:
    long = "n" * 255
    assert _sim(specs[0], tmp_path / long) == 0
    assert cli.main(["schema", "--out", str(tmp_path / (long[:250] + ".json"))]) == 0
    _no_leftovers(tmp_path)


# ------------------------------------------------------------------------ concurrency
def test_a_folder_in_use_is_refused_naming_the_holder(tmp_path: Path, specs, capsys) -> None:
    out = tmp_path / "out"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert _sim(specs[0], out) == 2
        _one_error(capsys.readouterr().err, f"is in use by another geocbf run (pid {os.getpid()})")
        assert cli.main(["verify", str(specs[0]), "--quiet", "--out", str(out)]) == 2
        _one_error(capsys.readouterr().err, "in use")
    finally:
        os.close(fd)
    assert list(out.iterdir()) == []
    assert _sim(specs[0], out) == 0  # released: the next run goes ahead


def test_two_concurrent_simulate_runs_into_one_folder(tmp_path: Path, specs) -> None:
    long = tmp_path / "long.yaml"
    long.write_text(R3.replace("t_final: 5.0", "t_final: 20.0"))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    argv = ["simulate", str(long), "--out", str(out), "--quiet", "--no-plots"]
    first = subprocess.Popen(
        [sys.executable, "-m", "geocbf_spec.cli", *argv],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for _ in range(1200):  # the first run holds the lock once its staging folder exists
            if any(p.name.startswith(".out.geocbf-stage-") for p in tmp_path.iterdir()):
                break
            if first.poll() is not None:
                break
            time.sleep(0.05)
        done_before = (out / "summary.json").exists()
        second = _geocbf("simulate", str(specs[0]), "--out", str(out), "--quiet", "--no-plots")
        in_use = f"in use by another geocbf run (pid {first.pid})"
        assert second.returncode == 2
        if done_before:  # the first run was faster than us: the second finds its results
            assert "--force" in second.stderr
        elif first.poll() is None and not (out / "summary.json").exists():
            _one_error(second.stderr, in_use)  # the normal case: the first is still running
        else:  # the first published its results while the second ran (CI saw it, with the
            # first process still exiting): either answer is the one clean error line
            assert in_use in second.stderr or "--force" in second.stderr, second.stderr
            assert second.stderr.count("\n") == 1 and "Traceback" not in second.stderr
        assert first.wait(300) == 0, first.stderr.read() if first.stderr else ""
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["spec"] == str(long)
    assert sorted(_tree(out)) == ["geocbf-run.json", "index.html", "summary.json", "trajectory.npz"]
    _no_leftovers(tmp_path)


# ----------------------------------------------------------- item 11: empty and NUL paths
PATH_CASES = [
    ("check", "{p}"),
    ("simulate", "{spec}", "--out", "{p}"),
    ("simulate", "{p}", "--out", "o"),
    ("verify", "{p}"),
    ("verify", "{spec}", "--out", "{p}"),
    ("verify", "{spec}", "--json", "{p}"),
    ("schema", "--out", "{p}"),
    ("testgen", "{spec}", "-o", "{p}"),
    ("testgen", "{p}"),
]


@pytest.mark.parametrize("bad", ["", "x\x00y"], ids=["empty", "nul"])
@pytest.mark.parametrize("case", PATH_CASES, ids=[" ".join(c) for c in PATH_CASES])
def test_empty_and_nul_paths_are_refused(
    tmp_path: Path, monkeypatch, capsys, case: tuple[str, ...], bad: str
) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(FAST)
    monkeypatch.chdir(tmp_path)
    argv = [a.format(p=bad, spec=spec) for a in case]
    assert cli.main(argv) == 2
    _one_error(capsys.readouterr().err, "expected a path")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]  # nothing written here


# ----------------------------------------------------------------------- item 11: stdout
def test_stdout_closed_early_exits_quietly() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    spec = str(ROOT / "specs/paper_fig2_point_mass.yaml")
    for argv in (["schema"], ["check", spec]):
        p = subprocess.Popen(
            [sys.executable, "-m", "geocbf_spec.cli", *argv],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        assert p.stdout is not None and p.stderr is not None
        p.stdout.close()  # the reader (| head) is gone before anything is written
        err = p.stderr.read().decode()
        assert p.wait(120) == cli.EXIT_BROKEN_PIPE == 141
        assert err == "", err


@pytest.mark.parametrize(
    "argv",
    [["schema"], ["schema", "--out", "-"], ["check", "specs/paper_fig2_point_mass.yaml"]],
    ids=["schema", "schema-out-dash", "check"],
)
def test_stdout_on_a_full_disk_is_one_clean_error(argv: list[str]) -> None:
    with open("/dev/full", "w") as full:
        r = _geocbf(*argv, stdout=full)
    assert r.returncode == 2
    assert r.stderr == "error: no space left on device while writing stdout\n"
