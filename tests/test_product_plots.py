"""The product-system figures (issue 14 item 4): geocbf_spec.plots_product and the CLI's
product simulate path writing them."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from cli_inproc import run_cli

from geocbf_spec.lie import exp_so3
from geocbf_spec.manifolds import R3, SO3
from geocbf_spec.manifolds.product import SE3, ProductManifold
from geocbf_spec.plots import literal
from geocbf_spec.plots_product import (
    FRAMES_PER_RUN,
    plot_product_motion_3d,
    plot_product_timeseries,
)
from geocbf_spec.products import constraint_set
from geocbf_spec.shapes.product import Separation
from geocbf_spec.simulate import SimResult

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs" / "products"

HOSTILE_BODY = "$\\oops{ <b>&"  # unbalanced mathtext: drawn as mathtext, it would not render
HOSTILE_SEP = "keep $apart^{"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return struct.unpack(">II", data[16:24])


def _team() -> tuple[ProductManifold, object]:
    man = ProductManifold(
        [
            (HOSTILE_BODY, R3(1.0)),
            ("sat", SE3(2.0, [1.0, 1.0, 1.0])),
            ("wheel", SO3([1.0, 2.0, 3.0])),
        ]
    )
    sep = Separation(man, [[HOSTILE_BODY, "sat"]], 0.5)
    cs = constraint_set([([HOSTILE_SEP], sep, 1.0, 1.0)])
    return man, cs


def _run(man: ProductManifold, n: int = 61) -> SimResult:
    t = np.linspace(0.0, 6.0, n)
    a = np.stack([2.0 - t / 3, np.zeros(n), np.zeros(n)], axis=1)  # along x towards the origin
    p = np.stack([np.cos(t), np.sin(t), 0.1 * t], axis=1)  # a helix
    R = exp_so3(np.stack([np.zeros(n), np.zeros(n), 0.5 * t], axis=1))
    W = exp_so3(np.stack([0.2 * t, np.zeros(n), np.zeros(n)], axis=1))
    q = np.concatenate([a, p, R.reshape(n, 9), W.reshape(n, 9)], axis=1)
    q_ref = np.tile(q[-1], (n, 1))
    dist = np.linalg.norm(a - p, axis=1)
    g = (0.5 * (dist**2 - 0.25))[:, None]
    m = man.input_dim
    u = np.sin(t)[:, None] * np.ones((n, m))
    return SimResult(
        controller="clf_cbf_qp",
        t=t,
        q=q,
        v=np.zeros((n, m)),
        u=u,
        V=np.exp(-t),
        g=g,
        h=g.copy(),
        status=np.array(["optimal"] * n),
        delta=np.zeros(n),
        tracking_error=np.asarray(man.distance(q, q_ref), dtype=float),
        manifold_error=np.zeros(n),
        solve_time=np.zeros(n),
        q_ref=q_ref,
        constraint_names=(HOSTILE_SEP,),
    )


def _legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    return [] if leg is None else [tx.get_text() for tx in leg.get_texts()]


def test_timeseries_has_its_panels_units_and_draws_hostile_names_literally(tmp_path):
    man, cs = _team()
    r = _run(man)
    bounds = (-0.8 * np.ones(man.input_dim), 0.8 * np.ones(man.input_dim))
    path = tmp_path / "timeseries.png"
    fig = plot_product_timeseries([r], path, man, cs, bounds, spec_name="$team")
    w, h = _png_size(path)
    assert 600 < w < 3000 and 600 < h < 4000
    assert path.stat().st_size > 20_000
    axes = fig.get_axes()
    # tracking error, separation, min g, then the input groups: the R3 body, the SE3 body's
    # force and torque, the SO3 body
    assert len(axes) == 3 + 4
    ax_e, ax_d, ax_g, *ax_u = axes
    assert ax_e.get_yscale() == "log"
    assert ax_e.get_ylim()[0] > 0  # the log axis starts at the data
    assert ax_d.get_ylabel() == "min pairwise distance [m]"
    assert "g_i" in ax_g.get_ylabel()
    assert [ax.get_ylabel() for ax in ax_u] == ["u [N]", "u [N]", "u [N m]", "u [N m]"]
    assert ax_u[1].get_title() == "sat.position: inputs [N]"
    assert ax_u[2].get_title() == "sat.attitude: inputs [N m]"
    # each body's tracking error, the hostile name as written ($ escaped: no mathtext)
    assert _legend_texts(ax_e) == [literal(HOSTILE_BODY), "sat", "wheel"]
    assert literal(HOSTILE_BODY) == HOSTILE_BODY.replace("$", r"\$")
    assert _legend_texts(ax_d) == [literal(HOSTILE_SEP)]  # the spec's constraint name
    # the separation distance is drawn, and the minimum pairwise distance is the data's
    dist_line = ax_d.get_lines()[0]
    expected = np.linalg.norm(r.q[:, 0:3] - r.q[:, 3:6], axis=1)
    np.testing.assert_allclose(dist_line.get_ydata(), expected)
    assert any(np.allclose(ln.get_ydata(), 0.5) for ln in ax_d.get_lines()[1:])
    # bounds drawn on an input panel
    assert any(np.allclose(ln.get_ydata(), -0.8) for ln in ax_u[0].get_lines())
    assert fig._suptitle.get_text().startswith(r"\$team: ")


def test_timeseries_per_body_error_is_each_bodys_distance(tmp_path):
    man, cs = _team()
    r = _run(man)
    fig = plot_product_timeseries([r], tmp_path / "ts.png", man, cs)
    lines = fig.get_axes()[0].get_lines()
    for j, line in enumerate(lines):
        bm = man.body_manifolds[j]
        q = man.point_part(r.q, j)
        qd = man.point_part(r.q_ref, j)
        want = np.asarray(bm.distance(q, qd), dtype=float)
        got = np.asarray(line.get_ydata(), dtype=float)
        pos = want > 0
        np.testing.assert_allclose(got[pos], want[pos])
        assert np.isnan(got[~pos]).all()  # zeros are left out of the log axis, not clamped


def test_motion3d_draws_positioned_bodies_equal_aspect_and_se3_frames(tmp_path):
    man, _cs = _team()
    r = _run(man)
    path = tmp_path / "motion3d.png"
    fig = plot_product_motion_3d([r], path, man, spec_name="x")
    w, h = _png_size(path)
    assert 400 < w < 3000 and 400 < h < 3000
    (ax,) = fig.get_axes()
    assert ax.name == "3d"
    labels = _legend_texts(ax)
    # the SO3 body has no position: not drawn; the others by name, then the frame key
    assert labels[:2] == [literal(HOSTILE_BODY), "sat"]
    assert "wheel" not in labels
    assert {"frame: body x", "frame: body y", "frame: body z", "start", "end"} <= set(labels)
    spans = [np.ptp(lim) for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    np.testing.assert_allclose(spans, spans[0])  # equal aspect
    # the legend sits outside the axes
    assert ax.get_legend().get_bbox_to_anchor().x0 > ax.bbox.x1 - 1
    # frames: three short segments each, along the helix of the SE3 body, starting on its path
    segs = [ln for ln in ax.get_lines() if len(ln.get_data_3d()[0]) == 2]
    assert len(segs) % 3 == 0 and 3 * 4 <= len(segs) <= 3 * (FRAMES_PER_RUN + 1)
    helix = r.q[:, 3:6]
    for ln in segs:
        start = np.array([c[0] for c in ln.get_data_3d()])
        assert np.min(np.linalg.norm(helix - start, axis=1)) < 1e-9
    # the first frame is R(0) = I: its x axis points along world x
    x0 = np.array([c for c in segs[0].get_data_3d()])
    d = x0[:, 1] - x0[:, 0]
    np.testing.assert_allclose(d / np.linalg.norm(d), [1.0, 0.0, 0.0], atol=1e-12)


def test_cli_simulate_of_an_se3_spec_writes_both_pngs(tmp_path):
    out_dir = tmp_path / "run"
    # what the command writes is checked, not a fresh process: in this one (tests/cli_inproc.py)
    out = run_cli("simulate", str(SPECS / "se3_docking.yaml"), "--out", str(out_dir),
                  "--t-final", "0.5", "--quiet")  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "skipped" not in out.stdout
    for png in ("timeseries.png", "motion3d.png"):
        w, h = _png_size(out_dir / png)
        assert w > 400 and h > 400
    import json

    assert json.loads((out_dir / "summary.json").read_text())["plots"] == [
        "timeseries.png",
        "motion3d.png",
    ]


def test_overlaid_runs_key_bodies_by_colour_and_controllers_by_style(tmp_path):
    man, cs = _team()
    a = _run(man)
    b = _run(man)
    b.controller = "geometric_pd"
    fig = plot_product_timeseries([a, b], tmp_path / "ts.png", man, cs)
    # one entry per body and one per controller, not one per (body, controller)
    assert _legend_texts(fig.get_axes()[0]) == [
        literal(HOSTILE_BODY),
        "sat",
        "wheel",
        "clf_cbf_qp",
        "geometric_pd",
    ]
    fig3 = plot_product_motion_3d([a, b], tmp_path / "m.png", man)
    labels = _legend_texts(fig3.get_axes()[0])
    assert labels.count("sat") == 1 and {"clf_cbf_qp", "geometric_pd"} <= set(labels)


def _obstacles(man: ProductManifold) -> object:
    from geocbf_spec.reference import ReferenceTrajectory
    from geocbf_spec.shapes import Ball
    from geocbf_spec.shapes.euclid import Cylinder, HalfSpace
    from geocbf_spec.shapes.pointing import Pointing
    from geocbf_spec.shapes.product import OnBody

    a, sat = man.body_manifolds[0], man.body_manifolds[1]
    assert isinstance(sat, SE3)

    def drift(t):  # a keep-out ball moving along +y
        t = np.asarray(t, dtype=float)
        p = np.stack([np.full_like(t, 1.0), 0.5 * t, np.zeros_like(t)], axis=-1)
        return p, np.broadcast_to([0.0, 0.5, 0.0], p.shape), np.zeros_like(p)

    moving = ReferenceTrajectory("drift", drift, True, None)
    return constraint_set(
        [
            (["$rock{"], OnBody(man, 0, Ball(a, [[0.5, 1.0, 0.0]], [0.045], [-1.0])), 1.0, 1.0),
            (["wall"], OnBody(man, 0, HalfSpace([[1.0, 0.0, 0.0]], [3.0])), 1.0, 1.0),
            (
                ["tube"],
                OnBody(
                    man,
                    1,
                    OnBody(sat, "position", Cylinder([[0, 0, 0]], [[0, 0, 1.0]], [2.0], [1.0])),
                ),
                1.0,
                1.0,
            ),
            (
                ["sun"],
                OnBody(
                    man,
                    1,
                    OnBody(sat, "attitude", Pointing([[0, 0, 1.0]], [[0, 1.0, 0]], [0.5], [-1.0])),
                ),
                1.0,
                1.0,
            ),
            (
                ["drifter"],
                OnBody(man, 0, Ball(a, [[1.0, 0.0, 0.0]], [0.02], [-1.0], [moving])),
                1.0,
                1.0,
            ),
            ([HOSTILE_SEP], Separation(man, [[HOSTILE_BODY, "sat"]], 0.5), 1.0, 1.0),
        ]
    )


def test_motion3d_draws_one_body_obstacles_on_the_bodys_position(tmp_path):
    from matplotlib.collections import PolyCollection

    man, _cs = _team()
    cs = _obstacles(man)
    r = _run(man)
    fig = plot_product_motion_3d([r], tmp_path / "m.png", man, constraints=cs, spec_name="x")
    (ax,) = fig.get_axes()
    labels = _legend_texts(ax)
    # R3 body and SE3 position constraints are drawn (the names literally); the attitude's
    # pointing and the separation are not (they have no picture in world positions)
    assert f"{literal('$rock{')} (keep outside)" in labels
    assert "wall (keep inside): plane" in labels
    assert "tube (keep inside)" in labels
    assert not [x for x in labels if x.startswith(("sun", literal(HOSTILE_SEP)))]
    # the moving ball at several times of the run, fading in with time
    moving = [x for x in labels if x.startswith("drifter")]
    assert len(moving) == 4 and moving[-1].endswith("t = 6 s"), moving
    # the keep-out ball's surface sits on its centre, in the scene's coordinates
    surfaces = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert surfaces
    spans = [np.ptp(lim) for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    np.testing.assert_allclose(spans, spans[0])  # equal aspect still
    lo = np.array([ax.get_xlim()[0], ax.get_ylim()[0], ax.get_zlim()[0]])
    hi = np.array([ax.get_xlim()[1], ax.get_ylim()[1], ax.get_zlim()[1]])
    for p in ([0.5, 1.0, 0.0], r.q[0, :3], r.q[-1, 3:6]):  # the rock and the paths are in view
        assert np.all(lo < p) and np.all(p < hi)


def test_motion3d_without_constraints_is_unchanged(tmp_path):
    man, _cs = _team()
    r = _run(man)
    a = plot_product_motion_3d([r], tmp_path / "a.png", man)
    b = plot_product_motion_3d([r], tmp_path / "b.png", man, constraints=None)
    assert _legend_texts(a.get_axes()[0]) == _legend_texts(b.get_axes()[0])
    assert a.get_axes()[0].get_xlim() == b.get_axes()[0].get_xlim()
