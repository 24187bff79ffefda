"""``geocbf verify PRODUCT --out DIR`` (issue 15 item 6 for products: plots per body).

* ``--out`` writes ``report.json``, ``verify_margins.png``, ``verify_states.png`` and an
  ``index.html`` that lists and embeds both figures, for every product example;
* the margin histogram is the report's own sample (its minimum is the report's min margin);
* every body part is drawn where it lives (positions in R3 slices, S2 points and SO3 attitudes
  on the sphere) with its own one-body constraints; separations are on no part;
* what is drawn per body is the report's counterexamples, split per body;
* hostile body, constraint and spec names (mathtext ``$``, ``{}``, markup) are drawn literally
  in every figure text and escaped on the page.
"""

from __future__ import annotations

import base64
import json
import subprocess
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from cli_inproc import run_cli
from matplotlib.text import Text

import geocbf_spec.verify.plots as vplots
from geocbf_spec.api import load_any_spec
from geocbf_spec.manifolds import entry as manifold_entry
from geocbf_spec.plots import literal
from geocbf_spec.verify.plots import (
    _counterexamples,
    _part_blocks,
    _states,
    body_parts,
    on_sphere,
    product_sample,
    save_product_verify_plots,
)
from geocbf_spec.verify.product import verify_product_spec

ROOT = Path(__file__).resolve().parents[1]
PRODUCTS = ROOT / "specs" / "products"
SMALL = dict(lipschitz_pairs=4, on_d_samples=100, closed_loops=0)


def _png_ok(path: Path) -> tuple[int, int]:
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
    assert float(np.std(img[..., :3])) > 0.01  # not blank
    return img.shape[0], img.shape[1]


def _cli(*argv: str) -> subprocess.CompletedProcess:
    """``geocbf ARGV`` (in this process: the subject is what ``--out`` writes, not a fresh
    interpreter; tests/cli_inproc.py)."""
    return run_cli(*argv)


@pytest.mark.parametrize("name", ["pendulum_mass", "se3_docking", "team_swap_8"])
def test_out_writes_the_figures_and_the_page_for_every_product(name, tmp_path):
    out = tmp_path / "run"
    res = _cli("verify", str(PRODUCTS / f"{name}.yaml"), "--samples", "1500", "--out", str(out),
               "--falsify-evaluations", "200", "--quiet")  # fmt: skip
    assert res.returncode in (0, 1, 3), res.stderr
    assert {"report.json", "verify_margins.png", "verify_states.png", "index.html"} <= {
        p.name for p in out.iterdir()
    }
    rep = json.loads((out / "report.json").read_text())
    assert rep["checks"] and rep["verdict"] in ("PASS", "FAIL", "INCONCLUSIVE")
    for png in ("verify_margins.png", "verify_states.png"):
        _png_ok(out / png)
    h, _w = _png_ok(out / "verify_states.png")
    parts = body_parts(_man(name))
    assert h > 0.8 * 100 * 5.0 * min(len(parts), vplots.MAX_PARTS_DRAWN)  # one row per part
    page = (out / "index.html").read_text()
    for png in ("verify_margins.png", "verify_states.png"):
        assert f"<li><code>{png}</code>" in page
        data = base64.b64encode((out / png).read_bytes()).decode("ascii")
        assert f"data:image/png;base64,{data}" in page
    assert page.count("<tr>") >= 1 + len(rep["checks"])  # the checks table


def _man(name: str):
    from geocbf_spec.products import build_product

    return build_product(load_any_spec(str(PRODUCTS / f"{name}.yaml")))[0].manifold


def test_parts_and_their_constraints():
    got = [(lab, manifold_entry(m).point_form, on_sphere(m)) for lab, m, _o, _p in
           body_parts(_man("se3_docking"))]  # fmt: skip
    assert got == [("position", "vector", False), ("attitude", "rotation", True)]
    parts = body_parts(_man("pendulum_mass"))
    assert [(lab, on_sphere(m)) for lab, m, _o, _p in parts] == [("bob", True), ("mass", False)]
    assert [off for _l, _m, off, _p in parts] == [0, 3]
    spec = load_any_spec(str(PRODUCTS / "se3_docking.yaml"))
    rep = verify_product_spec(spec, samples=300, falsify_evaluations=0, **SMALL)
    ctx, _s = product_sample(spec, rep)
    names = list(ctx.constraints.names)
    per = {lab: [names[int(i)] for _sh, idx in _part_blocks(ctx, path) for i in idx]
           for lab, _m, _o, path in body_parts(ctx.manifold)}  # fmt: skip
    assert per == {"position": ["keep_out", "corridor", "speed_limit"], "attitude": ["sun"]}
    # a separation (a constraint between bodies) is on no part
    spec = load_any_spec(str(PRODUCTS / "pendulum_mass.yaml"))
    rep = verify_product_spec(spec, samples=300, falsify_evaluations=0, **SMALL)
    ctx, _s = product_sample(spec, rep)
    assert all(not _part_blocks(ctx, path) for _l, _m, _o, path in body_parts(ctx.manifold))


@pytest.mark.parametrize("name", ["pendulum_mass", "se3_docking"])
def test_histogram_is_the_reports_sample(name):
    spec = load_any_spec(str(PRODUCTS / f"{name}.yaml"))
    kept: dict = {}
    rep = verify_product_spec(
        spec, samples=2000, seed=5, falsify_evaluations=0, sample_out=kept, **SMALL
    )
    _ctx, s = product_sample(spec, rep)  # drawn again from the report's seed
    _ctx, s2 = product_sample(spec, rep, kept["checked"])  # the run's own (verify --out)
    for key in ("margin", "alone", "low_q", "low_m"):
        assert np.array_equal(s[key], s2[key]), key
    f = rep["feasibility"]
    assert len(s["margin"]) == f["samples"] and s["n"] == f["drawn"]
    assert float(np.min(s["margin"])) == pytest.approx(f["min_margin"], rel=1e-12)
    assert int((s["margin"] < 0).sum()) == f["infeasible"]
    # each row's margin alone is at least the joint margin (one row is a relaxation of all)
    k = len(s["alone"])
    assert k == min(f["samples"], vplots.MAX_PLOT_STATES)
    assert (s["alone"].min(axis=1) >= s["margin"][:k] - 1e-9).all()


def test_counterexamples_are_drawn_on_each_body():
    spec = load_any_spec(str(PRODUCTS / "se3_docking.yaml"))
    rep = verify_product_spec(spec, samples=3000, falsify_evaluations=300, **SMALL)
    ces = _counterexamples(rep)
    assert rep["verdict"] == "FAIL" and ces
    ctx, s = product_sample(spec, rep)
    man = ctx.product
    P = int(np.prod(man.point_shape))

    def point(x):
        return np.asarray(man.stack(x), dtype=float).reshape(P)

    kinds = {k: q for k, q, _l in _states(ctx, rep, s, point=point, q0=ctx.q0.reshape(P))}
    assert set(kinds) >= {"counterexample", "lowest", "initial"}
    (_pos, _m, po, _p), (_att, _m2, ao, _p2) = body_parts(man)
    first = kinds["counterexample"][0]
    assert np.allclose(first, np.asarray(man.stack(ces[0]["q"]), dtype=float).reshape(P))
    parts = ces[0]["q"]  # the report's per-part entries are what each row of panels draws
    assert np.allclose(first[po : po + 3], parts["position"])
    R = first[ao : ao + 9].reshape(3, 3)
    assert np.allclose(R, parts["attitude"])
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-8)  # the attitude part is a rotation


def _team_with_hostile_names(tmp_path: Path) -> Path:
    text = (PRODUCTS / "pendulum_mass.yaml").read_text()
    body = "$\\oops{ <b>&"
    text = text.replace("name: pendulum-and-mass", "name: '$\\frac{a}{0}$ <script>x</script>'")
    text = text.replace("{name: mass, manifold: R3", f"{{name: '{body}', manifold: R3")
    text = text.replace("  mass: {kind: constant", f"  '{body}': {{kind: constant")
    text = text.replace("  mass: {q:", f"  '{body}': {{q:")
    text = text.replace("[[bob, mass]]", f"[[bob, '{body}']]")
    ball = (
        f"  - {{name: '$ball{{}}$', body: '{body}', shape: ball, center: [0, 0, -3], "
        "radius: 0.5, keep: outside, gamma: 1.0, mu: 2.0}\nclf:"
    )
    text = text.replace("name: apart", "name: '{0} $x^$ </li><b>'").replace("\nclf:", "\n" + ball)
    p = tmp_path / "hostile.yaml"
    p.write_text(text)
    return p


def test_hostile_names_render_literally_in_figures_and_page(tmp_path, monkeypatch):
    path = _team_with_hostile_names(tmp_path)
    spec = load_any_spec(str(path))
    rep = verify_product_spec(spec, samples=800, falsify_evaluations=0, **SMALL)
    seen: list[str] = []
    real = vplots.save_figure

    def record(fig, p, **kw):
        fig.canvas.draw()  # mathtext would raise on "$\oops{" here
        seen.extend(t.get_text() for t in fig.findobj(Text))
        real(fig, p, **kw)

    monkeypatch.setattr(vplots, "save_figure", record)
    got = save_product_verify_plots(spec, rep, tmp_path)
    assert len(got) == 2
    ours = [t for t in seen if any(k in t for k in ("oops", "x^", "ball{", "frac"))]
    assert ours and not [t for t in ours if Text(0, 0, t)._preprocess_math(t)[1]]  # no mathtext
    for hostile in ("$\\oops{ <b>&", "{0} $x^$ </li><b>", "$ball{}$", "$\\frac{a}{0}$"):
        shown = [t for t in seen if literal(hostile) in t]
        assert shown, hostile  # the name is in some figure text, $ escaped
        for t in shown:
            assert Text(0, 0, t)._preprocess_math(t)[1] is False  # never mathtext
    # and on the page: escaped, never markup
    out = tmp_path / "out"
    res = _cli("verify", str(path), "--samples", "800", "--out", str(out),
               "--falsify-evaluations", "0", "--quiet")  # fmt: skip
    assert res.returncode in (0, 1, 3), res.stderr
    page = (out / "index.html").read_text()
    assert "<script>" not in page and "</li><b>" not in page and "<b>&" not in page
    assert "&lt;script&gt;" in page and "{0} $x^$ &lt;/li&gt;&lt;b&gt;" in page


def test_a_product_without_constraints_writes_its_report_and_figures(tmp_path):
    """No rows: every margin is +inf. The report said ``min_margin: inf``, which no JSON
    writer takes (``--json`` and ``--out`` ended in an internal error, exit 4)."""
    text = (PRODUCTS / "pendulum_mass.yaml").read_text()
    start = text.index("constraints:")
    text = text[:start] + "constraints: []\n" + text[text.index("clf:") :]
    spec = tmp_path / "free.yaml"
    spec.write_text(text)
    out, js = tmp_path / "run", tmp_path / "r.json"
    res = _cli("verify", str(spec), "--samples", "500", "--falsify-evaluations", "0", "--out",
               str(out), "--json", str(js))  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "min margin n/a" in res.stdout
    for rep in (json.loads(js.read_text()), json.loads((out / "report.json").read_text())):
        assert rep["verdict"] == "PASS" and rep["feasibility"]["min_margin"] is None
    for png in ("verify_margins.png", "verify_states.png"):
        _png_ok(out / png)
    # the same spec again into its own folder: replaced, as a single body's verify run is
    res = _cli("verify", str(spec), "--samples", "300", "--falsify-evaluations", "0", "--out",
               str(out), "--quiet")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "report.json").read_text())["feasibility"]["drawn"] == 300
