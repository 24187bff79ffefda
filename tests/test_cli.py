"""The CLI promises of SPEC.md: schema, check and simulate outputs."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml

import geocbf_spec as gc
from geocbf_spec.cli import main

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.yaml"))


def test_schema_output_validates_every_example_spec(capsys, tmp_path):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    assert SPECS
    for path in SPECS:
        validator.validate(yaml.safe_load(path.read_text()))
    # and rejects an unknown key, like the loader
    bad = yaml.safe_load(SPECS[0].read_text())
    bad["system"]["colour"] = "red"
    assert not validator.is_valid(bad)
    # --out writes the same text
    assert main(["schema", "--out", str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text()) == schema


@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.stem)
def test_check_prints_summary(path, capsys):
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    spec = gc.load_spec(path)
    assert spec.name in out and spec.system.manifold in out
    for c in spec.constraints:
        assert c.name in out
    assert "c1" in out


def test_simulate_one_controller_writes_promised_files(tmp_path, capsys):
    spec_path = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
    out = tmp_path / "run"
    rc = main(["simulate", str(spec_path), "--out", str(out), "--t-final", "0.5", "--quiet"])
    assert rc == 0
    table = capsys.readouterr().out
    assert "clf_cbf_qp" in table
    d = np.load(out / "trajectory.npz")
    n = len(d["t"])
    assert n == 501  # every integration step recorded (dt = 1e-3) plus t = 0
    assert d["q"].shape == (n, 3) and d["v"].shape == (n, 3) and d["u"].shape == (n, 3)
    assert d["V"].shape == (n,) and d["g"].shape == (n, 2) and d["h"].shape == (n, 2)
    assert d["status"].shape == (n,)
    s = json.loads((out / "summary.json").read_text())
    for key in (
        "controller",
        "min_g",
        "min_h",
        "final_tracking_error",
        "max_manifold_error",
        "infeasible_steps",
        "safe",
    ):
        assert key in s
    assert s["controller"] == "clf_cbf_qp" and len(s["min_g"]) == 2
    assert s["min_g"] == pytest.approx(d["g"].min(axis=0).tolist())
    assert s["safe"] == bool(min(s["min_g"]) >= -1e-9)
    assert (out / "timeseries.png").stat().st_size > 10_000
    assert (out / "motion3d.png").stat().st_size > 10_000
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*"))


def test_simulate_several_controllers_go_to_subfolders(tmp_path, capsys):
    spec_path = ROOT / "specs" / "so3_rigid_body_cones.yaml"
    out = tmp_path / "cmp"
    rc = main(
        [
            "simulate",
            str(spec_path),
            "--out",
            str(out),
            "--controller",
            "geometric_pd,clf_cbf_qp",
            "--t-final",
            "0.2",
            "--record-every",
            "10",
            "--quiet",
        ]
    )
    assert rc == 0
    for k in ("geometric_pd", "clf_cbf_qp"):
        d = np.load(out / k / "trajectory.npz")
        assert d["q"].shape[1:] == (3, 3) and len(d["t"]) == 21
        assert json.loads((out / k / "summary.json").read_text())["controller"] == k
    assert len(json.loads((out / "comparison.json").read_text())) == 2
    assert (out / "timeseries.png").exists()


def test_simulate_bad_controller_is_one_line_exit_2(tmp_path, capsys):
    rc = main(["simulate", str(SPECS[0]), "--out", str(tmp_path), "--controller", "lqr"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--controller" in err and "lqr" in err
