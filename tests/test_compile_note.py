"""The one-line note before a cold numba compile (issue 16: the first run waited 20-40 s in
silence)."""

from __future__ import annotations

from pathlib import Path

import geocbf_spec.fast as fast
from geocbf_spec.cli import main

ROOT = Path(__file__).resolve().parents[1]
FIG3 = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
NOTE = "compiling the control kernels (first use"


def test_kernels_cached_reads_numba_cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not fast.kernels_cached()  # an empty cache: the next compiled step compiles
    sub = tmp_path / "some" / "tree"
    sub.mkdir(parents=True)
    (sub / "kernels.step_kernel-400.py311.nbi").write_bytes(b"")
    assert not fast.kernels_cached()  # the step alone: the simulation loop still compiles
    (sub / "simloop.run_chunk-30.py311.nbi").write_bytes(b"")
    assert fast.kernels_cached()


def test_simulate_says_when_it_compiles(tmp_path, capsys, monkeypatch):
    args = ["simulate", str(FIG3), "--t-final", "0.01", "--no-plots"]
    monkeypatch.setattr(fast, "kernels_cached", lambda *a: False)
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert NOTE in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert NOTE not in capsys.readouterr().err
    monkeypatch.setattr(fast, "kernels_cached", lambda *a: True)
    assert main([*args, "--out", str(tmp_path / "c")]) == 0
    assert NOTE not in capsys.readouterr().err


def test_verify_says_when_its_chunk_kernel_compiles(capsys, monkeypatch):
    note = "compiling the verify kernels (first use"
    asked: list[tuple[str, ...]] = []

    def cached(wanted: tuple[str, ...] = ()) -> bool:
        asked.append(wanted)
        return False

    args = ["verify", str(FIG3), "--samples", "64", "--falsify-evaluations", "0"]
    monkeypatch.setattr(fast, "kernels_cached", cached)
    main(args)
    assert note in capsys.readouterr().err and asked == [("verify_chunk.chunk_kernel-",)]
    main([*args, "--quiet"])
    assert note not in capsys.readouterr().err
    monkeypatch.setattr(fast, "kernels_cached", lambda wanted=(): True)
    main(args)
    assert note not in capsys.readouterr().err
