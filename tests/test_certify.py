"""The branch-and-bound certificate (verify --certify): soundness on planted infeasible pockets,
truthful verdicts where it cannot certify, the report block and the CLI flags."""

from __future__ import annotations

import copy
import json
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from cli_inproc import run_cli

from geocbf_spec.spec import load_spec, validate_spec_data
from geocbf_spec.verify import certify as C
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.report_model import check_report_data

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs"


def _fig2(**changes: Any) -> Any:
    data = yaml.safe_load((SPECS / "paper_fig2_point_mass.yaml").read_text())
    data = copy.deepcopy(data)
    for key, val in changes.items():
        if key == "input_bound":
            data["verification"]["input_bound"] = val
        else:
            i, field = key.split("__")
            data["constraints"][int(i)][field] = val
    return validate_spec_data(data)


def _infeasible_states(ctx: VerifyContext, n: int = 200_000, seed: int = 0) -> int:
    """Brute force: infeasible states of K in C among ``n`` uniform draws (box x velocity box)."""
    rng = np.random.default_rng(seed)
    lo, hi = ctx.domain.box
    vb = ctx.domain.velocity_bound
    q = rng.uniform(lo, hi, (n, 3))
    v = rng.uniform(-vb, vb, (n, 3))
    an = ctx.analyse(q, v)
    ok = an.in_c & (np.linalg.norm(v, axis=1) <= vb)
    return int((an.margin.margin[ok] < -ctx.tol.audit_margin).sum())


def _sample_certified(ctx: VerifyContext, record: list, per_cell: int = 8, seed: int = 1) -> tuple:
    """Margins at random states of K in C inside every certified cell (on the manifold)."""
    rng = np.random.default_rng(seed)
    vb = float(ctx.domain.velocity_bound)
    worst, n = np.inf, 0
    for chart, lo, hi in record:
        for _ in range(per_cell):
            x = lo + (hi - lo) * rng.random(lo.shape)
            q, v0 = chart.state(x)
            v = np.asarray(v0)  # the cell's states of K: |v0| <= vb (the claim: K is covered)
            an = ctx.analyse(np.asarray(q), v)
            m = an.margin.margin[an.in_c & (np.linalg.norm(v, axis=-1) <= vb)]
            n += m.size
            if m.size:
                worst = min(worst, float(m.min()))
    return worst, n


@pytest.mark.parametrize(
    "changes",
    [
        {"input_bound": 8.0},  # an input bound a hair too small: a thin pocket near the corner
        {"input_bound": 8.0, "0__gamma": 0.5, "1__gamma": 6.0},  # unequal gammas, same box
    ],
)
def test_planted_pocket_is_never_certified(changes: dict[str, Any]):
    spec = _fig2(**changes)
    ctx = VerifyContext(spec, 0)
    assert _infeasible_states(ctx) > 0  # the pocket exists (a few in 1e5 states of K)
    record: list = []
    res = C.certify(ctx, 40_000, record=record)
    assert res.status in ("FAIL", "INCONCLUSIVE")
    worst, n = _sample_certified(ctx, record, per_cell=64)
    if res.status == "INCONCLUSIVE":  # the test has teeth: cells were certified ...
        assert res.data["counts"]["certified"] > 0 and n > 200
    assert worst >= -ctx.tol.audit_margin  # ... and not one state in them is infeasible
    if res.status == "FAIL":
        for q, v, m, _ in res.refuted:
            an = ctx.analyse(q[None], v[None])
            assert an.in_c[0] and an.margin.margin[0] < 0 and m < 0


@pytest.mark.parametrize(
    "name,scale",
    [("paper_fig3_spherical_pendulum.yaml", 0.004), ("paper_fig2_point_mass.yaml", 0.01)],
)
def test_cells_decided_certified_are_feasible(name: str, scale: float):
    """Small cells at random places of every chart: those decided "certified" contain no
    infeasible state, those "outside_C" no state of C (sampled inside them)."""
    ctx = VerifyContext(load_spec(SPECS / name), 0)
    vb = float(ctx.domain.velocity_bound)
    rng = np.random.default_rng(3)
    charts = C.charts_for(ctx)
    assert not isinstance(charts, str)
    certified = 0
    for ch in charts:
        x = ch.lo + (ch.hi - ch.lo) * rng.random((3000, ch.lo.shape[0]))
        w = scale * (ch.hi - ch.lo)
        lo, hi = np.maximum(ch.lo, x - w), np.minimum(ch.hi, x + w)
        kind, _ = C._decide(ctx, ch, lo, hi, vb, vb * vb, 0.05, [], 3)
        for label in ("certified", "outside_C"):
            m = kind == label
            if not m.any():
                continue
            rec = [(ch, lo[m], hi[m])]
            if label == "certified":
                certified += int(m.sum())
                worst, _ = _sample_certified(ctx, rec, per_cell=4)
                assert worst >= -ctx.tol.audit_margin
            else:
                for _ in range(4):
                    xp = lo[m] + (hi[m] - lo[m]) * rng.random(lo[m].shape)
                    q, v0 = ch.state(xp)
                    an = ctx.analyse(np.asarray(q), np.asarray(C._into_ball(v0, vb)))
                    assert not an.in_c.any()
    assert certified > 50


def test_refuted_cell_fails_with_a_rechecked_counterexample():
    # an input box far too small: infeasible states everywhere near the spheres
    spec = _fig2(input_bound=0.5)
    rep = verify_spec(spec, samples=256, certify=2000, lipschitz_pairs=4, margin_pairs=16)
    bb = rep.data["certificate"]["branch_and_bound"]
    assert rep.data["verdict"] == "fail"
    assert bb["status"] in ("FAIL", "INCONCLUSIVE")
    assert rep.data["checks"]["feasibility"]["status"] == "FAIL"
    for ce in rep.data["feasibility"]["counterexamples"]:
        assert ce["margin"] < 0 and ce["linprog_margin"] < 0


def test_so3_is_not_certifiable_and_verdict_is_sampling():
    spec = load_spec(SPECS / "so3_rigid_body_cones.yaml")
    rep = verify_spec(spec, samples=512, certify=100, lipschitz_pairs=4, margin_pairs=16)
    bb = rep.data["certificate"]["branch_and_bound"]
    assert bb["status"] == "NOT_CERTIFIABLE"
    assert bb["summary"].startswith("not certifiable here:")
    assert rep.data["verdict"] != "pass"  # D meets the boundary of C there: Prop. 2 (ii) fails
    assert rep.data["checks"]["singular_set"]["status"] == "INCONCLUSIVE"
    check_report_data(json.dumps(rep.data))


def test_moving_constraints_are_not_certifiable():
    ctx = VerifyContext(load_spec(SPECS / "pendulum_rotating_keepout.yaml"), 0)
    res = C.certify(ctx, 100)
    assert res.status == "NOT_CERTIFIABLE" and "moves" in res.data["summary"]


def test_budget_spent_is_inconclusive_with_extrapolation_and_cells():
    ctx = VerifyContext(load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml"), 0)
    res = C.certify(ctx, 3000)
    d = res.data
    assert res.status == "INCONCLUSIVE"
    assert d["cells_evaluated"] == 3000
    assert d["volumes"]["undecided"] > 0 and d["counts"]["undecided"] > 0
    assert 1 <= len(d["largest_undecided"]) <= 5
    assert "budget_estimate" in d
    total = sum(d["volumes"].values())
    assert total == pytest.approx(d["chart_volume"], rel=1e-9)  # the cells partition the cover
    assert [lv["depth"] for lv in d["levels"]] == list(range(len(d["levels"])))


def test_report_block_validates_and_verdict_not_pass_when_undecided():
    spec = load_spec(SPECS / "paper_fig2_point_mass.yaml")
    rep = verify_spec(spec, samples=512, certify=500, lipschitz_pairs=4, margin_pairs=16)
    bb = rep.data["certificate"]["branch_and_bound"]
    assert bb["status"] == "INCONCLUSIVE"
    assert rep.data["checks"]["feasibility"]["status"] != "PASS"
    assert "certify INCONCLUSIVE" in rep.data["feasibility"]["summary"]
    check_report_data(json.dumps(rep.data))


def _cli(*args: str) -> subprocess.CompletedProcess:
    """``geocbf verify ARGS`` (in this process: what is checked is the command's output and
    files, not a fresh interpreter; tests/cli_inproc.py)."""
    return run_cli("verify", *args)


def test_cli_cells_needs_certify_and_a_valid_budget():
    spec = str(SPECS / "paper_fig3_spherical_pendulum.yaml")
    r = _cli(spec, "--cells", "10")
    assert r.returncode == 2 and "--cells" in r.stderr and "--certify" in r.stderr
    r = _cli(spec, "--certify", "--cells", "0")
    assert r.returncode == 2 and "--cells" in r.stderr


def test_cli_certify_writes_the_block(tmp_path: Path):
    out = tmp_path / "r.json"
    r = _cli(str(SPECS / "paper_fig3_spherical_pendulum.yaml"), "--quiet", "--samples", "256",
             "--certify", "--cells", "300", "--json", str(out))  # fmt: skip
    assert r.returncode == 3, r.stderr
    data = json.loads(out.read_text())
    assert data["certificate"]["branch_and_bound"]["budget_cells"] == 300
    assert "certify INCONCLUSIVE" in r.stdout


def test_cli_out_writes_the_refinement_plot(tmp_path: Path):
    out = tmp_path / "run"
    r = _cli(str(SPECS / "paper_fig3_spherical_pendulum.yaml"), "--quiet", "--samples", "256",
             "--certify", "--cells", "500", "--out", str(out))  # fmt: skip
    assert r.returncode == 3, r.stderr
    png = out / "certify_levels.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("bad", ["exp", "copy"])
def test_an_unsupported_operation_is_not_certifiable_never_a_crash(monkeypatch, bad: str):
    """A row path the interval types cannot carry (an unlisted ufunc, a missing method) gives
    NOT_CERTIFIABLE with the reason; the sampling verdict stands."""
    real = C.cbf_rows

    def rows(man, cs, q, xi, a0, B, t):
        out = real(man, cs, q, xi, a0, B, t)
        if bad == "exp":
            np.exp(q)
        else:
            q.no_such_method()
        return out

    monkeypatch.setattr(C, "cbf_rows", rows)
    spec = load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml")
    rep = verify_spec(spec, samples=256, certify=50, lipschitz_pairs=4, margin_pairs=16)
    bb = rep.data["certificate"]["branch_and_bound"]
    assert bb["status"] == "NOT_CERTIFIABLE" and "not certifiable here" in bb["summary"]
    assert rep.data["checks"]["feasibility"]["status"] == "INCONCLUSIVE"


@pytest.mark.parametrize("bad", [True, -5, 2.5, "10", 0])
def test_verify_spec_refuses_a_bad_budget(bad: Any):
    from geocbf_spec.errors import UsageError

    with pytest.raises(UsageError, match="certify"):
        verify_spec(load_spec(SPECS / "paper_fig2_point_mass.yaml"), samples=64, certify=bad,
                    lipschitz_pairs=2, margin_pairs=4)  # fmt: skip


def test_workers_give_the_same_certificate():
    """The batches of a level run in a process pool with workers > 1; the merged certificate
    (counts, volumes, levels, largest undecided cells) is the one of a single process."""
    ctx = VerifyContext(load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml"), 0)
    one = dict(C.certify(ctx, 9000).data)
    two = dict(C.certify(ctx, 9000, workers=2).data)
    for key in ("elapsed_s", "cells_per_s", "summary"):
        one.pop(key), two.pop(key)
    assert one == two
    assert one["counts"]["outside_C"] > 0 and len(one["levels"]) > 5


def test_small_cells_in_c_are_certified_by_the_affine_policy():
    """Cells of 1.5 % of each chart extent around states of C (Fig. 3) are certified (the
    previous round's test, one fixed input per cell, needed cells of about 1 %), and the
    states of C sampled inside them are feasible."""
    ctx = VerifyContext(load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml"), 0)
    vb = float(ctx.domain.velocity_bound)
    ch = C.charts_for(ctx)[0]  # type: ignore[index]
    rng = np.random.default_rng(2)
    x = ch.lo + (ch.hi - ch.lo) * rng.random((6000, 4))
    q, v0 = ch.state(x)
    an = ctx.analyse(np.asarray(q), np.asarray(C._into_ball(v0, vb)))
    x = x[an.in_c & (np.linalg.norm(np.asarray(v0), axis=-1) < 0.95 * vb)][:300]
    w = 0.0075 * (ch.hi - ch.lo)
    lo, hi = x - w, x + w
    with np.errstate(all="ignore"):
        kind, _ = C._decide(ctx, ch, lo, hi, vb, vb * vb, 0.05, [], 3)
    assert (kind == "certified").mean() > 0.95
    worst, n = _sample_certified(ctx, [(ch, lo[kind == "certified"], hi[kind == "certified"])])
    assert n > 300 and worst >= -ctx.tol.audit_margin


def _sliver_region(ctx: VerifyContext) -> tuple[int, np.ndarray, np.ndarray]:
    """A box of face -z around the states where the 4e6-cell Fig. 3 run left slivers:
    q ~ (-0.57, -0.05, -0.82), v ~ (-0.85, 2.85, 0.41), on the velocity sphere |v| = 3."""
    charts = C.charts_for(ctx)
    assert not isinstance(charts, str)
    ci = [c.name for c in charts].index("face -z")
    centre = np.array([-0.695, -0.061, -1.135, 2.825])
    q, v = (np.asarray(t)[0] for t in charts[ci].state(centre[None]))
    assert np.allclose(q, [-0.57, -0.05, -0.82], atol=0.01)
    assert np.allclose(v, [-0.85, 2.85, 0.41], atol=0.01)
    w = np.array([0.1, 0.1, 1.5, 1.5])
    return ci, centre - w, centre + w


def test_aspect_cap_closes_the_sliver_region_the_score_alone_does_not():
    """Started from one box around the Fig. 3 slivers (issue 15), the score-only split rule
    keeps cutting the same coordinates and leaves slivers undecided within 6000 cells; with the
    aspect cap the same box is certified whole (PASS), and the states of C sampled in its
    certified cells are feasible."""
    ctx = VerifyContext(load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml"), 0)
    start = [_sliver_region(ctx)]
    with np.errstate(all="ignore"):
        old = C.certify(ctx, 6000, start=start, aspect=None)
        record: list = []
        new = C.certify(ctx, 6000, start=start, record=record)
    assert old.status == "INCONCLUSIVE" and old.data["counts"]["undecided"] > 1000
    chart = C.charts_for(ctx)[start[0][0]]  # type: ignore[index]
    extent = chart.hi - chart.lo
    rel = np.array(old.data["largest_undecided"][0]["widths"]) / extent
    # the old rule's leftovers are slivers of an aspect the cap never lets a cell reach (from a
    # box within the cap, a split along a coordinate within the cap at most doubles the aspect)
    assert rel.max() > 2 * C.CERTIFY_ASPECT * rel.min()
    assert new.status == "PASS", new.data["summary"]
    assert new.data["cells_evaluated"] < 6000 and new.data["counts"]["certified"] > 100
    assert new.data["chart_volume"] == pytest.approx(float(np.prod(start[0][2] - start[0][1])))
    worst, n = _sample_certified(ctx, record, per_cell=2)
    assert n > 100 and worst >= -ctx.tol.audit_margin


def test_split_coordinate_caps_the_aspect_and_depends_on_the_cell_only():
    sm = np.array([[10.0, 1.0, 0.5, 0.1], [10.0, 1.0, 0.5, 0.1], [np.inf, 0.0, 0.0, 0.0]])
    rel = np.array([[1e-3, 1e-3, 0.5, 0.9], [0.5, 0.5, 0.5, 0.9], [0.1, 0.2, 0.3, 0.05]])
    assert C._split_coordinate(sm, rel, None).tolist() == [0, 0, 2]  # score alone
    assert C._split_coordinate(sm, rel, 16.0).tolist() == [3, 0, 2]  # the sliver: its widest
    # per cell: the choice of a row does not depend on the other rows of the batch
    for i in range(3):
        assert (
            C._split_coordinate(sm[i : i + 1], rel[i : i + 1], 16.0)[0]
            == (C._split_coordinate(sm, rel, 16.0)[i])
        )


@pytest.mark.parametrize(
    "start",
    [
        [(6, np.zeros(4), np.ones(4))],
        [(0, np.ones(4), np.zeros(4))],
        [(0, np.zeros(3), np.ones(3))],
    ],
)
def test_certify_refuses_bad_start_boxes(start: list):
    from geocbf_spec.errors import UsageError

    ctx = VerifyContext(load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml"), 0)
    with pytest.raises(UsageError, match="certify start"):
        C.certify(ctx, 100, start=start)


def test_nan_enclosures_are_never_certified_and_warn_nothing(monkeypatch):
    """An enclosure that overflows or reaches inf - inf has NaN bounds. Every decision compares
    bounds so that NaN means "unknown": such cells are split, never certified (sound), and the
    floating-point warnings are not shown (they carry no information for the user)."""
    import warnings

    real = C.cbf_rows

    def rows(man, cs, q, xi, a0, B, t):
        g, h, phi0, phi1 = real(man, cs, q, xi, a0, B, t)
        if isinstance(phi1, np.ndarray):  # the float centres stay exact (refutation uses them)
            return g, h, phi0, phi1
        return g, h, phi0, phi1 * np.inf - phi1 * np.inf  # inf - inf: NaN bounds

    monkeypatch.setattr(C, "cbf_rows", rows)
    ctx = VerifyContext(load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml"), 0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = C.certify(ctx, 3000)
    assert res.status == "INCONCLUSIVE"
    assert res.data["counts"]["certified"] == 0 and res.data["counts"]["outside_C"] > 0


def test_cli_certify_prints_a_line_per_level_unless_quiet(tmp_path: Path):
    args = (str(SPECS / "paper_fig3_spherical_pendulum.yaml"), "--samples", "256", "--certify",
            "--cells", "300")  # fmt: skip
    r = _cli(*args)
    assert r.returncode == 3, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("verify: certify depth ")]
    assert len(lines) > 3 and "/300 cells" in lines[-1] and "Traceback" not in r.stderr
    assert "verify: certify" not in _cli(*args, "--quiet").stderr


def test_the_spec_carries_its_certify_budget_and_cells_overrides_it(tmp_path: Path):
    data = yaml.safe_load((SPECS / "paper_fig3_spherical_pendulum.yaml").read_text())
    assert data["verification"]["certify_cells"] == 1_500_000  # the budget of its PASS
    data["verification"]["certify_cells"] = 250
    spec = tmp_path / "fig3.yaml"
    spec.write_text(yaml.safe_dump(data))
    for extra, budget in (((), 250), (("--cells", "120"), 120)):
        out = tmp_path / f"r{budget}.json"
        r = _cli(str(spec), "--quiet", "--samples", "256", "--certify", *extra, "--json", str(out))
        assert r.returncode == 3, r.stderr
        bb = json.loads(out.read_text())["certificate"]["branch_and_bound"]
        assert bb["budget_cells"] == budget


@pytest.mark.parametrize("bad", [0, -3, 2.5, "many", True, 10**12])
def test_a_bad_certify_budget_in_the_spec_names_the_field(bad: Any):
    from geocbf_spec.errors import SpecError

    data = yaml.safe_load((SPECS / "paper_fig3_spherical_pendulum.yaml").read_text())
    data["verification"]["certify_cells"] = bad
    with pytest.raises(SpecError, match=r"verification\.certify_cells"):
        validate_spec_data(data)
