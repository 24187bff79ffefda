"""``geocbf check`` / ``simulate`` / ``verify`` on product specs (issue 14), through the
command's entry point (``geocbf_spec.cli.main``) with its output captured."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
from cli_inproc import run_cli

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs" / "products"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``geocbf ARGS``: exit code, stdout, stderr and files are checked, so the command runs in
    this process (``geocbf_spec.cli.main``; tests/cli_inproc.py) rather than a fresh one."""
    return run_cli(*args)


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
    assert "plots     skipped" not in out.stdout  # the product plots are drawn (issue 14 item 4)
    for d in (out_dir, out_dir / "geometric_pd", out_dir / "clf_cbf_qp"):
        for png in ("timeseries.png", "motion3d.png"):
            assert (d / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", d / png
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


def test_simulate_animates_a_product(tmp_path):
    # products were refused with --animate before round 5 (geocbf_spec.animate draws them now)
    out = _cli(
        "simulate", str(SPECS / "team_swap_8.yaml"), "--out", str(tmp_path / "r"), "--animate",
        "--t-final", "0.2", "--quiet", "--no-plots",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert [p.name for p in (tmp_path / "r").glob("animation.*")], out.stdout


def test_verify_a_product_spec_is_never_a_pass_on_sampling_alone(tmp_path):
    rep_path = tmp_path / "rep.json"
    out = _cli(
        "verify", str(SPECS / "team_swap_8.yaml"), "--samples", "2000", "--json", str(rep_path),
        "--falsify-evaluations", "0",
    )  # fmt: skip
    assert out.returncode == 3, out.stderr  # INCONCLUSIVE
    assert "verdict      INCONCLUSIVE" in out.stdout and "feasibility  INCONCLUSIVE" in out.stdout
    rep = json.loads(rep_path.read_text())
    f = rep["feasibility"]
    assert rep["verdict"] == "INCONCLUSIVE" and f["drawn"] == 2000
    assert f["status"] == "INCONCLUSIVE" and "sampling does not prove" in f["summary"]
    assert 0 < f["samples"] < 2000 and f["infeasible"] == 0 and f["min_margin"] > 0
    assert "certify" in rep["not_run"]


def test_verify_an_se3_spec_fails_with_certified_counterexamples(tmp_path):
    from geocbf_spec.compiler.feasibility import hard_rows_feasibility
    from geocbf_spec.products import build_product
    from geocbf_spec.rows import evaluate_rows
    from geocbf_spec.spec.product import load_product_spec

    rep_path = tmp_path / "rep.json"
    out = _cli(
        "verify", str(SPECS / "se3_docking.yaml"), "--samples", "2000", "--json", str(rep_path)
    )
    assert out.returncode == 1, out.stderr  # FAIL
    assert "verdict      FAIL" in out.stdout and "counterexample margin" in out.stdout
    rep = json.loads(rep_path.read_text())
    cexs = rep["feasibility"]["counterexamples"]
    assert rep["verdict"] == "FAIL" and cexs and rep["feasibility"]["infeasible"] >= len(cexs)
    ctrl, _, _ = build_product(load_product_spec(SPECS / "se3_docking.yaml"))
    man, cs = ctrl.manifold, ctrl.constraints
    for c in cexs:  # each one: in C, on SE3, and no input in the box satisfies every hard row
        q, v = man.stack(
            (c["q"]["position"], c["q"]["attitude"]), (c["v"]["position"], c["v"]["attitude"])
        )
        rows = evaluate_rows(man, cs, ctrl.clf, q, v, ctrl.reference(c["t"]), c["t"])
        assert np.all(rows.g >= 0) and np.all(rows.h >= 0) and man.residual(q, v) < 1e-9
        ok, _ = hard_rows_feasibility(rows.phi0, rows.phi1 + cs.mu * rows.h**3, ctrl.bounds)
        assert ok is False


def test_verify_a_team_prints_every_check_and_certify_says_not_certifiable(tmp_path):
    """The chatter of the team's CLF-CBF-QP is flagged by the lipschitz check with the states
    where u jumps; --certify runs and says why it cannot certify a product."""
    rep_path = tmp_path / "rep.json"
    out = _cli(
        "verify", str(SPECS / "team_swap_8.yaml"), "--samples", "300", "--certify",
        "--json", str(rep_path), "--falsify-evaluations", "0",
    )  # fmt: skip
    assert out.returncode == 3, out.stderr
    lines = out.stdout.splitlines()
    assert any(ln.startswith("singular set PASS: D_CBF does not meet C") for ln in lines)
    assert any(ln.startswith("lipschitz    INCONCLUSIVE: closed-loop chatter") for ln in lines)
    jumps = [ln for ln in lines if ln.startswith("  jump |du| ")]
    assert len(jumps) == 3 and all("agent7" in ln and "active" in ln for ln in jumps)
    assert any(ln.startswith("certify      not certifiable here: ") for ln in lines)
    rep = json.loads(rep_path.read_text())
    assert rep["certificate"]["branch_and_bound"]["status"] == "NOT_CERTIFIABLE"
    assert rep["checks"]["lipschitz"] == "INCONCLUSIVE" and rep["verdict"] == "INCONCLUSIVE"


def test_verify_refuses_what_products_do_not_support_yet(tmp_path):
    for extra in (["--replay", '{"q": 0}'], ["--workers", "2"]):  # --out: supported now
        out = _cli("verify", str(SPECS / "team_swap_8.yaml"), "--samples", "10", *extra)
        assert out.returncode == 2, (extra, out.stderr)
        assert out.stderr.startswith("error: ") and out.stderr.count("\n") == 1, out.stderr
        assert "product" in out.stderr and extra[0] in out.stderr


TWO = """
name: two
system:
  manifold: product
  bodies:
    - {name: a, manifold: R3, mass: 1.0}
    - {name: b, manifold: R3, mass: 1.0}
reference:
  a: {kind: constant, point: [-1.0, 0.0, 0.0]}
  b: {kind: constant, point: [2.0, 0.0, 0.0]}
initial:
  a: {q: [0.0, 0.0, 0.0], v: [1.0, 0.0, 0.0]}
  b: {q: [1.0, 0.0, 0.0]}
constraints:
  - {name: apart, shape: separation, bodies: all, distance: 0.5, gamma: 4.0, mu: 1.0}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp: {input_bounds: {max_abs: MAXABS}}
"""


def test_check_refuses_a_product_whose_qp_is_infeasible_at_the_initial_state(tmp_path):
    """a runs at b at 1 m/s: g = 0.375, h = 4 g - 1 = 0.5 > 0, and the row asks
    u_ax - u_bx <= -3 + 0.125 = -2.875, out of reach of |u_j| <= 0.01 but not of 5."""
    bad, good = tmp_path / "bad.yaml", tmp_path / "good.yaml"
    bad.write_text(TWO.replace("MAXABS", "0.01"))
    good.write_text(TWO.replace("MAXABS", "5.0"))
    out = _cli("check", str(bad))
    assert out.returncode == 2 and "incompatible at the initial state" in out.stderr, out.stderr
    out = _cli("check", str(good))
    assert out.returncode == 0, out.stderr
    assert "hard rows at the initial state: feasible" in out.stdout
