"""``geocbf simulate --animate`` of product specs (issue 14): every positioned body moves in one
scene with its trail, an SE3 body with its frame, and the one-body constraints on positions are
drawn (moving ones redrawn at each frame's time); tiny runs, few frames."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

from geocbf_spec import animate
from geocbf_spec.api import simulate_product_spec
from geocbf_spec.cli import main
from geocbf_spec.plots_product import body_tracks, world_constraints
from geocbf_spec.products import build_product
from geocbf_spec.spec.product import load_product_spec, loads_product_spec

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs" / "products"


def _frames(path: Path) -> list[np.ndarray]:
    out = []
    with Image.open(path) as im:
        for n in range(im.n_frames):
            im.seek(n)
            out.append(np.asarray(im.convert("RGB")))
    return out


@pytest.mark.parametrize("name", ["se3_docking", "team_swap_8", "pendulum_mass"])
def test_gif_of_each_product_example(tmp_path, name):
    spec = load_product_spec(SPECS / f"{name}.yaml")
    run = simulate_product_spec(spec, t_final=0.4, dt=0.02)
    path = animate.write_animation([run], tmp_path, spec, fmt="gif", max_frames=5, dpi=40)
    assert path == tmp_path / "animation.gif"
    frames = _frames(path)
    assert len(frames) == len(animate.plan_frames(float(run.t[-1]), max_frames=5).times) <= 5
    top = int(frames[0].shape[0] * 0.9)  # the bodies move (above the clock line)
    assert np.abs(frames[0][:top].astype(int) - frames[-1][:top].astype(int)).sum() > 0


def test_pick_run_of_a_product_prefers_its_first_qp_controller():
    spec = load_product_spec(SPECS / "se3_docking.yaml")
    pd = simulate_product_spec(spec, kind="geometric_pd", t_final=0.04, dt=0.02)
    qp = simulate_product_spec(spec, kind="clf_cbf_qp", t_final=0.04, dt=0.02)
    assert animate.pick_run([pd, qp], spec) is qp
    assert animate.pick_run([pd], spec) is pd


def test_the_scene_holds_the_bodies_their_frames_and_the_position_constraints():
    spec = load_product_spec(SPECS / "se3_docking.yaml")
    run = simulate_product_spec(spec, t_final=0.2, dt=0.02)
    fig = plt.figure()
    try:
        ax = fig.add_subplot(projection="3d")
        man, cs, pics, scene, make_body = animate._product_setup(ax, run, spec)
        # keep_out and corridor are on the position; speed draws nothing; the Sun is attitude
        assert [p.label for p, _m, _a in pics] == ["keep_out", "corridor", "speed_limit"]
        assert [cs.names[int(i)] for b in cs.blocks for i in b.index] == [
            "keep_out",
            "corridor",
            "speed_limit",
        ]
        team = make_body()
        k = len(run.t) - 1
        team.update(k, "tab:green")
        (track,) = body_tracks(man, run.q)
        assert track.frames is not None
        p = np.array([c[0] for c in team.markers[0].get_data_3d()])
        np.testing.assert_allclose(p, np.asarray(run.q)[k, :3])
        # the frame's axis a starts at the body and points along R e_a
        for a, ln in enumerate(team.frames[0]):
            x = np.array(ln.get_data_3d())
            np.testing.assert_allclose(x[:, 0], p)
            d = x[:, 1] - x[:, 0]
            np.testing.assert_allclose(d / np.linalg.norm(d), track.frames[k][:, a], atol=1e-12)
        assert np.all(scene.lo < p) and np.all(p < scene.hi)
    finally:
        plt.close(fig)


def test_a_moving_obstacle_of_a_body_is_redrawn_per_frame(tmp_path):
    text = (SPECS / "team_swap_8.yaml").read_text()
    extra = (
        "  - {name: drifter, body: agent0, shape: ball, keep: outside, radius: 0.2, gamma: 2, "
        "mu: 10, center: {kind: sines, x: {offset: 0.0, rate: 1.0}, y: 3.0, z: 0.0}}\n"
    )
    text = text.replace("constraints:\n", "constraints:\n" + extra, 1)
    spec = loads_product_spec(text)
    man = build_product(spec)[0].manifold
    cs = world_constraints(man, build_product(spec)[0].constraints)
    assert [b.shape.moving for b in cs.blocks] == [True]
    run = simulate_product_spec(spec, t_final=0.3, dt=0.02)
    path = animate.write_animation([run], tmp_path, spec, fmt="gif", max_frames=4, dpi=40)
    assert len(_frames(path)) == 4


def test_cli_simulate_animates_a_product_spec(tmp_path, capsys, monkeypatch):
    from matplotlib import animation

    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    out = tmp_path / "o"
    argv = ["simulate", str(SPECS / "se3_docking.yaml"), "--out", str(out), "--t-final", "0.2",
            "--quiet", "--no-plots", "--animate-speed", "1"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert f"animation {out / 'animation.gif'} (" in printed
    assert len(_frames(out / "animation.gif")) == 5  # 0.2 s at 20 frames/s, real time
    assert "animation" in (out / "index.html").read_text()
