"""Verification at scale: identical reports for any executor, resume, shard keys, sweeps."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

import geocbf_spec as gc
from geocbf_spec.cli import main
from geocbf_spec.errors import SpecError, UsageError
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.shards import iter_shards, make_shards, shard_total
from geocbf_spec.verify.sweep import apply_assignment, parse_sweep, sweep_exit_code, variants

ROOT = Path(__file__).resolve().parents[1]
S2 = ROOT / "specs/paper_fig3_spherical_pendulum.yaml"
R3 = ROOT / "specs/paper_fig2_point_mass.yaml"
# small, fast settings with several shards (chunk 1024, 2 chunks per shard)
KW = dict(
    samples=12000,
    seed=5,
    chunk=1024,
    shard_chunks=2,
    lipschitz_pairs=6,
    margin_pairs=100,
    on_d_samples=100,
    probes=32,
)


def _strip(rep) -> str:
    """The report minus its timing / execution block."""
    d = rep.to_json()
    d.pop("run")
    return json.dumps(d, sort_keys=True)


@pytest.fixture(scope="module")
def s2_spec():
    return gc.load_spec(S2)


@pytest.fixture(scope="module")
def reference(s2_spec):
    return verify_spec(s2_spec, **KW)


def test_shards_are_fixed_chunks():
    sh = make_shards(10000, 1024, 4)
    assert [s[0][0] for s in sh] == [0, 4096, 8192]
    assert sh[-1][-1] == (9216, 10000)
    assert [r for s in sh for r in s] == [r for s in make_shards(10000, 1024, 1) for r in s]
    for n in (1, 1023, 1024, 4096, 4097, 10000):
        assert shard_total(n, 1024, 4) == len(make_shards(n, 1024, 4))
    # lazy: a run of 1e14 samples never materialises its shard list
    first = next(iter_shards(10**14, 8192, 4))
    assert first[0] == (0, 8192) and len(first) == 4 and shard_total(10**14, 8192, 4) > 3e9


def test_report_independent_of_shard_size_and_processes(s2_spec, reference):
    assert reference.data["run"]["shards"] == 6
    other = verify_spec(s2_spec, **dict(KW, shard_chunks=5))
    assert _strip(other) == _strip(reference)
    procs = verify_spec(s2_spec, workers=2, **KW)
    assert procs.data["run"]["executor"] == "processes"
    assert _strip(procs) == _strip(reference)


def test_local_dask_cluster_gives_the_identical_report(s2_spec, reference, tmp_path):
    import dask.distributed as distributed  # a test dependency: a missing one fails, not skips

    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        rep = verify_spec(s2_spec, scheduler=cluster.scheduler_address, **KW)
        # the command line, pointed at the cluster, writes the same report as a serial run
        cli = tmp_path / "dask.json"
        ser = tmp_path / "serial.json"
        base = ["verify", str(R3), "--samples", "3000", "--quiet"]
        code = main([*base, "--scheduler", cluster.scheduler_address, "--json", str(cli)])
        assert code == main([*base, "--json", str(ser)])
    assert rep.data["run"]["executor"] == "dask"
    assert _strip(rep) == _strip(reference)
    a, b = (json.loads(p.read_text()) for p in (cli, ser))
    assert a.pop("run")["executor"] == "dask" and b.pop("run")["executor"] == "serial"
    assert a == b


def test_interrupted_then_resumed_equals_uninterrupted(s2_spec, reference, tmp_path):
    class Interrupt(Exception):
        pass

    seen = []

    def hook(done, total, rng):
        seen.append(rng)
        if done == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        verify_spec(s2_spec, shard_dir=tmp_path, on_shard=hook, **KW)
    assert len(list(tmp_path.glob("*.npz"))) == 2 and not list(tmp_path.glob("*.tmp"))
    # a torn file (a crash mid-write cannot leave one: writes are atomic) is recomputed
    extra = sorted(tmp_path.glob("*.npz"))[0]
    torn = extra.with_name(extra.name.replace("-000000000000-", "-000000004096-"))
    torn.write_bytes(b"garbage")
    ran = []
    rep = verify_spec(
        s2_spec, shard_dir=tmp_path, on_shard=lambda d, t, r: ran.append(r), workers=2, **KW
    )
    assert rep.data["run"]["shards_resumed"] == 2
    assert len(ran) == 4 and not set(ran) & set(seen)
    assert _strip(rep) == _strip(reference)
    # a complete rerun computes nothing
    again = verify_spec(s2_spec, shard_dir=tmp_path, on_shard=lambda *a: ran.append(a), **KW)
    assert again.data["run"]["shards_resumed"] == 6 and len(ran) == 4
    assert _strip(again) == _strip(reference)


def test_shards_of_another_spec_or_settings_are_not_reused(s2_spec, tmp_path):
    small = dict(KW, samples=4096)
    verify_spec(s2_spec, shard_dir=tmp_path, **small)
    files = set(tmp_path.glob("*.npz"))
    assert len(files) == 2
    data = gc.spec.parse_yaml(S2.read_bytes())[0]
    apply_assignment(data, "mu", 11.0)
    import yaml

    other = gc.loads_spec(yaml.safe_dump(data))
    rep = verify_spec(other, shard_dir=tmp_path, **small)
    assert rep.data["run"]["shards_resumed"] == 0
    # more samples of the same run reuse the full shards already done
    longer = verify_spec(s2_spec, shard_dir=tmp_path, **dict(small, samples=8192))
    assert longer.data["run"]["shards_resumed"] == 2
    for changed in (dict(small, seed=6), dict(small, taus=(0.2, 0.02)), dict(small, chunk=2048)):
        assert (
            verify_spec(s2_spec, shard_dir=tmp_path, **changed).data["run"]["shards_resumed"] == 0
        )
    # a file renamed to the right name but holding another run's key is not trusted either
    mine = verify_spec(s2_spec, shard_dir=tmp_path, **small)
    assert mine.data["run"]["shards_resumed"] == 2
    key = mine.data["run"]["run_key"]
    theirs = next(p for p in tmp_path.glob("*.npz") if key[:16] not in p.name)
    victim = next(p for p in tmp_path.glob(f"*{key[:16]}*-000000000000-*.npz"))
    victim.write_bytes(theirs.read_bytes())
    assert verify_spec(s2_spec, shard_dir=tmp_path, **small).data["run"]["shards_resumed"] == 1


def test_missing_dask_or_bad_scheduler_is_a_usage_error(s2_spec, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(UsageError, match=r"geocbf\[dask\]"):
        verify_spec(s2_spec, scheduler="tcp://127.0.0.1:1", **dict(KW, samples=2048))


def test_sweep_parsing_and_paths():
    grid = parse_sweep(["gamma=1,2.5", "clf.eta=null,1", "constraints[0].mu=3"])
    assert grid == {"gamma": [1, 2.5], "clf.eta": [None, 1], "constraints[0].mu": [3]}
    assert len(variants(grid)) == 4 and variants(grid)[1] == {
        "gamma": 1,
        "clf.eta": 1,
        "constraints[0].mu": 3,
    }
    d = {"constraints": [{"gamma": 1}, {"gamma": 2}], "qp": {"input_bounds": None}}
    apply_assignment(d, "gamma", 7)
    apply_assignment(d, "qp.input_bounds.max_abs", 20)
    assert d == {
        "constraints": [{"gamma": 7}, {"gamma": 7}],
        "qp": {"input_bounds": {"max_abs": 20}},
    }
    with pytest.raises(SpecError, match=r"constraints\[3\]"):
        apply_assignment(d, "constraints[3].gamma", 1)
    for bad in ("gamma", "=1", "a..b=1", "a[x]=1", "gamma="):
        with pytest.raises(UsageError):
            parse_sweep([bad])
    assert sweep_exit_code(["pass", "pass"]) == 0
    assert sweep_exit_code(["pass", "fail", "inconclusive"]) == 1
    assert sweep_exit_code(["pass", "inconclusive"]) == 3


def test_sweep_cli_table_plot_and_exit_code(tmp_path, capsys):
    out = tmp_path / "sw"
    args = ["verify", str(R3), "--samples", "1500", "--quiet", "--out", str(out)]
    code = main([*args, "--sweep", "qp.input_bounds.max_abs=5,50", "--sweep", "mu=1,10"])
    assert code == 1  # the tight box fails near D
    text = capsys.readouterr().out
    assert "4 variants" in text and "max_abs" in text
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [(r["qp.input_bounds.max_abs"], r["mu"]) for r in rows] == [
        ("5", "1"),
        ("5", "10"),
        ("50", "1"),
        ("50", "10"),
    ]
    assert {r["verdict"] for r in rows[:2]} == {"fail"}
    assert all(r["verdict"] != "fail" for r in rows[2:])
    js = json.loads((out / "sweep.json").read_text())
    assert js["exit_code"] == 1 and len(js["rows"]) == 4
    assert (out / "sweep.png").stat().st_size > 1000
    assert len(list((out / "variants").glob("variant_*.json"))) == 4
    from geocbf_spec.verify import validate_report

    v1 = json.loads((out / "variants/variant_1.json").read_text())
    validate_report(v1)
    assert v1["sweep"]["parameters"] == {"qp.input_bounds.max_abs": 5, "mu": 10}
    # no fail: exit 3 (inconclusive); the shards of the first run are reused
    assert main([*args, "--sweep", "qp.input_bounds.max_abs=50", "--sweep", "mu=1,10"]) == 3
    rep = json.loads((out / "variants/variant_0.json").read_text())
    assert rep["run"]["shards_resumed"] == rep["run"]["shards"]
    # a bad variant is a clear error naming the parameter (exit 2), before anything runs
    assert main([*args, "--sweep", "gamma=2,-1"]) == 2
    err = capsys.readouterr().err
    assert "gamma=-1" in err and "constraints[0].gamma" in err
    assert main(["verify", str(R3), "--sweep", "gamma=1"]) == 2  # needs --out
    assert main(["verify", str(R3), "--sweep", "nonsense"]) == 2


def test_campaign_sweep_block(tmp_path, capsys):
    camp = tmp_path / "camp.yaml"
    camp.write_text(
        f"spec: {R3}\nsettings: {{samples: 1500, lipschitz_pairs: 6, margin_pairs: 100}}\n"
        "expect: {verdict: [pass, inconclusive]}\nsweep: {gamma: [1, 4]}\n"
    )
    # a campaign exits as a campaign: 0 when every variant matches (issue 16; it was 3)
    assert main(["verify", str(camp), "--quiet", "--out", str(tmp_path / "o")]) == 0
    rows = json.loads((tmp_path / "o/sweep.json").read_text())["rows"]
    assert [r["gamma"] for r in rows] == [1, 4]
    assert all(r["matches_expectation"] for r in rows)


def _dying_run_ranges(ranges):
    """A pool task whose first call (over all processes) kills its worker process."""
    import os

    from geocbf_spec.verify.feasibility import run_ranges

    flag = Path(os.environ["GEOCBF_TEST_DIE_FLAG"])
    try:
        fd = os.open(flag, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return run_ranges(ranges)
    os.close(fd)
    os._exit(17)


def test_a_dead_pool_worker_only_reruns_unfinished_shards(
    s2_spec, reference, tmp_path, monkeypatch
):
    from geocbf_spec.verify import shards

    monkeypatch.setenv("GEOCBF_TEST_DIE_FLAG", str(tmp_path / "died"))
    monkeypatch.setattr(shards, "run_ranges", _dying_run_ranges)
    rep = verify_spec(s2_spec, workers=2, shard_dir=tmp_path / "sh", **KW)
    assert (tmp_path / "died").exists()
    assert _strip(rep) == _strip(reference)
