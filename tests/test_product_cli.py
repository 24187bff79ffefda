"""``geocbf check`` / ``simulate`` / ``verify`` on product specs (issue 14), in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs" / "products"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "geocbf_spec.cli", *args],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_check_a_product_spec_prints_its_28_separation_rows():
    out = _cli("check", str(SPECS / "team_swap_8.yaml"))
    assert out.returncode == 0, out.stderr
    assert "'team-swap-8' -- OK" in out.stdout
    assert "n = 24 inputs" in out.stdout
    rows = [ln for ln in out.stdout.splitlines() if ln.startswith("apart[")]
    assert len(rows) == 28
    # agents 0 and 4 start 4 m apart: g = (|d|^2 - 0.5^2) / 2 = 7.875 (MATH.md 9)
    (row04,) = [ln for ln in rows if ln.startswith("apart[agent0,agent4]")]
    assert float(row04.split()[3]) == 7.875


def test_check_an_se3_spec():
    out = _cli("check", str(SPECS / "se3_docking.yaml"))
    assert out.returncode == 0, out.stderr
    assert "system    SE3 (n = 6 inputs)" in out.stdout
    assert "on body 'attitude'" in out.stdout


def test_check_refuses_an_invalid_product_spec_in_one_line(tmp_path):
    text = (SPECS / "team_swap_8.yaml").read_text().replace("bodies: all", "bodies: [[agent0, x]]")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    out = _cli("check", str(bad))
    assert out.returncode == 2
    assert out.stderr.startswith("error: ") and "x" in out.stderr
    assert "Traceback" not in out.stderr


def test_simulate_a_product_spec_writes_the_run_folder(tmp_path):
    out_dir = tmp_path / "run"
    out = _cli(
        "simulate",
        str(SPECS / "team_swap_8.yaml"),
        "--out",
        str(out_dir),
        "--t-final",
        "0.3",
        "--controller",
        "geometric_pd,clf_cbf_qp",
        "--quiet",
    )
    assert out.returncode == 0, out.stderr
    assert "plots     skipped" in out.stdout
    lines = out.stdout.splitlines()
    assert any(ln.startswith("geometric_pd") for ln in lines)
    assert any(ln.startswith("clf_cbf_qp   ") for ln in lines)
    for kind in ("geometric_pd", "clf_cbf_qp"):
        d = out_dir / kind
        summary = json.loads((d / "summary.json").read_text())
        assert summary["controller"] == kind
        with np.load(d / "trajectory.npz") as z:
            assert z["u"].shape[1] == 24 and z["q"].shape[1] == 24
            assert z["g"].shape[1] == 28
            assert abs(float(z["t"][-1]) - 0.3) < 1e-12
            # |u_j| <= 5 (qp.input_bounds.max_abs) on every controller
            assert float(np.max(np.abs(z["u"]))) <= 5.0 + 1e-9
        assert summary["safe"] is True
    assert json.loads((out_dir / "comparison.json").read_text())[1]["controller"] == "clf_cbf_qp"
    assert (out_dir / "index.html").is_file()


def test_simulate_refuses_animating_a_product(tmp_path):
    out = _cli(
        "simulate", str(SPECS / "team_swap_8.yaml"), "--out", str(tmp_path / "r"), "--animate"
    )
    assert out.returncode == 2 and "--animate" in out.stderr
    assert not (tmp_path / "r").exists()
