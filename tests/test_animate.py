"""geocbf_spec.animate: frame plans, status colours, the animation files of S2, SO3 and R3 runs
(tiny runs, few frames), written atomically with the mode of any other output; the CLI options."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import geocbf_spec as gc
from geocbf_spec import animate
from geocbf_spec.api import simulate_spec
from geocbf_spec.cli import main
from geocbf_spec.errors import UsageError

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs"
_UMASK = os.umask(0o022)
os.umask(_UMASK)
UMASK_MODE = 0o666 & ~_UMASK


# ------------------------------------------------------------------------------- plans
def test_default_plan_is_real_time_when_it_fits():
    p = animate.plan_frames(5.0)
    assert p.speed == 1.0 and p.fps == animate.FPS
    assert len(p.times) == 5 * animate.FPS + 1
    assert p.times[0] == 0.0 and p.times[-1] == 5.0
    assert np.allclose(np.diff(p.times), 1.0 / animate.FPS)
    assert p.speed_text == "real time"


@pytest.mark.parametrize("t_end", [10.0, 10.01, 20.0, 120.0, 1e4, 3.7e6])
def test_default_plan_fits_the_frame_cap(t_end):
    p = animate.plan_frames(t_end)
    assert len(p.times) <= animate.MAX_FRAMES
    assert p.times[-1] == t_end  # the final state is always shown
    assert np.all(np.diff(p.times) > 0)
    # the smallest listed speed-up that fits (beyond the list: the exact one)
    fitting = [s for s in animate.SPEEDS if t_end / s * animate.FPS <= animate.MAX_FRAMES - 1]
    if fitting:
        assert p.speed == fitting[0] > 1.0
        assert p.speed_text == f"{p.speed:.3g}x speed-up"
    else:
        assert p.speed > animate.SPEEDS[-1]


def test_given_speed_lowers_the_frame_rate_then_refuses():
    p = animate.plan_frames(20.0, 2.0)  # 200 frames at 20 fps: too many, 19 fps fits
    assert p.speed == 2.0 and animate.MIN_FPS <= p.fps < animate.FPS
    assert len(p.times) <= animate.MAX_FRAMES
    assert np.allclose(np.diff(p.times)[:-1], 2.0 / p.fps)
    slow = animate.plan_frames(1.0, 0.5)
    assert slow.speed_text == "0.5x (slow motion)" and len(slow.times) == 41
    with pytest.raises(UsageError, match=r"--animate-speed: expected at least 20.1 .* got 1"):
        animate.plan_frames(1000.0, 1.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(UsageError, match="--animate-speed: expected a positive number"):
            animate.plan_frames(1.0, bad)


def test_status_kinds():
    k = animate.status_kind
    assert k("optimal", 0.0) == "optimal"
    assert k("optimal", 1e-12) == "optimal"  # solver noise is not a relaxation
    assert k("optimal", 0.3) == "relaxed"
    assert k("optimal", float("nan")) == "optimal"
    assert k("saturated", 0.0) == "saturated"
    for s in ("infeasible_fallback", "inaccurate_fallback", "solver_error_fallback"):
        assert k(s, 0.0) == "fallback"
    assert k("something new", 0.0) == "other"


def test_pick_run_prefers_the_first_qp_controller():
    spec = gc.load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml")
    runs = [simulate_spec(spec, kind=k, t_final=0.01, dt=0.005) for k in ("geometric_pd", "clf_qp")]
    assert animate.pick_run(runs, spec).controller == "clf_qp"
    assert animate.pick_run(runs[:1], spec).controller == "geometric_pd"
    with pytest.raises(UsageError, match="at least one run"):
        animate.pick_run([], spec)


def test_format_follows_ffmpeg(monkeypatch):
    from matplotlib import animation

    monkeypatch.setattr(animation.writers, "is_available", lambda name: name == "ffmpeg")
    assert animate.animation_format() == "mp4"
    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    assert animate.animation_format() == "gif"


# ------------------------------------------------------------------------------- files
def _frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for n in range(im.n_frames):
            im.seek(n)
            out.append(np.asarray(im.convert("RGB")))
        return out


@pytest.mark.parametrize(
    "name",
    ["paper_fig3_spherical_pendulum", "spacecraft_sun_avoidance", "drone_room"],
)
def test_gif_of_each_manifold(tmp_path, name):
    spec = gc.load_spec(SPECS / f"{name}.yaml")
    run = simulate_spec(spec, t_final=0.4, dt=0.01)
    path = animate.write_animation([run], tmp_path, spec, fmt="gif", max_frames=6, dpi=40)
    assert path == tmp_path / "animation.gif"
    plan = animate.plan_frames(float(run.t[-1]), max_frames=6)
    frames = _frames(path)
    assert len(frames) == len(plan.times) <= 6
    assert frames[0].shape[0] > 100 and frames[0].shape[1] > 100
    # the body moves: the first and last frames differ (the clock alone differs too, so compare
    # the scene part above the clock line)
    top = int(frames[0].shape[0] * 0.9)
    assert np.abs(frames[0][:top].astype(int) - frames[-1][:top].astype(int)).sum() > 0
    assert stat.S_IMODE(path.stat().st_mode) == UMASK_MODE
    assert sorted(p.name for p in tmp_path.iterdir()) == ["animation.gif"]  # no temp files


def test_hostile_names_are_drawn_literally(tmp_path):
    text = (SPECS / "paper_fig3_spherical_pendulum.yaml").read_text()
    text = text.replace("name: paper-fig3-spherical-pendulum", 'name: "$\\\\frac{1}{0}$ \\x1b[2J"')
    text = text.replace("name: inner_cone", 'name: "$^$ {}"')
    spec = gc.loads_spec(text)
    run = simulate_spec(spec, t_final=0.05, dt=0.01)
    path = animate.write_animation([run], tmp_path, spec, fmt="gif", max_frames=3, dpi=30)
    assert len(_frames(path)) == 2  # t = 0 and the final 0.05 s: mathtext would have raised


def test_failed_render_leaves_nothing(tmp_path, monkeypatch):
    spec = gc.load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml")
    run = simulate_spec(spec, t_final=0.02, dt=0.01)
    (tmp_path / "animation.gif").write_bytes(b"old")

    def boom(*a, **k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(animate, "_render", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        animate.write_animation([run], tmp_path, spec, fmt="gif")
    assert (tmp_path / "animation.gif").read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["animation.gif"]


def test_mp4_when_ffmpeg_is_there_else_a_clear_error(tmp_path):
    from matplotlib import animation

    spec = gc.load_spec(SPECS / "so3_rigid_body_cones.yaml")
    run = simulate_spec(spec, t_final=0.1, dt=0.01)
    if animation.writers.is_available("ffmpeg"):
        path = animate.write_animation([run], tmp_path, spec, fmt="mp4", dpi=40)
        head = path.read_bytes()[:12]
        assert path.name == "animation.mp4" and head[4:8] == b"ftyp"
        assert stat.S_IMODE(path.stat().st_mode) == UMASK_MODE
    else:
        with pytest.raises(UsageError, match="mp4 needs ffmpeg"):
            animate.write_animation([run], tmp_path, spec, fmt="mp4")
    assert not list(tmp_path.glob(".*"))


def test_unknown_format_and_empty_run(tmp_path):
    spec = gc.load_spec(SPECS / "paper_fig3_spherical_pendulum.yaml")
    run = simulate_spec(spec, t_final=0.02, dt=0.01)
    (tmp_path / "file").write_text("x")
    with pytest.raises(UsageError, match=r"animate: out: .*file exists and is not a folder"):
        animate.write_animation([run], tmp_path / "file", spec, fmt="gif")
    with pytest.raises(UsageError, match="mp4 or gif, got 'avi'"):
        animate.write_animation([run], tmp_path, spec, fmt="avi")
    empty = type(run)(**{**run.__dict__, "t": run.t[:0]})
    with pytest.raises(UsageError, match="recorded no state"):
        animate.write_animation([empty], tmp_path, spec, fmt="gif")


# --------------------------------------------------------------------------------- CLI
def test_cli_animate_speed_is_checked_before_the_run(tmp_path, capsys):
    spec = str(SPECS / "paper_fig3_spherical_pendulum.yaml")
    out = tmp_path / "o"
    rc = main(["simulate", spec, "--out", str(out), "--animate-speed", "0.001", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "--animate-speed: expected at least" in err
    assert not out.exists()  # nothing ran, no folder made
    rc = main(["simulate", spec, "--out", str(out), "--animate-speed", "nan", "--quiet"])
    assert rc == 2 and "expected a positive number" in capsys.readouterr().err


def test_cli_animate_writes_the_gif_and_lists_it(tmp_path, capsys, monkeypatch):
    from matplotlib import animation

    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    spec = str(SPECS / "so3_rigid_body_cones.yaml")
    out = tmp_path / "o"
    argv = ["simulate", spec, "--out", str(out), "--t-final", "0.2", "--quiet", "--no-plots"]
    assert main([*argv, "--animate-speed", "1"]) == 0
    printed = capsys.readouterr().out
    assert f"animation {out / 'animation.gif'} (" in printed
    assert len(_frames(out / "animation.gif")) == 5  # 0.2 s at 20 frames/s, real time
    import json

    manifest = json.loads((out / "geocbf-run.json").read_text())
    assert "animation.gif" in manifest["files"] and "index.html" in manifest["files"]
    # a rerun with --force replaces the run (the animation is a known output)
    assert main([*argv, "--force"]) == 0
    assert not (out / "animation.gif").exists()
