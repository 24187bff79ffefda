"""Issue 11, ``geocbf verify`` inputs and scale: scheduler addresses and connect timeout, replayed
states, seed bounds, the margin's constraint limit, planned work and ETA, typed API errors, worker
processes that die with the driver, and the target read only after a size check.

Every case ends in one clean ``error:`` line and exit 2 (or a typed ``GeocbfError`` from the
API), never a traceback, a hang or an unbounded allocation.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.cli import main
from geocbf_spec.errors import GeocbfError, SpecError, StateError, UsageError
from geocbf_spec.verify import box_margin, verify_spec
from geocbf_spec.verify import limits as limits_mod
from geocbf_spec.verify import margin as margin_mod
from geocbf_spec.verify import shards as shards_mod
from geocbf_spec.verify.cli import _progress, parse_replay, replay_state
from geocbf_spec.verify.limits import MAX_SEED, MAX_SWEEP_VARIANTS
from geocbf_spec.verify.margin import check_margin_size, margin_candidates, margin_linprog
from geocbf_spec.verify.sweep import check_grid_size

ROOT = Path(__file__).resolve().parents[1]
R3 = ROOT / "specs/paper_fig2_point_mass.yaml"
SO3 = ROOT / "specs/so3_rigid_body_cones.yaml"
# small, fast settings (several shards)
KW = dict(
    samples=3000,
    seed=1,
    chunk=512,
    shard_chunks=2,
    probes=16,
    lipschitz_pairs=4,
    margin_pairs=50,
    on_d_samples=50,
)
SMALL_SETTINGS = "{probes: 16, lipschitz_pairs: 4, margin_pairs: 50, on_d_samples: 50}"


@pytest.fixture(scope="module")
def r3_spec():
    return gc.load_spec(R3)


def _one_error(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert "Traceback" not in cap.err + cap.out
    last = err.splitlines()[-1]
    assert last.startswith("error: "), err
    for n in needles:
        assert n in last, (n, last)
    return last


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}


def _run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "geocbf_spec.cli", *args],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# ------------------------------------------------------------------------------ 1. scheduler
@pytest.mark.parametrize(
    "address",
    [
        "garbage",
        "",
        "http://127.0.0.1:8786",
        "inproc",
        "inproc://",
        "inproc://10.0.0.1/1/1",  # another process's in-process cluster
        "tls://127.0.0.1:8786",
        "tcp://127.0.0.1",
        "tcp://127.0.0.1:0",
        "tcp://127.0.0.1:70000",
        "tcp://:8786",
        "tcp://host name:8786",
        "tcp://127.0.0.1:8786/path",
        "tcp://127.0.0.1:8786\n",
    ],
)
def test_bad_scheduler_address_is_a_usage_error(address, capsys):
    code = main(["verify", str(R3), "--samples", "100", "--quiet", "--scheduler", address])
    assert code == 2
    _one_error(capsys, "--scheduler", "tcp://HOST:PORT")


def test_bad_scheduler_in_the_api(r3_spec):
    for bad in ("http://x:1", 8786, b"tcp://127.0.0.1:1"):
        with pytest.raises(UsageError, match=r"tcp://HOST:PORT"):
            verify_spec(r3_spec, scheduler=bad, **KW)
    for t in (0, -1, float("nan"), float("inf"), "10", True, 1e9):
        with pytest.raises(UsageError, match="scheduler_timeout"):
            verify_spec(r3_spec, scheduler="tcp://127.0.0.1:1", scheduler_timeout=t, **KW)


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "1e9"])
def test_bad_scheduler_timeout_option(value, capsys):
    argv = ["verify", str(R3), "--quiet", "--scheduler", "tcp://127.0.0.1:1"]
    assert main([*argv, "--scheduler-timeout", value]) == 2
    _one_error(capsys, "--scheduler-timeout")


class _SilentServer:
    """A TCP server on 127.0.0.1 that accepts every connection and never sends a byte (or sends
    ``reply``, then maybe closes)."""

    def __init__(self, reply: bytes = b"", close: bool = False) -> None:
        self.reply, self.close = reply, close
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.accepted: list[socket.socket] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
                self.accepted.append(conn)
                if self.reply:
                    conn.sendall(self.reply)
                if self.close:
                    conn.close()
            except OSError:
                pass

    def __enter__(self) -> _SilentServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5)
        for c in self.accepted:
            c.close()
        self.sock.close()


def test_scheduler_that_accepts_and_never_answers_times_out(r3_spec):
    with _SilentServer() as srv:
        address = f"tcp://127.0.0.1:{srv.port}"
        # the command line, in a real process (bounded by the subprocess timeout: no hang)
        r = _run(
            "verify",
            str(R3),
            "--samples",
            "200",
            "--quiet",
            "--scheduler",
            address,
            "--scheduler-timeout",
            "1",
            timeout=90,
        )
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr
        assert r.stderr.startswith("error: --scheduler: ")
        assert "no Dask handshake within 1 s" in r.stderr and "--scheduler-timeout" in r.stderr
        # the API, the same limit
        with pytest.raises(UsageError, match=r"within 1 s"):
            verify_spec(r3_spec, scheduler=address, scheduler_timeout=1, **KW)
        assert srv.accepted  # it really connected: the timeout is the handshake's


@pytest.mark.parametrize(
    "reply,close,needle",
    [
        (b"HTTP/1.1 400 Bad Request\r\n\r\n", False, "not a Dask handshake"),  # was MemoryError
        (b"\xff" * 8, False, "not a Dask handshake"),  # was ValueError
        (b"abc", True, "closed the connection without a Dask handshake"),
        (b"\x10" + b"\x00" * 7, False, "no Dask handshake within 1 s"),  # a size, then silence
    ],
)
def test_scheduler_that_answers_junk(r3_spec, reply, close, needle):
    with _SilentServer(reply, close) as srv:
        with pytest.raises(UsageError, match=needle):
            verify_spec(r3_spec, scheduler=f"tcp://127.0.0.1:{srv.port}", scheduler_timeout=1, **KW)


def test_refused_scheduler_port_is_a_usage_error(capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    argv = ["verify", str(R3), "--samples", "200", "--quiet"]
    assert main([*argv, "--scheduler", f"tcp://127.0.0.1:{port}", "--scheduler-timeout", "1"]) == 2
    _one_error(capsys, "cannot connect", "dask scheduler")


def test_real_tcp_scheduler_still_works(r3_spec):
    import dask.distributed as distributed

    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp://",
        dashboard_address=None,
    ) as cluster:
        assert cluster.scheduler_address.startswith("tcp://")
        rep = verify_spec(r3_spec, scheduler=cluster.scheduler_address, scheduler_timeout=5, **KW)
    serial = verify_spec(r3_spec, **KW)
    assert rep.data["run"]["executor"] == "dask"
    assert rep.data["feasibility"] == serial.data["feasibility"]


# ------------------------------------------------------------------------------- 2. replay
DEEP = '{"q": ' + "[" * 5000 + "]" * 5000 + ', "v": [0, 0, 0]}'
HUGE_INT = '{"q": [2, 0, 1' + "0" * 400 + '], "v": [0, 0, 0]}'
HUGER_INT = '{"q": [2, 0, ' + "9" * 5000 + '], "v": [0, 0, 0]}'
REPLAY_CASES = [
    ('{"q": [2, 0, 0], "v": [0, 0, 0], "t": "x"}', "t: expected numbers"),
    ('{"q": [2, 0, 0], "v": [0, 0, 0], "t": 1e300}', "t: expected numbers of magnitude"),
    ('{"q": [2, 0, 0], "v": [0, 0, 0], "t": [1]}', "t: expected one number"),
    ('{"q": [2, 0, 0], "v": [0, 0, 0], "t": true}', "t: expected numbers"),
    (DEEP, "nested too deeply"),
    (HUGE_INT, "an integer of 401 digits"),
    (HUGER_INT, "over 4300 digits"),
    ('{"q": [2, 0, 1e200], "v": [0, 0, 0]}', "magnitude at most"),
    ('{"q": [2, 0, 1e400], "v": [0, 0, 0]}', "finite"),
    ('{"q": [NaN, 0, 0], "v": [0, 0, 0]}', "finite"),
    ('{"q": [Infinity, 0, 0], "v": [0, 0, 0]}', "finite"),
    ('{"q": [true, 0, 0], "v": [0, 0, 0]}', "q: expected numbers, got bool"),
    ('{"q": "abc", "v": [0, 0, 0]}', "q: expected numbers, got str"),
    ('{"q": [2, 0, 0], "v": [0, 0, null]}', "v: expected numbers"),
    ('{"q": [2, 0, 0], "v": {"a": 1}}', "v: expected numbers"),
    ('{"q": [[2], 0, 0], "v": [0, 0, 0]}', "different lengths"),
    ('{"q": [[[2]]], "v": [0, 0, 0]}', "nested deeper"),
    ('{"q": [2, 0], "v": [0, 0, 0]}', "shapes (3,) and (3,)"),
    ('{"q": [2, 0, 0]}', "missing v"),
    ('{"q": [2, 0, 0], "v": [0, 0, 0], "x": 1}', "exactly the keys q, v"),
    ('{"q": [2, 0, 0], "q": [1, 0, 0], "v": [0, 0, 0]}', "given twice"),
    ("[1, 2]", "got a JSON list"),
    ('"q"', "got a JSON str"),
    ("{not json", "not valid JSON"),
    ("", "not valid JSON"),
    ("x" * 100_001, "at most 100000 characters"),
    ("[" * 99_999, "nested too deeply"),
]


@pytest.mark.parametrize("text,needle", REPLAY_CASES, ids=range(len(REPLAY_CASES)))
def test_hostile_replay_is_refused(text, needle, capsys):
    with np.errstate(all="raise"):  # no overflow warning on the way either
        code = main(["verify", str(R3), "--replay", text])
    assert code == 2
    _one_error(capsys, "--replay" if "shapes" not in needle else "state", needle)


def test_replay_off_the_manifold_and_valid_states(capsys):
    bad = '{"q": [[1, 0, 0], [0, 1, 0], [0, 0, 1.1]], "v": [0, 0, 0]}'
    assert main(["verify", str(SO3), "--replay", bad]) == 2
    _one_error(capsys, "not on TSO3")
    good = '{"q": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "v": [0, 0, 0], "t": 0.5}'
    assert main(["verify", str(SO3), "--replay", good]) in (0, 1)
    assert "replay" in capsys.readouterr().out
    assert main(["verify", str(R3), "--replay", '{"q": [2, 0, 0], "v": [0, 0, 0], "t": 3}']) == 0


def test_replay_of_a_far_state_is_not_an_internal_error(tmp_path, capsys):
    far = '{"q": [1e12, 0, 0], "v": [1e12, 0, 0]}'  # HiGHS cannot take its rows (|b| ~ 1e36)
    out = tmp_path / "r.json"
    assert main(["verify", str(R3), "--replay", far, "--json", str(out)]) == 1
    assert "linprog n/a" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["linprog_margin"] is None and "linprog" in data["linprog_note"]


def test_replay_api_raises_typed_errors(r3_spec):
    for state in (None, [1], {"q": [2, 0, 0]}, {"q": ["a", 0, 0], "v": [0, 0, 0]}):
        with pytest.raises(UsageError):
            replay_state(r3_spec, state)  # type: ignore[arg-type]
    with pytest.raises(StateError):
        replay_state(r3_spec, {"q": [2, 0, float("inf")], "v": [0, 0, 0]})
    with pytest.raises(UsageError, match="nested too deeply"):
        parse_replay('{"q": ' + "[" * 3000 + "]" * 3000 + "}")
    out = replay_state(r3_spec, parse_replay('{"q": [2, 0, 0], "v": [0, 0, 0]}'))
    assert out["infeasible"] is False and np.isfinite(out["margin"])


# --------------------------------------------------------------------------------- 3. seed
BIG = "9" * 250


def test_huge_seed_is_refused_on_the_command_line(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["verify", str(R3), "--samples", "100", "--seed", BIG, "--out", str(out)]) == 2
    last = _one_error(capsys, "--seed", "2**63")
    assert len(last) < 200  # the 250 digits are shortened
    assert main(["verify", str(R3), "--seed", "-1", "--quiet"]) == 2
    _one_error(capsys, "--seed")


def test_huge_seed_is_refused_in_a_campaign_and_the_api(tmp_path, r3_spec, capsys):
    camp = tmp_path / "c.yaml"
    camp.write_text(
        f"spec: {R3}\nsettings: {{samples: 100, seed: {BIG}}}\nexpect: {{verdict: fail}}\n"
    )
    assert main(["verify", str(camp), "--quiet", "--out", str(tmp_path / "o")]) == 2
    _one_error(capsys, "settings.seed")
    for bad in ("seed: true", "samples: '100'", "samples: 1.0", "samples: 10000000000"):
        camp.write_text(f"spec: {R3}\nsettings: {{{bad}}}\nexpect: {{verdict: fail}}\n")
        assert main(["verify", str(camp), "--quiet"]) == 2
        _one_error(capsys, "settings.")
    with pytest.raises(UsageError, match=r"seed must be an integer in \[0, 2\*\*63 - 1\]"):
        verify_spec(r3_spec, **{**KW, "seed": 10**250})
    # a spec whose verification.seed is that large
    text = R3.read_text().replace("  seed: 0\n", f"  seed: {BIG}\n")
    spec_file = tmp_path / "s.yaml"
    spec_file.write_text(text)
    assert main(["verify", str(spec_file), "--quiet", "--out", str(tmp_path / "o2")]) == 2
    _one_error(capsys, "verification.seed")


def test_largest_seed_writes_short_shard_names(tmp_path, capsys):
    camp = tmp_path / "c.yaml"
    camp.write_text(
        f"spec: {R3}\nsettings: {{samples: 600, seed: {MAX_SEED}, probes: 16, "
        "lipschitz_pairs: 4, margin_pairs: 50, on_d_samples: 50}\n"
        "expect: {verdict: [pass, fail, inconclusive]}\n"
    )
    assert main(["verify", str(camp), "--quiet", "--out", str(tmp_path / "o")]) == 0
    names = [p.name for p in (tmp_path / "o/shards").iterdir()]
    assert names and all(len(n) < 120 and str(MAX_SEED) in n for n in names)
    capsys.readouterr()


# ---------------------------------------------------------------------- 4. many constraints
def _many_constraints(n: int, samples: int = 600) -> str:
    cons = "\n".join(
        f"  - {{name: c{i}, center: [{20 + 3 * (i % 10)}, {3 * (i // 10)}, 0], keep: outside, "
        "radius: 1.0, gamma: 2.0, mu: 10.0}"
        for i in range(n)
    )
    return (
        f"name: many-{n}\nsystem: {{manifold: R3, mass: 1.0}}\n"
        "reference: {kind: constant, point: [1, 0, 0]}\n"
        f"constraints:\n{cons}\n"
        "clf: {alpha: 4, eps: 1, eta: 1}\ninitial: {q: [0, 0, 0]}\n"
        f"verification: {{samples: {samples}, position_bounds: "
        "{lower: [-5, -5, -5], upper: [5, 5, 5]}}\n"
    )


def test_500_constraints_have_an_exact_margin_in_bounded_memory():
    # issue 12: the enumeration tried to allocate 139 GiB here; the simplex needs a 504 x 5
    # tableau per state (polynomial in l) and is certified against HiGHS
    rng = np.random.default_rng(5)
    a = rng.normal(size=(40, 500, 3))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b = rng.normal(size=(40, 500)) + 2.0
    lo, hi = -np.ones(3), np.ones(3)
    got = box_margin(a, b, lo, hi)
    ref = np.array([margin_linprog(a[i], b[i], lo, hi) for i in range(40)])
    assert np.abs(got.margin - ref).max() <= 1e-9
    assert check_margin_size(500) < 10**7


def test_absurd_constraint_counts_fail_fast_with_the_limit_and_the_estimate(
    tmp_path, capsys, monkeypatch
):
    with pytest.raises(UsageError, match="MAX_MARGIN_SECONDS_PER_STATE") as e:
        check_margin_size(10**5)
    assert "100000 constraints" in str(e.value) and "100004 x 5" in str(e.value)
    # box_margin itself refuses before allocating anything
    with pytest.raises(UsageError, match="MARGIN_BLOCK_BYTES"):
        box_margin(np.zeros((1, 10**6, 3)), np.zeros((1, 10**6)), -np.ones(3), np.ones(3))
    # and verify refuses up front (a small limit stands in for an absurd spec)
    monkeypatch.setattr(limits_mod, "MAX_MARGIN_SECONDS_PER_STATE", 1e-6)
    p = tmp_path / "c20.yaml"
    p.write_text(_many_constraints(20))
    assert main(["verify", str(p)]) == 2
    _one_error(capsys, "20 constraints", "MAX_MARGIN_SECONDS_PER_STATE", "MiB", "per sampled")
    assert main(["verify", str(p), "--replay", '{"q": [0, 0, 0], "v": [0, 0, 0]}']) == 2
    _one_error(capsys, "20 constraints")


def test_the_enumeration_counts_candidates():
    assert margin_candidates(2) == 2 + 3 + 0 + 0
    assert [margin_candidates(k) for k in (3, 4)] == [3 + 9 + 3, 4 + 18 + 12 + 1]
    assert check_margin_size(2) == margin_candidates(2)  # the fast path's count in the plan


def test_modest_constraint_count_still_verifies(tmp_path, capsys):
    camp = tmp_path / "c8.yaml"
    spec = tmp_path / "s8.yaml"
    spec.write_text(_many_constraints(8))
    camp.write_text(
        f"spec: {spec}\nsettings: {{samples: 1500, {SMALL_SETTINGS[1:-1]}}}\n"
        "expect: {verdict: [pass, inconclusive], counterexamples: false}\n"
    )
    assert main(["verify", str(camp), "--quiet"]) == 0
    assert "MATCHES" in capsys.readouterr().out


def test_margin_blocks_are_exact(monkeypatch):
    rng = np.random.default_rng(3)
    a = rng.normal(size=(300, 6, 3))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b = rng.normal(size=(300, 6))
    lo, hi = -np.ones(3), np.ones(3)
    whole = box_margin(a, b, lo, hi)
    monkeypatch.setattr(margin_mod, "_block_size", lambda l: 7)
    monkeypatch.setattr(margin_mod, "_simplex_block_size", lambda l, n: 7)
    blocked = box_margin(a, b, lo, hi)
    assert np.array_equal(whole.margin, blocked.margin)
    assert np.array_equal(whole.lam, blocked.lam)


# -------------------------------------------------------------- 5. plan, ETA, progress, caps
def test_plan_and_eta_are_printed_first(capsys):
    assert main(["verify", str(R3), "--samples", "2e3"]) == 3
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("verify plan: 2000 samples in 1 shard(s)")
    assert "2 constraint(s)" in err[0] and "ETA" in err[0] and "states/s" in err[0]
    assert any("feasibility sampling: 100%" in e for e in err[1:])
    assert main(["verify", str(R3), "--samples", "2000", "--quiet"]) == 3
    assert capsys.readouterr().err == ""


def test_plan_callback_of_the_api(r3_spec):
    plans = []
    verify_spec(r3_spec, on_plan=plans.append, workers=2, **KW)
    (p,) = plans
    assert p["samples"] == 3000 and p["shards"] == 3 and p["constraints"] == 2
    assert p["processes"] == 2 and p["eta_s"] > 0 and p["candidates_per_state"] == 5


def test_progress_shows_an_eta(capsys):
    cb = _progress("verify: x")
    for f in (0.25, 0.5, 1.0):
        cb(f)
    err = capsys.readouterr().err
    assert "verify: x: 25%, ETA" in err and "verify: x: 100%\n" in err


@pytest.mark.parametrize("value", ["1e12", "1000000000001", "0", "-5", "2.5", "x", "1e400"])
def test_samples_above_the_cap_or_not_integers(value, capsys):
    assert main(["verify", str(R3), "--samples", value, "--quiet"]) == 2
    _one_error(capsys, "--samples")


def test_huge_sweep_grid_is_refused_before_building_it(tmp_path, capsys):
    vals = ",".join(str(1 + i / 100) for i in range(100))
    argv = ["verify", str(R3), "--out", str(tmp_path / "o"), "--quiet"]
    for k in ("gamma", "mu", "clf.eta"):
        argv += ["--sweep", f"{k}={vals}"]
    t0 = time.perf_counter()
    assert main(argv) == 2
    _one_error(capsys, "1e+06 variants", "MAX_SWEEP_VARIANTS")
    assert time.perf_counter() - t0 < 60
    grid = {f"k{i}": list(range(10)) for i in range(12)}  # 1e12 variants: never materialised
    with pytest.raises(UsageError, match=str(MAX_SWEEP_VARIANTS)):
        check_grid_size(grid)
    assert check_grid_size({"a": [1, 2], "b": [1, 2, 3]}) == 6


def test_sweep_plan_is_printed(tmp_path, capsys):
    camp = tmp_path / "c.yaml"
    camp.write_text(
        f"spec: {R3}\nsettings: {{samples: 600, {SMALL_SETTINGS[1:-1]}}}\n"
        "expect: {verdict: [pass, fail, inconclusive]}\nsweep: {gamma: [2]}\n"
    )
    assert main(["verify", str(camp), "--out", str(tmp_path / "o")]) in (0, 3)
    err = capsys.readouterr().err
    assert err.startswith("sweep plan: 1 variant(s) of gamma") and "verify plan: 600" in err


# ---------------------------------------------------------------------- 6. typed API errors
@pytest.mark.parametrize(
    "kw,name",
    [
        ({"samples": 1.5}, "samples"),
        ({"samples": 1000.0}, "samples"),
        ({"samples": "100"}, "samples"),
        ({"samples": True}, "samples"),
        ({"samples": np.float64(10)}, "samples"),
        ({"samples": 10**10}, "samples"),
        ({"seed": 0.5}, "seed"),
        ({"seed": "1"}, "seed"),
        ({"seed": False}, "seed"),
        ({"seed": -1}, "seed"),
        ({"workers": 2.0}, "workers"),
        ({"workers": "2"}, "workers"),
        ({"workers": 10**6}, "workers"),
        ({"probes": "x"}, "probes"),
        ({"probes": 10**7}, "probes"),
        ({"confidence": True}, "confidence"),
        ({"confidence": "0.9"}, "confidence"),
        ({"rhos": ("a", 1e-3)}, "rhos"),
        ({"taus": (float("nan"),)}, "taus"),
        ({"chunk": 10**9}, "chunk"),
        ({"lipschitz_pairs": 1.0}, "lipschitz_pairs"),
    ],
)
def test_verify_spec_raises_typed_errors(r3_spec, kw, name):
    with pytest.raises(UsageError) as info:
        verify_spec(r3_spec, **{**KW, **kw})
    assert name in str(info.value)
    assert isinstance(info.value, GeocbfError)


@pytest.mark.parametrize(
    "kw,name",
    [
        ({"progress": "x"}, "progress"),
        ({"on_plan": 5}, "on_plan"),
        ({"on_shard": 3}, "on_shard"),
        ({"shard_dir": 123}, "shard_dir"),
    ],
)
def test_verify_spec_refuses_bad_callbacks_and_folders(r3_spec, kw, name):
    with pytest.raises(UsageError, match=name):
        verify_spec(r3_spec, **{**KW, **kw})


def test_numpy_integers_are_accepted(r3_spec):
    rep = verify_spec(r3_spec, **{**KW, "samples": np.int64(600), "seed": np.int32(2)})
    assert rep.data["settings"]["samples"] == 600 and rep.data["settings"]["seed"] == 2


# ----------------------------------------------------------------------- 7. worker processes
def test_workers_are_capped_by_the_shard_count(r3_spec, monkeypatch):
    made = []
    real = shards_mod.ProcessPoolExecutor

    def spy(*a, **k):
        made.append(k["max_workers"])
        return real(*a, **k)

    monkeypatch.setattr(shards_mod, "ProcessPoolExecutor", spy)
    one = verify_spec(r3_spec, **{**KW, "samples": 500, "workers": 4})  # one shard: no pool
    assert made == [] and one.data["run"]["executor"] == "serial"
    three = verify_spec(r3_spec, **{**KW, "workers": 8})  # three shards: three processes
    assert made == [3] and three.data["run"]["processes"] == 3
    assert three.data["feasibility"] == verify_spec(r3_spec, **KW).data["feasibility"]


def _children(pid: int) -> list[int]:
    import psutil

    try:
        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _alive(pid: int) -> bool:
    import psutil

    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_die_with_a_killed_driver(sig):
    argv = ["verify", str(R3), "--quiet", "--samples", "100000000", "--workers", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "geocbf_spec.cli", *argv],
        cwd=ROOT,
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(kids) < 2:
            time.sleep(0.2)
            kids = _children(proc.pid)
        assert len(kids) >= 2, "the worker pool never started"
        time.sleep(0.5)  # let the workers finish their initializer
        os.kill(proc.pid, sig)
        proc.wait(30)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.1)
        assert not [k for k in kids if _alive(k)], "orphan worker processes"
    finally:
        for k in kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


# ---------------------------------------------------------------------------- 8. the target
def test_huge_target_is_refused_before_it_is_read(tmp_path, capsys, monkeypatch):
    big = tmp_path / "big.yaml"
    with open(big, "wb") as fh:
        fh.truncate(1 << 30)  # sparse: 1 GiB that costs no disk

    def no_read(self, *a, **k):  # pragma: no cover - the bug
        raise AssertionError(f"read the whole {self}")

    monkeypatch.setattr(Path, "read_bytes", no_read)
    assert main(["verify", str(big)]) == 2
    _one_error(capsys, "too large", str(1 << 30))


def test_fifo_target_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "spec.yaml"
    os.mkfifo(fifo)
    r = _run("verify", str(fifo), timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "not a regular file" in r.stderr
    # a campaign whose spec is a FIFO
    camp = tmp_path / "c.yaml"
    camp.write_text(f"spec: {fifo.name}\nexpect: {{verdict: fail}}\n")
    r = _run("verify", str(camp), timeout=60)
    assert r.returncode == 2 and "not a regular file" in r.stderr


@pytest.mark.parametrize(
    "target,needle",
    [
        ("{d}", "this is a folder"),
        ("{d}/missing.yaml", "does not exist"),
        ("{d}/loop.yaml", "symbolic links"),
        ("{d}/a\x00b", "NUL byte"),
    ],
)
def test_other_bad_targets(target, needle, tmp_path, capsys):
    (tmp_path / "loop.yaml").symlink_to(tmp_path / "loop.yaml")
    code = main(["verify", target.format(d=tmp_path)])
    assert code == 2
    _one_error(capsys, needle)


def test_errors_are_spec_errors_for_files(tmp_path):
    from geocbf_spec.verify.campaign import read_input

    with pytest.raises(SpecError, match="folder"):
        read_input(tmp_path)
    p = tmp_path / "x.yaml"
    p.write_bytes(b"name: x\n")
    assert read_input(p) == b"name: x\n"


@pytest.mark.parametrize("name", ["-rf", "..", ".hidden", "--force x", "-", "ok-name"])
def test_shard_names_are_neither_hidden_nor_options(tmp_path, name):
    from geocbf_spec.verify.shards import ShardStore

    store = ShardStore(tmp_path / "shards", "0123456789abcdef" * 2, name, 0)
    f = store.path(((0, 10),)).name
    assert not f.startswith((".", "-")), f
    assert "/" not in f
