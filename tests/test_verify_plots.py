"""Plots of ``geocbf verify --out DIR`` (issue 15 item 6, :mod:`geocbf_spec.verify.plots`).

* every manifold gets both figures (R3 slices, S2 sphere, SO3 body axes), valid PNGs;
* the histograms show the run's own sampled margins: recomputed from the report's seed, their
  minimum is the report's minimum margin;
* what is drawn on the manifold is what the report holds: every distinct counterexample, the
  lowest sampled margins, the largest undecided certify cells, the initial state;
* ``--out`` wires them into ``index.html`` (listed, embedded as data URIs) and hostile names
  (markup, mathtext) neither crash a figure nor reach the page unescaped.
"""

from __future__ import annotations

import base64
import re
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.cli import main
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.campaign import load_campaign
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.plots import (
    LOWEST_SHOWN,
    _counterexamples,
    _sample,
    _states,
    save_verify_plots,
)

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(probes=32, lipschitz_pairs=4, margin_pairs=50, on_d_samples=100, closed_loops=0)
SPECS = {
    "R3": "specs/paper_fig2_point_mass.yaml",
    "S2": "specs/paper_fig3_spherical_pendulum.yaml",
    "SO3": "specs/spacecraft_sun_avoidance.yaml",
}


def _png_ok(path: Path) -> tuple[int, int]:
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
    assert float(np.std(img[..., :3])) > 0.01  # not blank
    return img.shape[0], img.shape[1]


@pytest.mark.parametrize("name", SPECS)
def test_both_figures_on_every_manifold(name, tmp_path):
    spec = gc.load_spec(str(ROOT / SPECS[name]))
    rep = verify_spec(spec, samples=3000, seed=4, falsify_evaluations=2000, **SMALL)
    got = save_verify_plots(spec, rep.data, tmp_path)
    assert [p.name for p, _c in got] == ["verify_margins.png", "verify_states.png"]
    for p, caption in got:
        assert p.parent == tmp_path and caption
        _png_ok(p)
    panels = 3 + bool(rep.data["lipschitz"].get("per_rho"))  # + the Lipschitz ratios by rho
    assert panels == 4
    assert _png_ok(tmp_path / "verify_margins.png")[0] > 0.9 * 100 * 3.5 * panels  # dpi 100
    h, w = _png_ok(tmp_path / "verify_states.png")
    if name == "R3":
        assert w > 2 * h  # three planar slices side by side


@pytest.mark.parametrize("name", ["R3", "S2"])
def test_histogram_margins_are_the_runs_sampled_margins(name):
    spec = gc.load_spec(str(ROOT / SPECS[name]))
    rep = verify_spec(spec, samples=4000, seed=9, falsify_evaluations=0, **SMALL)
    ctx = VerifyContext(spec, 9)
    s = _sample(ctx, rep.data["domain"]["drawn"])
    assert s["n_in_c"] == rep.data["feasibility"]["samples"]
    assert float(s["margin"].min()) == pytest.approx(rep.data["feasibility"]["min_margin"], 1e-12)
    assert len(s["low_q"]) == LOWEST_SHOWN and (np.diff(s["low_m"]) >= 0).all()
    # each row's margin alone is at least the joint margin (one row is a relaxation of all)
    assert (s["alone"].min(axis=1) >= s["margin"] - 1e-9).all()


def test_counterexamples_and_certify_cells_are_drawn():
    _camp, spec, source = load_campaign(ROOT / "verify" / "fault_thin_pocket_keepout.yaml")
    rep = verify_spec(spec, source=source, samples=3000, **SMALL)
    data = rep.data
    assert data["verdict"] == "fail"
    ces = _counterexamples(data)
    allc = [
        *data["feasibility"]["counterexamples"],
        *data["feasibility"]["falsification"]["counterexamples"],
        *data["singular_set"]["counterexamples"],
    ]
    distinct = {(repr(c["q"]), repr(c["v"]), repr(c["t"])) for c in allc}
    assert len(ces) == len(distinct) >= 1
    assert [c["margin"] for c in ces] == sorted(c["margin"] for c in ces)
    ctx = VerifyContext(spec, data["settings"]["seed"])
    kinds = {k: q for k, q, _l in _states(ctx, data, _sample(ctx, 3000))}
    assert set(kinds) >= {"counterexample", "lowest", "initial"}
    assert np.allclose(kinds["counterexample"][0], ces[0]["q"])
    # certify cells: the largest undecided ones of a short --certify run
    spec3 = gc.load_spec(str(ROOT / SPECS["S2"]))
    rep3 = verify_spec(spec3, samples=2000, falsify_evaluations=0, certify=3000, **SMALL)
    cells = rep3.data["certificate"]["branch_and_bound"]["largest_undecided"]
    ctx3 = VerifyContext(spec3, rep3.data["settings"]["seed"])
    kinds3 = {k: q for k, q, _l in _states(ctx3, rep3.data, _sample(ctx3, 2000))}
    assert np.allclose(kinds3["undecided"], [c["q"] for c in cells])


def test_out_writes_lists_and_embeds_them_with_hostile_names(tmp_path, capsys):
    text = (ROOT / SPECS["R3"]).read_text()
    hostile = "$\\frac{a}{0}$ <script>alert(1)</script>"
    text = text.replace("name: paper-fig2-point-mass", f"name: '{hostile}'", 1)
    text = re.sub(r"name: inner_sphere", "name: '$x^$ </li><b>'", text, count=1)
    assert hostile in text and "$x^$" in text
    spec = tmp_path / "hostile.yaml"
    spec.write_text(text)
    out = tmp_path / "out"
    code = main(
        ["verify", str(spec), "--samples", "2000", "--out", str(out), "--quiet",
         "--falsify-evaluations", "0"]
    )  # fmt: skip
    capsys.readouterr()
    assert code in (0, 3)
    for name in ("verify_margins.png", "verify_states.png"):
        _png_ok(out / name)
    page = (out / "index.html").read_text()
    assert "<script>" not in page and "</li><b>" not in page
    assert "<li><code>verify_margins.png</code>" in page
    assert "<li><code>verify_states.png</code>" in page
    for name in ("verify_margins.png", "verify_states.png"):
        data = base64.b64encode((out / name).read_bytes()).decode("ascii")
        assert f"data:image/png;base64,{data}" in page
