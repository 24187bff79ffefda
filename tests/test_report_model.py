"""The verify report's typed model (geocbf_spec.verify.report_model) and the schema generated
from it: the shipped file is the generated one, every real report (specs, campaigns, a sweep,
the CLI's files) follows both the model and the schema, the contract of the former hand-written
schema (tests/data/verify_report_hand_v1.schema.json) is kept, and drift is refused."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from pydantic import ValidationError

import geocbf_spec as gc
from geocbf_spec.cli import main
from geocbf_spec.verify import VerifyReport, report_schema, validate_report, verify_spec
from geocbf_spec.verify.campaign import compare, load_campaign
from geocbf_spec.verify.report_model import (
    VerifyReportModel,
    check_report_data,
    report_json_schema,
    schema_text,
)
from geocbf_spec.verify.report_model import main as model_main

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.yaml"))
CAMPAIGNS = sorted((ROOT / "verify").glob("*.yaml"))
SHIPPED = ROOT / "geocbf_spec" / "schemas" / "verify_report.schema.json"
HAND = json.loads((ROOT / "tests" / "data" / "verify_report_hand_v1.schema.json").read_text())
_HAND = jsonschema.validators.validator_for(HAND)
_HAND.check_schema(HAND)
HAND_VALIDATOR = _HAND(HAND)
"""``jsonschema.validate(x, HAND)`` checks the schema on every call; checked once here."""
TINY = dict(samples=300, probes=32, lipschitz_pairs=8, margin_pairs=100, on_d_samples=100)


def _both(data: dict[str, Any]) -> None:
    """Valid under the model, the shipped schema and the former hand-written schema."""
    text = json.dumps(data)
    check_report_data(text)
    validate_report(json.loads(text))
    error = jsonschema.exceptions.best_match(HAND_VALIDATOR.iter_errors(json.loads(text)))
    if error is not None:  # what jsonschema.validate raises
        raise error


def _refused(data: dict[str, Any]) -> None:
    """Refused by the model and by the shipped schema."""
    text = json.dumps(data)
    with pytest.raises(ValidationError):
        check_report_data(text)
    with pytest.raises(jsonschema.ValidationError):
        validate_report(json.loads(text))


def _spec_report(p: Path) -> dict[str, Any]:
    return verify_spec(gc.load_spec(p), source=str(p), **TINY).to_json()


def _campaign_report(p: Path) -> dict[str, Any]:
    camp, spec, source = load_campaign(p)
    rep = verify_spec(spec, source=source, **{**camp.settings.options(), **TINY})
    rep.data["campaign"] = compare(camp, rep, p)
    return rep.to_json()


# the reports the per-field tests edit (one spec, one failing campaign, no constraints); the
# ones of every other spec and campaign (about 25 core-s) are made by ``all_reports`` alone
FIELD_SPEC, FIELD_CAMPAIGN = "paper_fig2_point_mass", "fault_unequal_gamma_spheres"


@pytest.fixture(scope="module")
def reports() -> dict[str, dict[str, Any]]:
    spec = gc.load_spec(ROOT / "tests/data/s2_minimal.yaml")  # no constraints at all
    return {
        f"spec:{FIELD_SPEC}": _spec_report(ROOT / "specs" / f"{FIELD_SPEC}.yaml"),
        f"campaign:{FIELD_CAMPAIGN}": _campaign_report(ROOT / "verify" / f"{FIELD_CAMPAIGN}.yaml"),
        "no-constraints": verify_spec(spec, **TINY).to_json(),
    }


@pytest.fixture(scope="module")
def all_reports(reports) -> dict[str, dict[str, Any]]:
    out = dict(reports)
    for p in SPECS:
        if f"spec:{p.stem}" not in out:
            out[f"spec:{p.stem}"] = _spec_report(p)
    for p in CAMPAIGNS:
        if f"campaign:{p.stem}" not in out:
            out[f"campaign:{p.stem}"] = _campaign_report(p)
    return out


# ------------------------------------------------------------------------- the shipped file
def test_shipped_schema_is_the_generated_one():
    assert SHIPPED.read_text() == schema_text()
    assert report_schema() == report_json_schema()
    assert model_main(["--check"]) == 0


def test_generator_entry_point_writes_and_checks(tmp_path, monkeypatch):
    import geocbf_spec.verify.report_model as rm

    target = tmp_path / "schema.json"
    monkeypatch.setattr(rm, "_shipped_path", lambda: target)
    assert rm.main(["--check"]) == 1  # missing
    target.write_text("{}\n")
    assert rm.main(["--check"]) == 1  # stale
    assert rm.main([]) == 0 and target.read_text() == schema_text()
    assert rm.main(["--check"]) == 0
    assert rm.main(["--bogus"]) == 2


def test_generator_runs_as_a_module():
    res = subprocess.run(
        [sys.executable, "-m", "geocbf_spec.verify.report_model", "--check"],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "up to date" in res.stdout and "RuntimeWarning" not in res.stderr


def _defs_and_root(schema: dict[str, Any]):
    yield "<root>", schema
    yield from schema["$defs"].items()


def test_schema_is_valid_and_every_field_is_described():
    schema = report_json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == HAND["$schema"] and schema["$id"] == HAND["$id"]
    assert schema["title"] == HAND["title"] and schema["description"] == HAND["description"]
    for name, block in _defs_and_root(schema):
        assert block["additionalProperties"] is False, name
        assert block.get("description"), name
        for key, prop in block["properties"].items():
            # pydantic leaves out a field's description when it repeats its model's docstring
            described = prop.get("description") or _resolve(schema, prop).get("description")
            assert described, f"{name}.{key}"
            assert "default" not in prop, f"{name}.{key}"  # absent keys have no default


def _deref(schema: dict[str, Any], node: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in node:
        node = schema["$defs"][node["$ref"].split("/")[-1]]
    return node


def _resolve(schema: dict[str, Any], node: dict[str, Any]) -> dict[str, Any]:
    """The schema of a value: references followed, a nullable's null branch dropped."""
    node = _deref(schema, node)
    alts = [a for a in node.get("anyOf", []) if a != {"type": "null"}]
    return _resolve(schema, alts[0]) if len(alts) == 1 and "properties" not in node else node


def _walk_hand(hand: dict[str, Any], gen: dict[str, Any], root: dict[str, Any], path: str):
    """Every key the hand schema required, the generated one requires; same enums and consts."""
    raw = _deref(root, gen)
    gen = _resolve(root, gen)
    for key in hand.get("required", []):
        assert key in gen.get("required", []), f"{path}.{key} is no longer required"
    for key, sub in hand.get("properties", {}).items():
        assert key in gen["properties"], f"{path}.{key} is gone"
        _walk_hand(sub, gen["properties"][key], root, f"{path}.{key}")
    if "items" in hand:
        _walk_hand(hand["items"], gen["items"], root, f"{path}[]")
    for kw in ("enum", "const", "minimum", "maximum", "exclusiveMaximum", "minItems"):
        if kw in hand:
            if kw == "minItems" and path.endswith(".v"):
                assert gen[kw] == 1, path  # v: any input dimension n (was exactly 3)
                continue
            assert gen.get(kw) == hand[kw], f"{path}: {kw} {gen.get(kw)} != {hand[kw]}"
    if "type" in hand and "enum" not in hand:
        want = {hand["type"]} if isinstance(hand["type"], str) else set(hand["type"])
        alts = raw["anyOf"] if "anyOf" in raw else [raw]
        got = {_deref(root, a).get("type") for a in alts}
        assert got == want, f"{path}: {got} != {want}"


def test_contract_of_the_hand_written_schema_is_kept():
    schema = report_json_schema()
    _walk_hand(HAND, schema, schema, "")
    assert schema["allOf"] == HAND["allOf"]  # the fail rule


# ------------------------------------------------------------------------------ real reports
def test_every_example_report_validates(all_reports):
    reports = all_reports
    assert len(reports) == len(SPECS) + len(CAMPAIGNS) + 1
    for name, data in reports.items():
        try:
            _both(data)
        except Exception as exc:  # pragma: no cover - the message names the report
            raise AssertionError(f"{name}: {exc}") from exc
    assert any(d["feasibility"]["counterexamples"] for d in reports.values())
    assert any(d["singular_set"]["counterexamples"] for d in reports.values())
    assert any(d["verdict"] == "fail" for d in reports.values())


def test_cli_files_of_a_campaign_and_a_sweep_validate(tmp_path, capsys):
    out = tmp_path / "camp.json"
    code = main(["verify", str(CAMPAIGNS[0]), "--samples", "300", "--json", str(out), "--quiet"])
    data = json.loads(out.read_text())
    assert code == 0 and data["campaign"]["matches"]
    _both(data)
    sweep = ROOT / "verify" / "sweep_equal_gamma_spheres.yaml"
    main(["verify", str(sweep), "--samples", "200", "--out", str(tmp_path / "sw"), "--quiet"])
    variants = sorted((tmp_path / "sw" / "variants").glob("*.json"))
    assert variants
    for p in variants:
        data = json.loads(p.read_text())
        assert "sweep" in data and "campaign" in data and "shard_dir" in data["run"]
        _both(data)
    capsys.readouterr()


def test_cli_subprocess_writes_a_valid_report(tmp_path):
    out = tmp_path / "r.json"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "geocbf_spec.cli",
            "verify",
            str(SPECS[0]),
            "--samples",
            "200",
            "--workers",
            "2",
            "--json",
            str(out),
            "--quiet",
        ],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode in (0, 3), res.stderr
    data = json.loads(out.read_text())
    assert data["run"]["workers"] == 2 and data["run"]["processes"] >= 1
    _both(data)


def test_model_does_not_change_the_report(reports):
    data = reports["campaign:fault_unequal_gamma_spheres"]
    model = check_report_data(json.dumps(data))
    assert model.model_dump(mode="json", exclude_unset=True) == data


# ------------------------------------------------------------------- optional keys and forms
def test_optional_forms_validate(reports):
    base = reports["campaign:fault_unequal_gamma_spheres"]
    d = copy.deepcopy(base)
    short = {k: d["lipschitz"][k] for k in ("controller", "backend", "times")}
    d["lipschitz"] = {**short, "status": "INCONCLUSIVE", "summary": "no states", "pairs": 0}
    d["checks"]["lipschitz"]["status"] = "INCONCLUSIVE"
    _both(d)  # the early return of the Lipschitz audit
    d = copy.deepcopy(base)
    ce = d["feasibility"]["counterexamples"][0]
    ce.update(linprog_margin=None, linprog_note="linprog could not solve this state")
    del ce["qp_status"], ce["qp_feasible"], ce["index"]
    del d["run"]["processes"]
    d["feasibility"]["margin_lipschitz"].pop("cap")
    _both(d)
    d = copy.deepcopy(base)
    d["feasibility"]["counterexamples"][0]["qp_feasible"] = None  # a state error of the QP
    d["singular_set"]["components"][-1]["max_psi0_norm"] = None
    _both(d)


# --------------------------------------------------------------------------------- drift
def _set(d: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    d = copy.deepcopy(d)
    *head, last = path.split(".")
    node: Any = d
    for k in head:
        node = node[int(k)] if isinstance(node, list) else node[k]
    node[last] = value
    return d


def _drop(d: dict[str, Any], path: str) -> dict[str, Any]:
    d = copy.deepcopy(d)
    *head, last = path.split(".")
    node: Any = d
    for k in head:
        node = node[int(k)] if isinstance(node, list) else node[k]
    del node[last]
    return d


@pytest.mark.parametrize(
    "path, value",
    [
        ("new_block", {}),  # an unknown key at the top
        ("settings.workers", 2),  # ... in a block
        ("feasibility.counterexamples.0.extra", 1),  # ... in a list item
        ("lipschitz.worst_pairs.0.x.u", [0.0, 0.0, 0.0]),  # ... in a nested state
        ("settings.samples", "300"),  # a string for an integer
        ("settings.samples", True),  # a bool for an integer
        ("settings.samples", 0),  # below the minimum
        ("settings.seed", -1),
        ("domain.acceptance_ratio", 1.5),  # a fraction above 1
        ("verdict", "PASS"),  # wrong case
        ("schema_version", 2),
        ("schema_version", True),  # const 1, not true
        ("spec.manifold", "S3"),
        ("feasibility.counterexamples.0.margin", 0.0),  # a counterexample is infeasible
        ("feasibility.counterexamples.0.linprog_note", None),  # absent, never null
        ("feasibility.counterexamples.0.v", []),
        ("run.processes", None),
        ("run.executor", "threads"),
        ("initial_state.status", "INCONCLUSIVE"),
        ("certificate.assumptions", []),
        ("certificate.kind", "proof"),
        ("feasibility.binding_rows.inner", -1),
        ("singular_set.near_D.0.fraction", [2.0]),
    ],
)
def test_drift_is_refused(reports, path, value):
    _refused(_set(reports["campaign:fault_unequal_gamma_spheres"], path, value))


@pytest.mark.parametrize(
    "path",
    ["verdict", "run", "settings.probes", "feasibility.counterexamples.0.g", "lipschitz.backend"],
)
def test_missing_keys_are_refused(reports, path):
    _refused(_drop(reports["campaign:fault_unequal_gamma_spheres"], path))


def test_campaign_and_sweep_blocks_are_typed(reports):
    d = reports["campaign:fault_unequal_gamma_spheres"]
    _refused(_set(d, "campaign.expected_verdicts", []))
    _refused(_set(d, "campaign.expected_verdicts", ["maybe"]))
    _refused(_set(d, "campaign.expected_checks", {"speed": ["PASS"]}))
    _both(_set(d, "sweep", {"variant": 0, "parameters": {"a.b": 1.5, "c": "x"}}))
    _refused(_set(d, "sweep", {"variant": -1, "parameters": {}}))
    _refused(_set(d, "sweep", {"variant": 0}))


def test_fail_verdict_needs_evidence(reports):
    d = copy.deepcopy(reports["spec:paper_fig2_point_mass"])
    assert not d["feasibility"]["counterexamples"] and not d["singular_set"]["counterexamples"]
    _refused(_set(d, "verdict", "fail"))
    d = _set(d, "verdict", "fail")
    d["checks"]["initial_state"]["status"] = "FAIL"
    _both(d)


def test_report_checks_itself_where_produced_and_written(reports, tmp_path):
    data = copy.deepcopy(reports["campaign:fault_unequal_gamma_spheres"])
    rep = VerifyReport(data)
    assert rep.check() is rep
    rep.data["campaign"]["typo"] = 1  # drift added after production
    with pytest.raises(ValidationError, match="typo"):
        rep.write(tmp_path / "r.json")
    assert not (tmp_path / "r.json").exists()
    del rep.data["campaign"]["typo"]
    rep.write(tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text()) == data


def test_numpy_values_are_checked_as_written(reports, tmp_path):
    data = copy.deepcopy(reports["spec:paper_fig2_point_mass"])
    data["settings"]["samples"] = np.int64(data["settings"]["samples"])
    data["domain"]["input_box"]["lower"] = np.asarray(data["domain"]["input_box"]["lower"])
    data["initial_state"]["on_manifold"] = np.bool_(True)
    VerifyReport(data).check().write(tmp_path / "r.json")
    _both(json.loads((tmp_path / "r.json").read_text()))


def test_nan_passes_the_check_but_not_the_writer(reports, tmp_path):
    data = _set(reports["spec:paper_fig2_point_mass"], "lipschitz.ratio_spread", float("nan"))
    rep = VerifyReport(data).check()
    with pytest.raises(ValueError, match="JSON"):
        rep.write(tmp_path / "r.json")


def test_model_is_frozen(reports):
    model = VerifyReportModel.model_validate_json(json.dumps(reports["no-constraints"]))
    with pytest.raises(ValidationError):
        model.verdict = "fail"  # type: ignore[misc]
    assert model.spec.constraints == [] and model.initial_state.g is None


def test_a_file_name_that_is_not_utf8_is_written(tmp_path, capsys):
    """argv and file names that are not UTF-8 carry \\udcXX surrogates into ``spec.source``:
    json writes and reads them back; the check must not refuse them (pydantic's JSON parser
    does)."""
    name = tmp_path / "x\udcff.yaml"
    name.write_bytes((ROOT / "tests/data/s2_minimal.yaml").read_bytes())
    out = tmp_path / "r.json"
    code = main(["verify", str(name), "--samples", "100", "--json", str(out), "--quiet"])
    data = json.loads(out.read_text())
    assert code == 0 and data["spec"]["source"] == str(name)
    _both(data)
    capsys.readouterr()
