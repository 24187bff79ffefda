"""Certify cells drawn as boxes in ``verify_states.png`` (:mod:`geocbf_spec.verify.plots`).

The geometry is tested, not the pixels:

* :func:`cell_box` finds a cell's chart box from what the report keeps (chart name, centre on
  the manifold, widths), on every chart of the cover (the six S2 faces, the R3 box);
* :func:`cell_edges` maps the box's position part onto the manifold, and the drawn outline
  contains the cell's centre (a winding number on the sphere, the projected rectangle in each
  R3 slice) and excludes points outside the cell;
* on a real short ``--certify`` run every listed undecided cell is drawn, at most
  :data:`MAX_CELLS_DRAWN`, and the legend says how many of all.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_inproc import run_cli

import geocbf_spec as gc
from geocbf_spec.verify import verify_spec
from geocbf_spec.verify.certify import charts_for
from geocbf_spec.verify.context import VerifyContext
from geocbf_spec.verify.plots import (
    MAX_CELLS_DRAWN,
    _cell_patches,
    cell_box,
    cell_edges,
    position_coordinates,
)

ROOT = Path(__file__).resolve().parents[1]
SPECS = {
    "R3": "specs/paper_fig2_point_mass.yaml",
    "S2": "specs/paper_fig3_spherical_pendulum.yaml",
}
SMALL = dict(probes=32, lipschitz_pairs=4, margin_pairs=50, on_d_samples=100, closed_loops=0)


def _charts(name: str) -> tuple[VerifyContext, list]:
    ctx = VerifyContext(gc.load_spec(str(ROOT / SPECS[name])), 0)
    charts = charts_for(ctx)
    assert not isinstance(charts, str), charts
    return ctx, charts


def _random_cell(chart, rng) -> tuple[np.ndarray, np.ndarray]:
    """A random sub-box of the chart (each side 1-30 % of the chart's extent)."""
    ext = chart.hi - chart.lo
    w = ext * rng.uniform(0.01, 0.3, ext.shape)
    lo = chart.lo + (ext - w) * rng.random(ext.shape)
    return lo, lo + w


def _report_cell(chart, lo, hi) -> dict:
    """What the report keeps of a cell (``certify._largest``): no chart coordinates."""
    q, v = chart.state(0.5 * (lo + hi)[None])
    return {"chart": chart.name, "q": np.asarray(q)[0].tolist(),
            "v": np.asarray(v)[0].tolist(), "widths": (hi - lo).tolist()}  # fmt: skip


def _winding(loop: np.ndarray, centre: np.ndarray) -> float:
    """Winding number of a closed loop on the unit sphere around ``centre`` (gnomonic view from
    ``centre``: the loop must lie in its open hemisphere)."""
    c = centre / np.linalg.norm(centre)
    assert (loop @ c > 0).all()
    e1 = np.cross(c, [1.0, 0.0, 0.0] if abs(c[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(c, e1)
    g = loop / (loop @ c)[:, None]
    ang = np.unwrap(np.arctan2(g @ e2, g @ e1))
    return float((ang[-1] - ang[0]) / (2 * np.pi))


def test_position_coordinates_come_from_the_chart_map():
    _ctx, charts = _charts("S2")
    assert {tuple(position_coordinates(c)) for c in charts} == {(0, 1)}  # (a, b); w is velocity
    _ctx, (box,) = _charts("R3")
    assert position_coordinates(box) == [0, 1, 2]


@pytest.mark.parametrize("name", SPECS)
def test_cell_box_recovers_the_chart_box_from_the_report(name):
    _ctx, charts = _charts(name)
    rng = np.random.default_rng(3)
    for chart in charts:
        P = position_coordinates(chart)
        for _ in range(5):
            lo, hi = _random_cell(chart, rng)
            got = cell_box(chart, _report_cell(chart, lo, hi))
            assert got is not None
            assert np.allclose(got[0][P], lo[P], atol=1e-8)
            assert np.allclose(got[1][P], hi[P], atol=1e-8)
            assert np.allclose(got[1] - got[0], hi - lo)
    # a centre no chart point reaches (off the sphere, or outside the box) is not drawn
    chart = charts[0]
    far = {"chart": chart.name, "q": [50.0, 50.0, 50.0], "widths": (chart.hi - chart.lo).tolist()}
    assert cell_box(chart, far) is None
    # a recorded chart corner is used as it is
    lo, hi = _random_cell(chart, rng)
    got = cell_box(chart, {**_report_cell(chart, lo, hi), "lo": lo.tolist()})
    assert np.array_equal(got[0], lo) and np.allclose(got[1], hi)


def test_sphere_outline_is_a_closed_quadrilateral_around_the_centre():
    _ctx, charts = _charts("S2")
    rng = np.random.default_rng(7)
    for chart in charts:
        for _ in range(5):
            lo, hi = _random_cell(chart, rng)
            edges = cell_edges(chart, lo, hi)
            assert len(edges) == 4
            for e in edges:  # on the unit sphere, and each edge starts where the last ended
                assert np.allclose(np.linalg.norm(e, axis=1), 1.0)
            for e0, e1 in zip(edges, edges[1:] + edges[:1], strict=True):
                assert np.allclose(e0[-1], e1[0])
            loop = np.concatenate(edges)
            q = np.asarray(chart.state(0.5 * (lo + hi)[None])[0])[0]
            assert abs(abs(_winding(loop, q)) - 1.0) < 1e-6  # the centre is inside
            # a point of the same face outside the cell is not: move past the cell's edge
            x = 0.5 * (lo + hi)
            x[0] = hi[0] + 0.5 * (hi[0] - lo[0])
            if x[0] <= chart.hi[0]:
                out = np.asarray(chart.state(x[None])[0])[0]
                assert abs(_winding(loop, out)) < 1e-6


def test_box_edges_project_to_the_cell_rectangle_in_every_slice():
    _ctx, (chart,) = _charts("R3")
    rng = np.random.default_rng(11)
    for _ in range(10):
        lo, hi = _random_cell(chart, rng)
        edges = cell_edges(chart, lo, hi)
        assert len(edges) == 12
        pts = np.concatenate(edges)
        c = 0.5 * (lo + hi)[:3]
        for dims in ((0, 1), (0, 2), (1, 2)):
            p = pts[:, dims]
            assert np.allclose(p.min(axis=0), lo[list(dims)])
            assert np.allclose(p.max(axis=0), hi[list(dims)])
            assert ((p.min(axis=0) < c[list(dims)]) & (c[list(dims)] < p.max(axis=0))).all()
            # every edge point is on the rectangle's boundary (the box's outline, not inside)
            on = np.isclose(p, lo[list(dims)]) | np.isclose(p, hi[list(dims)])
            assert on.any(axis=1).all()


@pytest.mark.parametrize("name", SPECS)
def test_largest_undecided_cells_of_a_run_are_drawn_as_boxes(name):
    spec = gc.load_spec(str(ROOT / SPECS[name]))
    rep = verify_spec(spec, samples=1000, falsify_evaluations=0, certify=2000, **SMALL)
    bb = rep.data["certificate"]["branch_and_bound"]
    assert bb["status"] == "INCONCLUSIVE"
    cells = bb["largest_undecided"]
    ctx = VerifyContext(spec, rep.data["settings"]["seed"])
    charts = {c.name: c for c in charts_for(ctx)}
    for cell in cells:
        chart = charts[cell["chart"]]
        box = cell_box(chart, cell)
        assert box is not None
        q = np.asarray(chart.state(0.5 * (box[0] + box[1])[None])[0])[0]
        assert np.allclose(q, cell["q"], atol=1e-8)
    patches, label = _cell_patches(ctx, rep.data)
    assert 1 <= len(patches) <= min(MAX_CELLS_DRAWN, len(cells))
    total = bb["counts"]["undecided"]
    assert f"the {min(MAX_CELLS_DRAWN, len(cells))} largest of {total}" in label
    for edges in patches:  # each drawn outline contains one of the listed centres
        pts = np.concatenate(edges)
        inside = []
        for cell in cells:
            c = np.asarray(cell["q"])
            if name == "S2":
                inside.append(abs(abs(_winding(pts, c)) - 1.0) < 1e-6)
            else:
                inside.append(bool(((pts.min(0) <= c) & (c <= pts.max(0))).all()))
        assert any(inside)
    # nothing to draw without a certificate
    assert _cell_patches(ctx, {"certificate": {}}) == ([], "")


def test_certify_out_links_the_refinement_plot_and_the_boxes(tmp_path):
    import json

    out = tmp_path / "run"  # what --out writes is checked: in this process (tests/cli_inproc.py)
    r = run_cli("verify", SPECS["R3"], "--quiet", "--samples", "500", "--falsify-evaluations",
                "0", "--certify", "--cells", "2000", "--out", str(out))  # fmt: skip
    assert r.returncode == 3, r.stderr
    rep = json.loads((out / "report.json").read_text())
    levels = rep["certificate"]["branch_and_bound"]["levels"]
    assert len(levels) >= 2 and [lv["depth"] for lv in levels] == list(range(len(levels)))
    cert = [lv["certified_fraction"] for lv in levels]
    assert cert == sorted(cert)  # certified volume only grows with depth
    page = (out / "index.html").read_text()
    for png in ("certify_levels.png", "verify_margins.png", "verify_states.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"<li><code>{png}</code>" in page


def test_a_certify_without_levels_lists_no_refinement_plot(tmp_path):
    """SO3 is not certifiable here: the block has no levels and no certify_levels.png is written;
    the page listed it anyway and said "could not be read: No such file or directory"."""
    out = tmp_path / "run"
    r = run_cli("verify", "specs/spacecraft_sun_avoidance.yaml", "--quiet", "--samples", "300",
                "--falsify-evaluations", "0", "--certify", "--cells", "100", "--out",
                str(out))  # fmt: skip
    assert r.returncode == 3, r.stderr
    page = (out / "index.html").read_text()
    assert not (out / "certify_levels.png").exists()
    assert "certify_levels.png" not in page and "could not be read" not in page
    assert "<li><code>verify_states.png</code>" in page
