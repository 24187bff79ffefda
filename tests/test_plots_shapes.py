"""Plots generic over constraint shapes (issue 13 item 4, issue 16's plot points on shapes).

The motion figure draws every constraint from its shape's pictures (by ``Picture.kind``, never
by the shape's name), clips planes to the scene box, draws moving shapes at several times with
the time in the legend, shows xy/xz projections on R3 and the body-axis trace with the forbidden
cap on SO3, puts every legend outside its axes, and plots each constraint's distance in natural
units (``Shape.natural_distance``) against time.
"""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import numpy as np
import pytest
from test_strategies_shapes import mixed_harness

import geocbf_spec as gc
from geocbf_spec import plots
from geocbf_spec.manifolds import R3, S2, SO3
from geocbf_spec.shapes import shape_names
from geocbf_spec.shapes.ball import Ball
from geocbf_spec.shapes.euclid import Cylinder, Ellipsoid, HalfSpace
from geocbf_spec.shapes.pointing import Pointing
from geocbf_spec.shapes.speed import Speed


def _figure(which: str, monkeypatch, tmp_path: Path, kinds=("clf_cbf_qp",), t_final=2.0):
    """Simulate the mixed set and draw its motion figure; returns the (drawn) figure."""
    from geocbf_spec.testing import rebuild

    H = mixed_harness(which)
    runs = [gc.simulate(rebuild(H.ctrl, kind=k), t_final=t_final, dt=5e-3) for k in kinds]
    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig))
    plots.plot_motion_3d(runs, tmp_path / "m.png", H.spec, constraints=H.ctrl.constraints)
    (fig,) = figs
    fig.canvas.draw()
    return fig, H


def _legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def _legends_outside(fig) -> None:
    r = fig.canvas.get_renderer()
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is None:
            continue
        lb, ab = leg.get_window_extent(r), ax.get_window_extent(r)
        assert lb.x0 >= ab.x1 - 1.0, (ax.get_title(), lb, ab)  # right of the axes


def test_r3_figure_draws_every_shape_with_projections_and_distances(monkeypatch, tmp_path):
    fig, _H = _figure("R3", monkeypatch, tmp_path, t_final=3.0)
    ax3d = [a for a in fig.axes if a.name == "3d"]
    assert len(ax3d) == 1
    titles = [a.get_title() for a in fig.axes]
    assert any("xy projection" in t for t in titles) and any("xz projection" in t for t in titles)
    texts = _legend_texts(ax3d[0])
    for want in ("floor (keep inside): plane", "ceiling (keep inside): plane",
                 "tank (keep inside)", "pillar (keep outside)", "post (keep outside)"):  # fmt: skip
        assert want in texts, texts
    moving = [t for t in texts if t.startswith("intruder (keep outside), t = ")]
    assert len(moving) == plots.MOTION_TIMES  # the moving ball at several times
    assert not any(t.startswith("post (keep outside), t =") for t in texts)  # fixed: once
    # planes are polygons clipped to the scene box (equal aspect: the box is a cube)
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    polys = [c for c in ax3d[0].collections if isinstance(c, Poly3DCollection)]
    assert polys
    lo = np.array([ax3d[0].get_xlim()[0], ax3d[0].get_ylim()[0], ax3d[0].get_zlim()[0]])
    hi = np.array([ax3d[0].get_xlim()[1], ax3d[0].get_ylim()[1], ax3d[0].get_zlim()[1]])
    assert np.allclose(hi - lo, (hi - lo)[0])
    # the distance panels: metres for the configuration shapes, m/s for the speed limit
    ylabels = {a.get_ylabel() for a in fig.axes}
    assert {"distance [m]", "distance [m/s]"} <= ylabels
    dist = next(a for a in fig.axes if a.get_ylabel() == "distance [m]")
    names = " ".join(_legend_texts(dist))
    for n in ("floor", "tank", "pillar", "intruder", "ceiling", "post"):
        assert n in names
    _legends_outside(fig)


def test_so3_figure_shades_the_forbidden_cap_and_draws_the_body_axis(monkeypatch, tmp_path):
    fig, _H = _figure("SO3", monkeypatch, tmp_path)
    ax3d = next(a for a in fig.axes if a.name == "3d")
    texts = _legend_texts(ax3d)
    assert "sun (keep outside): forbidden" in texts
    assert "clf_cbf_qp: body axis of sun" in texts
    assert any(t.startswith("antenna (keep inside), t = ") for t in texts)  # a moving direction
    assert any("attitude (keep inside): cones about its axes" in t for t in texts)
    assert {"distance [deg]", "distance [rad/s]"} <= {a.get_ylabel() for a in fig.axes}
    _legends_outside(fig)


def test_s2_figure_writes_a_png(tmp_path):
    from geocbf_spec.testing import rebuild

    H = mixed_harness("S2")
    r = gc.simulate(rebuild(H.ctrl), t_final=1.0, dt=5e-3)
    out = tmp_path / "m.png"
    plots.plot_motion_3d([r], out, H.spec, constraints=H.ctrl.constraints)
    assert out.stat().st_size > 20_000


def test_plots_never_branch_on_a_shape_name():
    """Pictures are drawn by kind: no registered shape name is a string literal in plots.py."""
    tree = ast.parse(inspect.getsource(plots))
    literals = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)}
    assert not literals & set(shape_names()), literals & set(shape_names())


def test_scene_clips_a_plane_to_the_box():
    scene = plots.Scene(np.array([[-1.0, -1, -1], [1, 1, 1]]))
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    poly = scene.plane_polygon(0.5 * n, n)
    assert len(poly) >= 3
    assert np.allclose(poly @ n, 0.5)  # on the plane
    assert np.all(poly >= scene.lo - 1e-9) and np.all(poly <= scene.hi + 1e-9)
    assert len(scene.plane_polygon(np.array([0, 0, 50.0]), np.array([0, 0, 1.0]))) == 0


# ------------------------------------------------------------------------------ natural distance
def test_natural_distance_in_natural_units():
    rng = np.random.default_rng(3)
    r3 = R3(1.0, (0.0, 0.0, 0.0))
    q = rng.normal(size=(50, 3)) * 2.0
    c = np.array([0.5, -0.2, 0.1])
    d, unit = Ball(r3, [c], [0.5 * 0.8**2], [-1.0]).natural_distance(r3, 0.0, q)
    assert unit == "m" and np.allclose(d[:, 0], np.linalg.norm(q - c, axis=1) - 0.8)
    d, unit = HalfSpace([[0, 0, 2.0]], [3.0]).natural_distance(r3, 0.0, q)
    assert unit == "m" and np.allclose(d[:, 0], 1.5 - q[:, 2])  # 2 z <= 3: z <= 1.5
    d, unit = Ellipsoid([c], [[0.8, 0.8, 0.8]], [np.eye(3)], [1.0]).natural_distance(r3, 0.0, q)
    assert unit == "m" and np.allclose(d[:, 0], 0.8 - np.linalg.norm(q - c, axis=1))
    d, unit = Cylinder([c], [[0, 0, 3.0]], [0.4], [-1.0]).natural_distance(r3, 0.0, q)
    assert np.allclose(d[:, 0], np.linalg.norm((q - c)[:, :2], axis=1) - 0.4)
    v = rng.normal(size=(50, 3))
    d, unit = Speed([2.0]).natural_distance(r3, 0.0, q, v)
    assert unit == "m/s" and np.allclose(d[:, 0], 2.0 - np.linalg.norm(v, axis=1))
    s2 = S2(1.0, 1.0, 9.81)
    p = rng.normal(size=(50, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    d, unit = Ball(s2, [[0, 0, 1.0]], [1 - np.cos(0.5)], [1.0]).natural_distance(s2, 0.0, p)
    assert unit == "deg"
    assert np.allclose(d[:, 0], np.degrees(0.5 - np.arccos(np.clip(p[:, 2], -1, 1))))
    so3 = SO3(np.eye(3))
    R = so3.point_from_cube(rng.random((50, 3)))
    sun = np.array([1.0, 0.0, 0.0])
    d, unit = Pointing([[0, 0, 1.0]], [sun], [np.radians(40.0)], [-1.0]).natural_distance(
        so3, 0.0, R
    )
    ang = np.degrees(np.arccos(np.clip(R[:, :, 2] @ sun, -1, 1)))  # body z-axis to the Sun
    assert unit == "deg" and np.allclose(d[:, 0], ang - 40.0)


def test_natural_distance_default_is_g():
    """A shape that does not implement it gets ``g`` (unit ""), for both relative degrees."""
    from geocbf_spec.shapes.base import Shape

    r3 = R3(1.0, (0.0, 0.0, 0.0))
    q = np.array([[0.3, 0.0, 0.0]])
    ball = Ball(r3, [[0, 0, 0.0]], [0.5], [1.0])
    vals, unit = Shape.natural_distance(ball, r3, 0.0, q)
    assert unit == "" and np.allclose(vals, ball.values(r3, 0.0, q))
    sp = Speed([2.0])
    vals, unit = Shape.natural_distance(sp, r3, 0.0, q, np.array([[1.0, 0.0, 0.0]]))
    assert unit == "" and np.allclose(vals, 3.0)  # vmax^2 - |v|^2


@pytest.mark.parametrize("which", ["R3", "S2", "SO3"])
def test_rotated_shapes_keep_g(which):
    """``rotated`` is a symmetry: g of the rotated block at the rotated configuration is g."""
    from geocbf_spec.lie import exp_so3
    from geocbf_spec.manifolds import entry

    H = mixed_harness(which)
    man, cs = H.ctrl.manifold, H.ctrl.constraints
    act = entry(man).rotation_action
    rng = np.random.default_rng(5)
    Qw = exp_so3(rng.normal(size=3))
    Qb = exp_so3(rng.normal(size=3)) if act.body_frame else np.eye(3)
    box = (np.full(3, -3.0), np.full(3, 3.0))
    q = man.point_from_cube(rng.random((40, man.cube_dim)), box)
    for t in (0.0, 1.3):
        for blk in cs.blocks:
            s2 = blk.shape.rotated(act, Qw, Qb)
            assert s2 is not None, blk.shape.name
            g1 = blk.shape.values(man, t, q)
            g2 = s2.values(act.manifold(man, Qw, Qb), t, act.point(q, Qw, Qb))
            assert np.allclose(g1, g2, atol=1e-12), blk.shape.name


def test_motion_figure_of_runs_that_recorded_nothing(monkeypatch, tmp_path):
    """Before: ``plot_motion_3d([], ...)`` raised IndexError (``runs[0].q_ref``), and a run
    stopped before its first sample had no scene box."""
    import dataclasses

    H = mixed_harness("R3")
    r = gc.simulate(H.ctrl, t_final=0.01, dt=5e-3)
    keys = ("t", "q", "v", "u", "V", "g", "h", "status", "delta", "tracking_error",
            "manifold_error", "solve_time", "q_ref")  # fmt: skip
    empty = dataclasses.replace(r, **{k: getattr(r, k)[:0] for k in keys})
    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig))
    for runs in ([], [empty]):
        plots.plot_motion_3d(runs, tmp_path / "m.png", H.spec, constraints=H.ctrl.constraints)
    titles = [a.get_title() for a in figs[-1].axes]
    assert "no samples recorded" in titles


def test_a_constant_goal_is_a_marker(monkeypatch, tmp_path):
    """Before: a constant reference was a 0-length dashed line (invisible)."""
    from test_strategies_shapes import ROOM

    spec = gc.loads_spec(ROOM)
    r = gc.simulate(gc.compile_spec(spec), t_final=0.2, dt=5e-3)
    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig))
    plots.plot_motion_3d([r], tmp_path / "m.png", spec)
    ax3d = next(a for a in figs[0].axes if a.name == "3d")
    assert "goal (constant reference)" in _legend_texts(ax3d)
    assert "reference" not in _legend_texts(ax3d)
    xy = next(a for a in figs[0].axes if "xy projection" in a.get_title())
    assert "goal" in _legend_texts(xy)
