"""The verify command's wording (issue 16 "Verify wording"): the counterexample count, campaign
spec paths, a matching sweep campaign's exit code, progress for every sweep variant, and what
``fallback: zero`` applies."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import yaml

from geocbf_spec.cli import main
from geocbf_spec.verify.campaign import load_campaign

ROOT = Path(__file__).resolve().parents[1]
FAULT = ROOT / "verify" / "fault_unequal_gamma_spheres.yaml"  # fails with > 5 counterexamples
SWEEP = ROOT / "verify" / "sweep_equal_gamma_spheres.yaml"


def test_counterexample_count_says_how_many_are_shown(tmp_path, capsys):
    js = tmp_path / "r.json"
    code = main(["verify", str(FAULT), "--samples", "3000", "--quiet", "--json", str(js)])
    out = capsys.readouterr().out
    listed = len(json.loads(js.read_text())["feasibility"]["counterexamples"])
    assert code == 0 and listed > 5  # the campaign expects the fail: it matches
    head = [ln for ln in out.splitlines() if ln.startswith("worst counterexamples")]
    assert head == [f"worst counterexamples (5 shown of the {listed} listed in the JSON report):"]
    assert sum(ln.startswith("  margin ") for ln in out.splitlines()) == 5


def test_fallback_zero_is_explained_after_counterexamples(capsys):
    assert main(["verify", str(FAULT), "--samples", "3000", "--quiet"]) == 0
    out = capsys.readouterr().out
    (note,) = [ln for ln in out.splitlines() if ln.startswith("note: at an infeasible state")]
    assert "qp.fallback = zero" in note and "u = u_ff" in note


def test_check_explains_the_fallback(capsys):
    assert main(["check", str(ROOT / "specs" / "paper_fig2_point_mass.yaml")]) == 0
    out = capsys.readouterr().out
    (line,) = [ln for ln in out.splitlines() if ln.startswith("fallback  ")]
    assert line.startswith("fallback  zero:") and "u = u_ff" in line


def test_campaign_source_names_the_spec_as_reachable_from_here(tmp_path, monkeypatch):
    """The campaign's ``spec:`` is relative to the campaign file; the source shown is a path
    that opens from the working directory (never the bare relative text)."""
    d = tmp_path / "camps" / "deep"
    d.mkdir(parents=True)
    shutil.copy(ROOT / "specs" / "paper_fig2_point_mass.yaml", tmp_path / "camps" / "s.yaml")
    (d / "c.yaml").write_text(
        yaml.safe_dump({"name": "c", "spec": "../s.yaml", "expect": {"verdict": ["pass"]}})
    )
    monkeypatch.chdir(tmp_path)
    _camp, _spec, source = load_campaign(Path("camps/deep/c.yaml"))
    assert source == os.path.join("camps", "s.yaml") and Path(source).exists()
    monkeypatch.chdir(d)  # the spec is outside the working directory: its absolute path
    assert load_campaign(Path("c.yaml"))[2] == str((tmp_path / "camps" / "s.yaml").resolve())


def test_matching_sweep_campaign_exits_0_with_progress_per_variant(tmp_path, capsys):
    out = tmp_path / "sw"
    code = main(["verify", str(SWEEP), "--samples", "1000", "--out", str(out)])
    cap = capsys.readouterr()
    js = json.loads((out / "sweep.json").read_text())
    assert all(r["matches_expectation"] for r in js["rows"])
    assert {r["verdict"] for r in js["rows"]} != {"pass"}  # inconclusive variants, yet a match
    assert code == 0 and js["exit_code"] == 0 and "expectation" in js["exit_rule"]
    assert "6 of 6 match the campaign's expectation -> exit 0" in cap.out
    for k in range(1, 7):
        assert f"verify variant {k}/6: feasibility sampling: 100%" in cap.err, cap.err


def test_mismatching_sweep_campaign_exits_1(tmp_path, capsys):
    camp = yaml.safe_load(SWEEP.read_text())
    camp["spec"] = str(ROOT / "specs" / "paper_fig2_point_mass.yaml")
    camp["expect"] = {"verdict": ["pass"]}  # the variants are inconclusive
    camp["sweep"] = {"mu": [1.0, 10.0]}
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(camp))
    code = main(["verify", str(p), "--samples", "500", "--quiet", "--out", str(tmp_path / "o")])
    capsys.readouterr()
    js = json.loads((tmp_path / "o" / "sweep.json").read_text())
    assert not any(r["matches_expectation"] for r in js["rows"])
    assert code == 1 and js["exit_code"] == 1
