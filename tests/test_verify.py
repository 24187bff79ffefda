"""Tests of ``geocbf verify``: exact margins vs HiGHS, sampling, counterexamples re-checked
independently, campaigns, the CLI, the JSON schema and worker-count independence."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.cli import main
from geocbf_spec.errors import SpecError, UsageError
from geocbf_spec.verify import (
    box_margin,
    margin_linprog,
    recheck_state,
    validate_report,
    verify_spec,
)
from geocbf_spec.verify.campaign import deep_merge, load_campaign
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.core import FALSIFY_WHERE, _audit_controller
from geocbf_spec.verify.sampling import Domain, r_sequence_alpha

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.yaml"))
CAMPAIGNS = sorted((ROOT / "verify").glob("*.yaml"))
SMALL = dict(probes=64, lipschitz_pairs=12, margin_pairs=200, on_d_samples=300)


def _random_rows(rng, n, l, degenerate=False):
    a = rng.normal(size=(n, l, 3))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b = rng.normal(size=(n, l)) * rng.choice([0.1, 1.0, 5.0], size=(n, 1))
    if degenerate:
        # antiparallel pairs, duplicated rows, axis-aligned rows and rows of D (a = 0)
        a[: n // 4, 1] = -a[: n // 4, 0]
        a[n // 4 : n // 2, 1] = a[n // 4 : n // 2, 0]
        a[n // 2 : 3 * n // 4, 0] = np.eye(3)[rng.integers(0, 3, n // 4)]
        a[3 * n // 4 :, -1] = 0.0
    return a, b


# ------------------------------------------------------------------------ exact margin vs LP
@pytest.mark.parametrize("l", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("degenerate", [False, True])
def test_margin_matches_highs_on_random_rows(l, degenerate):
    rng = np.random.default_rng(10 * l + degenerate)
    n = 400
    a, b = _random_rows(rng, n, l, degenerate and l >= 2)
    lo = -rng.uniform(0.1, 3.0, 3)
    hi = rng.uniform(0.1, 3.0, 3)
    if l == 3:
        lo = hi - rng.uniform(0.1, 1.0, 3)  # a box that does not contain 0
    got = box_margin(a, b, lo, hi)
    ref = np.array([margin_linprog(a[i], b[i], lo, hi) for i in range(n)])
    assert np.abs(got.margin - ref).max() <= 1e-9
    # the multiplier is in the simplex and certifies the value (weak duality)
    lam = got.lam
    assert (lam >= 0).all() and np.allclose(lam.sum(-1), 1.0)
    c = np.einsum("sl,slj->sj", lam, a)
    F = (lam * b).sum(-1) + np.maximum(lo * c, hi * c).sum(-1)
    assert np.abs(F - got.margin).max() <= 1e-9


@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.stem)
def test_margin_matches_highs_on_real_states(path):
    spec = gc.load_spec(path)
    ctx = VerifyContext(spec, 3)
    q, v = ctx.domain.states(np.arange(1500))
    an = ctx.analyse(q, v)
    a, b = ctx.scaled(an.rows)
    for box in [(ctx.lo, ctx.hi), (np.full(3, -2.0), np.full(3, 1.0))]:
        got = box_margin(a, b, *box).margin
        ref = np.array([margin_linprog(a[i], b[i], *box) for i in range(0, 1500, 3)])
        assert np.abs(got[::3] - ref).max() <= 1e-9 * max(1.0, np.abs(ref).max())


# ------------------------------------------------------------------------------ sampling
def test_r_sequence_and_shards_are_index_based():
    alpha = r_sequence_alpha(6)
    phi = 1.0 / alpha[0]
    assert abs(phi**7 - phi - 1.0) < 1e-12
    spec = gc.load_spec(ROOT / "specs/so3_rigid_body_cones.yaml")
    dom = Domain.from_spec(spec, VerifyContext(spec, 0).manifold, 5)
    q_all, v_all = dom.states(np.arange(1000))
    q_part, v_part = dom.states(np.arange(400, 700))
    assert np.array_equal(q_all[400:700], q_part) and np.array_equal(v_all[400:700], v_part)
    # states are on the tangent bundle and velocities within the ball
    man = VerifyContext(spec, 0).manifold
    assert float(man.residual(q_all, v_all).max()) < 1e-12
    assert np.linalg.norm(v_all, axis=-1).max() <= spec.verification.velocity_bound + 1e-12
    # uniformity (Haar) of K's sampling (without the proposal of sampling inside C, which
    # draws in the annulus about the keep-in centre): the mean of R is ~0 and E[tr R] = 0
    assert dom.proposal is not None
    q_k, _ = dataclasses.replace(dom, proposal=None).states(np.arange(1000))
    assert abs(np.trace(q_k, axis1=1, axis2=2).mean()) < 0.05


def test_r3_box_rules():
    text = (ROOT / "specs/paper_fig2_point_mass.yaml").read_text()
    spec = gc.loads_spec(text)
    ctx = VerifyContext(spec, 0)
    assert np.allclose(ctx.domain.box[0], -3.0) and np.allclose(ctx.domain.box[1], 3.0)
    # no keep-inside ball and no position_bounds: a clear usage error
    only_outside = text.replace("keep: inside", "keep: outside").replace(
        "radius: 3.0", "radius: 1.5"
    )
    only_outside = only_outside.replace("q: [2.0, 0.0, 0.0]", "q: [2.5, 0.0, 0.0]")
    spec2 = gc.loads_spec(only_outside)
    with pytest.raises(UsageError, match="position_bounds"):
        VerifyContext(spec2, 0)
    spec3 = gc.loads_spec(
        only_outside.replace(
            "input_bound: 50.0",
            "input_bound: 50.0\n  position_bounds: {lower: [-4, -4, -4], upper: [4, 4, 4]}",
        )
    )
    assert np.allclose(VerifyContext(spec3, 0).domain.box[1], 4.0)


# ------------------------------------------------------------------------ whole-run checks
@pytest.fixture(scope="module")
def fault_reports():
    out = {}
    for p in CAMPAIGNS:
        camp, spec, source = load_campaign(p)
        opts = {**SMALL, **camp.settings.options()}
        opts["samples"] = min(opts.get("samples", 20000), 8000)
        out[p.stem] = (camp, spec, verify_spec(spec, source=source, **opts))
    return out


@pytest.mark.parametrize("name", [p.stem for p in CAMPAIGNS])
def test_campaign_verdicts_and_schema(fault_reports, name):
    from geocbf_spec.verify.campaign import compare

    camp, _spec, rep = fault_reports[name]
    res = compare(camp, rep, name)
    assert res["matches"], res["mismatches"]
    data = json.loads(json.dumps(rep.to_json()))
    validate_report(data)
    if name.startswith("clean") or "control" in name:
        assert rep.verdict != "fail" and not rep.counterexamples


def test_every_counterexample_is_real(fault_reports):
    """Each reported counterexample: on the manifold, in C, and infeasible for an independent
    LP (HiGHS) and for the QP backends (daqp and cvxpy/Clarabel) with the same input box."""
    checked = 0
    for _name, (_camp, spec, rep) in fault_reports.items():
        ctx = VerifyContext(spec, 0)
        qps = [_audit_controller(ctx)]
        qps.append(
            qps[0].__class__(
                ctx.manifold,
                ctx.constraints,
                ctx.clf,
                ctx.reference,
                kind="clf_cbf_qp",
                bounds=(ctx.lo, ctx.hi),
                backend="cvxpy",
            )
        )
        for ce in rep.counterexamples:
            q = np.asarray(ce["q"])
            v = np.asarray(ce["v"])
            assert float(ctx.manifold.residual(q, v)) < 1e-9
            r = ctx.rows(q[None], v[None], ce["t"])  # a moving constraint: at its t
            assert (r.g >= 0).all() and (r.h >= 0).all()
            a, b = ctx.scaled(r)
            assert margin_linprog(a[0], b[0], ctx.lo, ctx.hi) < 0
            assert abs(margin_linprog(a[0], b[0], ctx.lo, ctx.hi) - ce["margin"]) < 1e-8
            # a falsification state may sit at a small negative margin, where a backend can
            # report its failure as inaccurate rather than infeasible (never as feasible)
            ok = ("infeasible_fallback",)
            if ce["where"].startswith(FALSIFY_WHERE):
                ok = ("infeasible_fallback", "inaccurate_fallback")
            for qp in qps:
                res = qp.step(ce["t"], q, v)
                assert not res.feasible and res.status in ok
            checked += 1
    assert checked >= 10


def test_fault_details(fault_reports):
    _, _, rep = fault_reports["fault_keep_inside_centre_high_speed"]
    sing = rep.data["singular_set"]
    centre = [c for c in sing["components"] if c["component"] == "centre" and "speed_limit" in c]
    assert centre and centre[0]["speed_limit"] == pytest.approx(
        math.sqrt(10 * (2 * (1 - math.cos(math.radians(80)))) ** 3)
    )
    assert all(ce["distance_to_D"] == 0 for ce in sing["counterexamples"])
    # on D the binding row is the degenerate keep-in row: -|W|^2 + mu (gamma b)^3 < 0
    for ce in sing["counterexamples"]:
        assert np.linalg.norm(ce["v"]) > centre[0]["speed_limit"]
    _, _, rep2 = fault_reports["fault_tight_input_bounds_near_D"]
    cl = rep2.data["feasibility"]["clusters"]
    assert rep2.data["feasibility"]["infeasible"] > 0 and cl["min_distance_to_D"] < 0.5
    _, _, rep3 = fault_reports["fault_unequal_gamma_spheres"]
    assert set(rep3.counterexamples[0]["binding_rows"]) == {"inner_sphere", "outer_sphere"}


def test_singular_set_exponents(fault_reports):
    for _name, (_camp, _spec, rep) in fault_reports.items():
        if not _name.startswith("clean"):
            continue
        for near in rep.data["singular_set"]["near_D"]:
            e = near["exponent_hill"]
            assert e is not None and 0.4 * near["expected_codimension"] < e < 2.5 * max(
                near["expected_codimension"], 1
            ), (_name, near)


def test_statistical_statement_and_certificate_never_overclaim(fault_reports):
    _, _, rep = fault_reports["clean_fig2_point_mass"]
    cert = rep.data["certificate"]
    n = rep.data["feasibility"]["samples"]
    assert cert["fraction_upper_bound"] == pytest.approx(1 - 0.05 ** (1 / n))
    if cert["kind"] == "certified":
        assert cert["bound"] > 0 and rep.data["feasibility"]["infeasible"] == 0
    else:
        assert rep.checks["feasibility"] == "INCONCLUSIVE"
        assert rep.verdict != "pass"
    # with infeasible states: Clopper-Pearson, never certified
    _, _, rep2 = fault_reports["fault_unequal_gamma_spheres"]
    assert rep2.data["certificate"]["kind"] == "statistical"
    assert "Clopper-Pearson" in rep2.data["certificate"]["statement"]


def test_report_identical_for_one_and_two_workers():
    spec = gc.load_spec(ROOT / "specs/paper_fig3_spherical_pendulum.yaml")
    opts = dict(SMALL, samples=3 * 8192 + 100, seed=4)
    r1 = verify_spec(spec, workers=1, **opts).to_json()
    r2 = verify_spec(spec, workers=2, **opts).to_json()
    for r in (r1, r2):
        r.pop("run")
        r["settings"].pop("workers", None)
    assert json.dumps(r1, sort_keys=True) == json.dumps(r2, sort_keys=True)


def test_seed_changes_the_sample_but_not_the_verdict():
    spec = gc.load_spec(ROOT / "specs/paper_fig2_point_mass.yaml")
    a = verify_spec(spec, samples=2000, seed=0, **SMALL)
    b = verify_spec(spec, samples=2000, seed=1, **SMALL)
    assert a.data["feasibility"]["min_margin"] != b.data["feasibility"]["min_margin"]
    assert a.verdict == b.verdict


# ------------------------------------------------------------------------------ campaigns
def test_deep_merge():
    base = {"a": {"b": 1, "c": [1, 2]}, "d": 1}
    out = deep_merge(base, {"a": {"c": [3], "e": 2}})
    assert out == {"a": {"b": 1, "c": [3], "e": 2}, "d": 1}
    assert base["a"]["c"] == [1, 2]


def test_bad_campaigns(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("spec: ../nope.yaml\nexpect: {verdict: fail}\n")
    with pytest.raises(SpecError, match="does not exist"):
        load_campaign(p)
    p.write_text(f"spec: {SPECS[0]}\nexpect: {{verdict: maybe}}\nbogus: 1\n")
    with pytest.raises(SpecError, match=r"bogus|verdict"):
        load_campaign(p)
    p.write_text(
        f"spec: {SPECS[0]}\noverrides: {{clf: {{alpha: -1}}}}\nexpect: {{verdict: fail}}\n"
    )
    with pytest.raises(SpecError, match="alpha"):
        load_campaign(p)


# ----------------------------------------------------------------------------------- CLI
def test_cli_spec_json_and_replay(tmp_path, capsys):
    camp = ROOT / "verify/fault_unequal_gamma_spheres.yaml"
    out = tmp_path / "r.json"
    code = main(["verify", str(camp), "--samples", "3000", "--json", str(out), "--quiet"])
    text = capsys.readouterr().out
    assert code == 0 and "MATCHES" in text and "verdict: FAIL" in text
    data = json.loads(out.read_text())
    validate_report(data)
    assert data["verdict"] == "fail" and data["campaign"]["matches"]
    ce = data["feasibility"]["counterexamples"][0]
    assert "replay:" in text
    state = json.dumps({"q": ce["q"], "v": ce["v"], "t": ce["t"]})
    code = main(["verify", str(camp), "--replay", state])
    rtext = capsys.readouterr().out
    assert code == 1 and "INFEASIBLE" in rtext
    # a feasible state replays with exit 0
    code = main(["verify", str(camp), "--replay", '{"q": [1.1, 0, 0], "v": [0, 0, 0]}'])
    assert code == 0 and "feasible" in capsys.readouterr().out


def test_cli_exit_codes_for_specs_and_bad_input(tmp_path, capsys):
    spec = ROOT / "specs/paper_fig2_point_mass.yaml"
    assert main(["verify", str(spec), "--samples", "1500", "--quiet"]) == 3
    cap = capsys.readouterr()
    assert "verdict: INCONCLUSIVE" in cap.out and cap.err == ""
    assert main(["verify", str(spec), "--samples", "1500"]) == 3
    assert "verify: feasibility sampling: 100%" in capsys.readouterr().err
    assert main(["verify", str(spec), "--samples", "0"]) == 2
    assert main(["verify", str(spec), "--workers", "0"]) == 2
    assert main(["verify", str(tmp_path / "missing.yaml")]) == 2
    assert main(["verify", str(spec), "--replay", "{not json"]) == 2
    assert main(["verify", str(spec), "--replay", '{"q": [1, 0], "v": [0, 0, 0]}']) == 2
    assert main(["verify", str(spec), "--json", str(tmp_path / "no/such/dir/r.json")]) == 2
    err = capsys.readouterr().err
    assert "--samples" in err and "--workers" in err


def test_cli_campaign_mismatch_exits_1(tmp_path, capsys):
    p = tmp_path / "wrong.yaml"
    p.write_text(
        f"spec: {ROOT / 'specs/paper_fig2_point_mass.yaml'}\nsettings: {{samples: 1500}}\n"
        "expect: {verdict: fail}\n"
    )
    assert main(["verify", str(p), "--quiet"]) == 1
    assert "DOES NOT MATCH" in capsys.readouterr().out


def test_recheck_state_matches_report():
    spec = gc.load_spec(ROOT / "specs/so3_3d_pendulum_gravity.yaml")
    ctx = VerifyContext(spec, 0)
    q, v = np.eye(3), np.array([0.0, 0.0, 2.0])
    out = recheck_state(ctx, q, v, _audit_controller(ctx))
    assert out["linprog_margin"] > 0 and out["qp_feasible"]


def test_lipschitz_audit_confirms_the_fallback_jump():
    """Where the hard QP turns infeasible the zero fallback makes u jump: the bisection of the
    worst pair keeps an O(1) change across a distance ~1e-11 (a confirmed discontinuity)."""
    _camp, spec, _ = load_campaign(ROOT / "verify/fault_unequal_gamma_spheres.yaml")
    # whether the 3 worst sampled pairs straddle the infeasible set depends on the sample (main's
    # code confirmed a jump at 2 of the seeds 0..5, this one at 3 of 1..5): a few seeds, pairs only
    confirmed = []
    for seed in range(4):
        opts = dict(SMALL, lipschitz_pairs=60, closed_loops=0, falsify_evaluations=0)
        lip = verify_spec(spec, samples=4000, seed=seed, **opts).data["lipschitz"]
        assert lip["status"] == "INCONCLUSIVE"
        confirmed += [p for p in lip["jump_probes"] if p["jump"]]
    assert confirmed
    jp = max(confirmed, key=lambda p: p["final_change"])
    assert jp["final_change"] > 1.0 and jp["final_distance"] < 1e-9
    assert "infeasible_fallback" in jp["statuses"]
    # the closed loop from the initial state runs into the jump and chatters (deterministic)
    lip = verify_spec(spec, samples=2000, **dict(SMALL, falsify_evaluations=0)).data["lipschitz"]
    assert lip["status"] == "INCONCLUSIVE" and lip["flagged"] == ["chatter"]
    # clean specs: every probe collapses (Lipschitz)
    _, spec2, _ = load_campaign(ROOT / "verify/clean_fig2_point_mass.yaml")
    lip2 = verify_spec(spec2, samples=2000, **SMALL).data["lipschitz"]
    assert lip2["jumps_confirmed"] == 0 and lip2["status"] == "PASS"
    assert abs(lip2["slope"]) < 0.25


def test_certificate_logic_is_exactly_as_computed():
    from geocbf_spec.verify.core import VerifySettings, _certificate
    from geocbf_spec.verify.feasibility import ChunkSummary

    spec = gc.load_spec(ROOT / "specs/paper_fig3_spherical_pendulum.yaml")
    ctx = VerifyContext(spec, 0)
    st = VerifySettings(samples=1000, seed=0)
    ok = ChunkSummary(drawn=1000, accepted=500, infeasible=0, min_margin_away=10.0)
    cert = _certificate(ctx, st, ok, 0.5, {"estimate": 4.0, "pairs": 10, "cap": 20.0})
    assert cert["kind"] == "certified" and cert["bound"] == pytest.approx(10.0 - 8.0 * 0.5)
    assert "certified on K minus a tau-neighbourhood of D" in cert["statement"]
    assert any("estimate, not a bound" in a for a in cert["assumptions"])
    cert = _certificate(ctx, st, ok, 0.5, {"estimate": 20.0, "pairs": 10, "cap": 20.0})
    assert cert["kind"] == "statistical" and cert["bound"] < 0
    bad = ChunkSummary(drawn=1000, accepted=500, infeasible=3, min_margin_away=10.0)
    cert = _certificate(ctx, st, bad, 0.01, {"estimate": 0.0, "pairs": 10, "cap": 20.0})
    assert cert["kind"] == "statistical" and cert["bound"] is None
    from scipy.stats import beta

    assert cert["fraction_upper_bound"] == pytest.approx(beta.ppf(0.95, 4, 497), rel=1e-9)
    from geocbf_spec.verify.core import clopper_pearson_upper

    for k, n in [(1, 10), (5, 100), (50, 20000), (999, 1000)]:
        assert clopper_pearson_upper(k, n, 0.05) == pytest.approx(
            beta.ppf(0.95, k + 1, n - k), rel=1e-9
        )


def test_no_constraints_is_an_exact_pass():
    spec = gc.load_spec(ROOT / "tests/data/s2_minimal.yaml")
    rep = verify_spec(spec, samples=1000, **SMALL)
    assert rep.verdict == "pass" and rep.data["certificate"]["kind"] == "certified"
    validate_report(json.loads(json.dumps(rep.to_json())))


def test_margin_property_against_highs():
    """Hypothesis: arbitrary rows (including zero rows = points of D) and boxes."""
    from hypothesis import given, settings
    from hypothesis import strategies as hs

    fl = hs.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)

    @settings(max_examples=150, deadline=None)
    @given(
        l=hs.integers(1, 4),
        data=hs.lists(fl, min_size=16, max_size=16),
        box=hs.lists(hs.floats(0.01, 10.0), min_size=6, max_size=6),
        zero=hs.integers(-1, 3),
    )
    def check(l, data, box, zero):
        a = np.array(data[: 3 * l]).reshape(1, l, 3)
        b = np.array(data[12 : 12 + l]).reshape(1, l)
        if 0 <= zero < l:
            a[0, zero] = 0.0
        lo = -np.array(box[:3])
        hi = np.array(box[3:]) * np.sign(np.array(data[12:15]) + 0.5)  # box may exclude 0
        lo, hi = np.minimum(lo, hi - 0.01), np.maximum(lo + 0.01, hi)
        got = box_margin(a, b, lo, hi).margin[0]
        ref = margin_linprog(a[0], b[0], lo, hi)
        assert abs(got - ref) <= 1e-8 * max(1.0, abs(ref))

    check()
