"""Animations of a closed-loop run: ``geocbf simulate SPEC --out DIR --animate``.

The motion is drawn over the scene of :mod:`geocbf_spec.plots` (the same constraint pictures,
from :meth:`Shape.picture <geocbf_spec.shapes.Shape.picture>`, drawn by the same functions; the
manifold entry's ``plot_motion`` hook draws the whole path faintly behind), with the body on top:

* a manifold of unit vectors (S2, the spherical pendulum): the rod from the pivot and the bob;
* a manifold of attitudes (SO3, a rigid body): a box (half-sizes :data:`BOX_HALF_SIZES` along the
  body axes, not to scale) and its three body axes reaching the unit sphere, where the pointing
  constraints' caps are drawn;
* any other manifold of points (R3): the point mass among the obstacles.

What is drawn depends on the manifold entry's registered ``point_form`` and ``unit_points``, never
on its name. The body is coloured by the step's status as the run recorded it
(:func:`status_kind`: optimal, relaxed, saturated, fallback); the frame shows the time and the
speed-up. A moving constraint is drawn at the time of each frame.

Files. ``animation.mp4`` when matplotlib finds ffmpeg (H.264), else ``animation.gif`` (Pillow,
one palette for every frame, no dithering: :class:`_GifWriter`), written atomically with the mode
of any other output (:func:`geocbf_spec.io.atomic_write`). At most :data:`MAX_FRAMES` frames at
:data:`FPS` frames per second: the default speed-up is the smallest of :data:`SPEEDS` that fits the
run in that many frames (real time when it fits as it is).

Several controllers in one run: the animation shows one, :func:`pick_run` (the first one that
solves a QP, else the first).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .errors import UsageError
from .simulate import SimResult
from .tolerances import DEFAULT

__all__ = [
    "BOX_HALF_SIZES",
    "FPS",
    "MAX_FRAMES",
    "MIN_FPS",
    "SPEEDS",
    "AnimationPlan",
    "animation_format",
    "animation_note",
    "draw_constraint_scene",
    "pick_run",
    "plan_frames",
    "status_kind",
    "write_animation",
]

FPS = 20
"""Frames per second of an animation (lowered, down to :data:`MIN_FPS`, to keep a user's
``--animate-speed`` within :data:`MAX_FRAMES`)."""
MIN_FPS = 4
"""Fewest frames per second an animation is written with (below it, motion is unreadable)."""
MAX_FRAMES = 200
"""Most frames of an animation (keeps the file at a few MB and the rendering under a minute)."""
FRAME_FRACTION = 0.06
"""Length of a product body's drawn frame axis, as a fraction of the scene's size."""
SPEEDS = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0)
"""Speed-ups the default picks from (the smallest that fits :data:`MAX_FRAMES` at :data:`FPS`);
beyond the last one, the exact speed-up that fits."""
GIF_COLORS = 255
"""Colours of a GIF animation's one palette."""
BOX_HALF_SIZES = (0.5, 0.32, 0.16)
"""Half-sizes of the box drawn for a rigid body along its body axes 1-3 (not to scale: the axes
it carries reach the unit sphere)."""

_STATUS_COLORS = {
    "optimal": "tab:green",
    "relaxed": "tab:blue",
    "saturated": "tab:orange",
    "fallback": "tab:red",
    "other": "tab:gray",
}
_STATUS_WORDS = {
    "optimal": "optimal",
    "relaxed": "relaxed (CLF slack delta > 0)",
    "saturated": "saturated (input clipped)",
    "fallback": "fallback",
    "other": "other",
}


def status_kind(status: str, delta: float) -> str:
    """The colour class of a recorded step: ``"fallback"`` (any ``*_fallback`` status, e.g.
    ``infeasible_fallback``), ``"saturated"``, ``"relaxed"`` (an ``optimal`` QP step whose CLF
    slack ``delta`` exceeds ``Tolerances.relaxed_delta``: the CLF row used its slack, V
    decreases more slowly than the CLF rate asks), ``"optimal"``, else ``"other"``."""
    s = str(status)
    if s.endswith("_fallback"):
        return "fallback"
    if s == "saturated":
        return "saturated"
    if s == "optimal":
        d = float(delta)
        return "relaxed" if math.isfinite(d) and d > DEFAULT.relaxed_delta else "optimal"
    return "other"


def animation_format() -> str:
    """``"mp4"`` when matplotlib can run ffmpeg, else ``"gif"``."""
    from matplotlib import animation

    return "mp4" if animation.writers.is_available("ffmpeg") else "gif"


def pick_run(runs: Sequence[SimResult], spec: Any) -> SimResult:
    """The run an animation shows: the first whose controller solves a QP (its compiled
    controller has a ``qp_backend``), else the first (a single-manifold or a product spec)."""
    if not runs:
        raise UsageError("animate: expected at least one run, got none")
    if _is_product(spec):
        from .products import build_product

        def solves_qp(kind: str) -> bool:
            return build_product(spec, kind=kind)[0].qp_backend is not None
    else:
        from .api import compile_spec

        def solves_qp(kind: str) -> bool:
            return compile_spec(spec, kind=kind).qp_backend is not None

    for r in runs:
        if solves_qp(r.controller):
            return r
    return runs[0]


def _is_product(spec: Any) -> bool:
    """A spec of the product form (:class:`~geocbf_spec.spec.product.ProductSpec`)."""
    from .spec.product_models import ProductSpec

    return isinstance(spec, ProductSpec)


@dataclass(frozen=True)
class AnimationPlan:
    """The frames of an animation: ``times`` (s of the run), ``fps`` and ``speed`` (run seconds
    per animation second)."""

    times: np.ndarray
    fps: int
    speed: float

    @property
    def speed_text(self) -> str:
        """``"real time"``, ``"5x speed-up"`` or ``"0.5x (slow motion)"``."""
        if self.speed == 1.0:
            return "real time"
        if self.speed > 1.0:
            return f"{self.speed:.3g}x speed-up"
        return f"{self.speed:.3g}x (slow motion)"


def plan_frames(
    t_end: float, speed: float | None = None, *, fps: int = FPS, max_frames: int = MAX_FRAMES
) -> AnimationPlan:
    """The frame times of a run of ``t_end`` seconds.

    ``speed`` None: the smallest of :data:`SPEEDS` that fits ``max_frames`` frames at ``fps``
    (else the exact one). A given ``speed`` (positive, finite) keeps it and lowers the frame rate
    to fit, down to :data:`MIN_FPS`; beyond that a :class:`UsageError` names the smallest speed
    that fits.
    """
    t_end = max(float(t_end), 0.0)
    if speed is None:
        need = t_end * fps / max(max_frames - 1, 1)
        speed = next((s for s in SPEEDS if s >= need), need)
    else:
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            raise UsageError(f"--animate-speed: expected a positive number, got {speed!r}")
        speed = float(speed)
        if t_end / speed * fps > max_frames - 1:
            fps = math.floor((max_frames - 1) * speed / t_end)
            if fps < MIN_FPS:
                least = t_end * MIN_FPS / (max_frames - 1)
                raise UsageError(
                    f"--animate-speed: expected at least {least:.3g} for a run of {t_end:g} s "
                    f"(at most {max_frames} frames at {MIN_FPS} frames/s or more), got "
                    f"{speed:g}; pass a larger speed-up or leave the option out"
                )
    step = speed / fps
    n = math.floor(t_end / step + 1e-9) + 1 if t_end > 0 else 1
    times = np.minimum(np.arange(n) * step, t_end)
    if times[-1] < t_end:  # the final state is always shown
        times = np.append(times, t_end)
    return AnimationPlan(times=times, fps=int(fps), speed=float(speed))


# ------------------------------------------------------------------------------------ drawing
def _anchors(pics: Sequence[Any]) -> np.ndarray:
    """The anchor points (a plane's foot, a surface's centre) of pictures ``(picture, ...)``."""
    anchors = [
        np.asarray(p.data[k], float).reshape(3)
        for p, *_rest in pics
        for k in ("point", "center")
        if k in p.data
    ]
    return np.array(anchors).reshape(-1, 3)


def _scene(ent: Any, run: SimResult, pics: list[Any]) -> Any:
    """The scene box of a non-compact manifold of points (as ``plots.plot_motion_3d``)."""
    from .plots import Scene

    if not (ent.point_form == "vector" and not ent.compact):
        return None
    pts = np.concatenate(
        [np.asarray(run.q, float).reshape(-1, 3), np.asarray(run.q_ref, float).reshape(-1, 3)]
    )
    return Scene(pts, _anchors(pics))


def draw_constraint_scene(
    ax: Any, man: Any, constraints: Any, runs: Sequence[SimResult], points: np.ndarray
) -> tuple[Any, list[Any]]:
    """Draw the pictures of ``constraints`` into the 3-D axes ``ax`` over a scene box around
    ``points`` and the pictures' anchors (the drawing of :func:`geocbf_spec.plots.plot_motion_3d`:
    surfaces masked to the box, planes clipped to it, a moving constraint at several times of
    the run, fading in with time).

    Parameters
    ----------
    ax
        A matplotlib 3-D axes.
    man, constraints
        The manifold and a constraint set (``names`` and ``blocks``) whose pictures live in the
        scene's coordinates (world positions).
    runs
        The runs (a moving constraint is drawn over the first one's time span).
    points
        ``(N, 3)`` world points the scene box must hold (the bodies' paths and references).

    Returns
    -------
    tuple
        The scene box (``lo``, ``hi``; :func:`geocbf_spec.plots.set_scene_limits` sets it) and
        the pictures' legend handles.
    """
    from .plots import Scene, draw_3d, scene_pictures

    pics = scene_pictures(man, constraints, runs) if runs and constraints.blocks else []
    scene = Scene(np.asarray(points, dtype=float).reshape(-1, 3), _anchors(pics))
    handles: list[Any] = []
    traced: set[str] = set()
    for pic, moving, alpha in pics:
        handles += draw_3d(ax, pic, moving, alpha, scene, runs, traced)
    return scene, handles


def _box_faces(R: np.ndarray) -> list[np.ndarray]:
    """The 6 faces of the box :data:`BOX_HALF_SIZES` turned by the attitude ``R``."""
    h = np.asarray(BOX_HALF_SIZES)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    world = corners @ np.asarray(R, float).T
    faces = []
    for k in range(3):
        for sgn in (-1, 1):
            idx = [i for i in range(8) if np.sign(corners[i, k]) == sgn]
            a, b = [j for j in range(3) if j != k]
            # order the 4 corners of the face around it
            idx.sort(key=lambda i: math.atan2(corners[i, b], corners[i, a]))
            faces.append(world[idx])
    return faces


class _Body:
    """The moving body of the animation (its artists, updated per frame)."""

    def __init__(self, ax: Any, ent: Any, run: SimResult) -> None:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        self.ax, self.run = ax, run
        self.rotation = ent.point_form == "rotation"
        self.pendulum = ent.point_form == "vector" and bool(ent.unit_points)
        self.box = None
        self.axes: list[Any] = []
        self.rod = None
        if self.rotation:
            self.box = Poly3DCollection(
                _box_faces(np.eye(3)), facecolor="0.6", edgecolor="k", alpha=0.55, lw=0.6
            )
            ax.add_collection3d(self.box)
            for k, ls in enumerate(["-", "--", ":"]):
                (ln,) = ax.plot([0, 1], [0, 0], [0, 0], ls, color="k", lw=2.4)
                ln.set_label(f"body axis {k + 1} ({ls})")
                self.axes.append(ln)
        elif self.pendulum:
            (self.rod,) = ax.plot([0, 0], [0, 0], [0, 0], "-", color="0.2", lw=2.0)
        (self.trail,) = ax.plot([], [], [], "-", color="k", lw=1.6, alpha=0.8)
        (self.marker,) = ax.plot([], [], [], "o", ms=11, mec="k", mew=1.0)

    def update(self, k: int, color: str) -> None:
        q = np.asarray(self.run.q[k], float)
        if self.rotation:
            assert self.box is not None
            self.box.set_verts(_box_faces(q))
            tips = q.T  # body axis k is the column R e_k
            for ln, tip in zip(self.axes, tips, strict=True):
                ln.set_data_3d([0.0, tip[0]], [0.0, tip[1]], [0.0, tip[2]])
            self.marker.set_data_3d(tips[:, 0], tips[:, 1], tips[:, 2])
            trail = np.asarray(self.run.q[: k + 1], float)[:, :, 0]  # body axis 1's path
        else:
            p = q.reshape(3)
            if self.rod is not None:
                self.rod.set_data_3d([0.0, p[0]], [0.0, p[1]], [0.0, p[2]])
            self.marker.set_data_3d([p[0]], [p[1]], [p[2]])
            trail = np.asarray(self.run.q[: k + 1], float).reshape(-1, 3)
        self.trail.set_data_3d(trail[:, 0], trail[:, 1], trail[:, 2])
        self.marker.set_color(color)
        self.marker.set_markeredgecolor("k")


def _single_setup(ax: Any, run: SimResult, spec: Any) -> tuple[Any, Any, list[Any], Any, Any]:
    """A single-manifold spec: its manifold, constraints, pictures and scene, the faint whole
    path (the entry's motion picture) and the body's factory."""
    from .build import build_spec
    from .manifolds import entry as manifold_entry
    from .plots import DRAW, scene_pictures

    ent = manifold_entry(spec.system.manifold)
    built = build_spec(spec)
    man, cs = built.manifold, built.constraints
    runs = [run]
    pics = scene_pictures(man, cs, runs) if len(run.t) else []
    scene = _scene(ent, run, pics)
    before = set(ax.get_children())
    ent.plot_motion(ax, DRAW, [], runs)  # the whole path and the reference, faint
    for art in ax.get_children():
        if art not in before and hasattr(art, "set_alpha"):
            art.set_alpha(0.3)
    return man, cs, pics, scene, lambda: _Body(ax, ent, run)


def _product_setup(ax: Any, run: SimResult, spec: Any) -> tuple[Any, Any, list[Any], Any, Any]:
    """A product spec: the constraints drawn in world positions
    (:func:`geocbf_spec.plots_product.world_constraints`), the scene around every positioned
    body's path and reference, each body's whole path faint in its colour, and the team's
    factory."""
    from .plots import Scene, literal, scene_pictures
    from .plots_product import body_tracks, world_constraints
    from .products import build_product

    ctrl = build_product(spec)[0]
    man = ctrl.manifold
    cs = world_constraints(man, ctrl.constraints)
    runs = [run]
    tracks = body_tracks(man, run.q)
    refs = body_tracks(man, run.q_ref)
    pts = [t.position for t in (*tracks, *refs)]
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    pics = scene_pictures(man, cs, runs) if len(run.t) and cs.blocks else []
    scene = Scene(points, _anchors(pics))
    for tr, ref in zip(tracks, refs, strict=True):
        p = tr.position
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=tr.color, lw=1.0, alpha=0.3)
        ax.plot(*ref.position[-1], "x", color=tr.color, ms=8, label=f"{literal(tr.name)}: goal")
    return man, cs, pics, scene, lambda: _Team(ax, tracks, scene)


class _Team:
    """The moving bodies of a product's animation: per body a marker (coloured by status, edged
    in the body's colour), its trail, and a body frame where the body has one."""

    def __init__(self, ax: Any, tracks: Sequence[Any], scene: Any) -> None:
        self.tracks = list(tracks)
        self.length = FRAME_FRACTION * float(np.max(scene.hi - scene.lo))
        self.trails, self.markers, self.frames = [], [], []
        self.axes: list[Any] = []  # legend handles: the frame key (once)
        for tr in self.tracks:
            (trail,) = ax.plot([], [], [], "-", color=tr.color, lw=1.8, alpha=0.9)
            (marker,) = ax.plot([], [], [], "o", ms=10, mec=tr.color, mew=2.0)
            self.trails.append(trail)
            self.markers.append(marker)
            lines = []
            if tr.frames is not None:
                key = not self.axes  # the first framed body's axes carry the legend's key
                for a, ls in enumerate(["-", "--", ":"]):
                    (ln,) = ax.plot([0, 0], [0, 0], [0, 0], ls, color="k", lw=2.0)
                    lines.append(ln)
                    if key:
                        ln.set_label(f"body axis {a + 1} ({ls})")
                        self.axes.append(ln)
            self.frames.append(lines)

    def update(self, k: int, color: str) -> None:
        for tr, trail, marker, lines in zip(
            self.tracks, self.trails, self.markers, self.frames, strict=True
        ):
            p = tr.position
            trail.set_data_3d(p[: k + 1, 0], p[: k + 1, 1], p[: k + 1, 2])
            marker.set_data_3d([p[k, 0]], [p[k, 1]], [p[k, 2]])
            marker.set_color(color)
            marker.set_markeredgecolor(tr.color)
            if lines:
                assert tr.frames is not None
                for a, ln in enumerate(lines):
                    e = p[k] + self.length * tr.frames[k][:, a]
                    ln.set_data_3d([p[k, 0], e[0]], [p[k, 1], e[1]], [p[k, 2], e[2]])


def _render(
    run: SimResult, spec: Any, plan: AnimationPlan, writer: Any, target: Path, dpi: int
) -> None:
    """Draw every frame of ``plan`` into ``writer`` (saving to ``target``); the figure is closed
    whatever happens."""
    from .plots import plain_text

    fig = plt.figure(figsize=(9.6, 6.0))
    try:
        with plain_text():
            _draw_frames(fig, run, spec, plan, writer, target, dpi)
    finally:
        plt.close(fig)


def _draw_frames(
    fig: Any, run: SimResult, spec: Any, plan: AnimationPlan, writer: Any, target: Path, dpi: int
) -> None:
    """The scene (constraints, faint path), the body and the legend, then one frame per time."""
    from matplotlib.patches import Patch

    from .plots import draw_3d, legend_outside, literal, set_scene_limits

    ax: Any = fig.add_axes((0.0, 0.07, 0.6, 0.83), projection="3d")
    runs = [run]
    setup = _product_setup if _is_product(spec) else _single_setup
    man, cs, pics, scene, make_body = setup(ax, run, spec)
    handles, _labels = ax.get_legend_handles_labels()
    traced: set[str] = set()
    moving_labels = {p.label for p, m, _a in pics if m}
    for pic, moving, alpha in pics:
        if not moving:
            handles += draw_3d(ax, pic, False, alpha, scene, runs, traced)
    traced_all = {p.label for p, _m, _a in pics}  # body-axis traces: drawn once, above
    moving_blocks = [
        (blk, tuple(cs.names[i] for i in blk.index)) for blk in cs.blocks if blk.shape.moving
    ]

    def draw_moving(t: float) -> list[Any]:
        new: list[Any] = []
        for blk, names in moving_blocks:
            for pic in blk.shape.picture(man, float(t), names):
                if pic.label in moving_labels:
                    new += draw_3d(ax, pic, False, 1.0, scene, runs, set(traced_all))
        return new

    body = make_body()
    set_scene_limits(ax, scene)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    kinds = [status_kind(s, d) for s, d in zip(run.status, run.delta, strict=True)]
    seen = list(dict.fromkeys(kinds))
    status_handles = [
        Patch(
            facecolor=_STATUS_COLORS[k],
            edgecolor="k",
            label=f"status {_STATUS_WORDS[k]}: {kinds.count(k)} steps",
        )
        for k in _STATUS_COLORS
        if k in seen
    ]
    before = set(ax.get_children())
    moving_handles = draw_moving(0.0)
    moving_art = set(ax.get_children()) - before
    legend_outside(ax, status_handles + body.axes + handles + moving_handles)
    fig.suptitle(
        f"{literal(spec.name)}: {literal(run.controller)} ({plan.speed_text})", fontsize=11
    )
    clock = fig.text(0.02, 0.02, "", fontsize=10, family="monospace")
    t_rec = np.asarray(run.t, float)
    with writer.saving(fig, str(target), dpi):
        for n, t in enumerate(plan.times):
            if n and moving_blocks:  # the moving constraints at this frame's time
                for art in moving_art:
                    art.remove()
                before = set(ax.get_children())
                draw_moving(float(t))
                moving_art = set(ax.get_children()) - before
            k = int(np.clip(np.searchsorted(t_rec, t + 1e-12, side="right") - 1, 0, None))
            k = min(k, len(t_rec) - 1)
            kind = kinds[k] if kinds else "other"
            body.update(k, _STATUS_COLORS[kind])
            clock.set_text(
                f"t = {t:7.3f} s of {t_rec[-1]:.3g} s   [{plan.speed_text}]   "
                f"status: {literal(run.status[k])}"
                + (" (relaxed: CLF slack > 0)" if kind == "relaxed" else "")
            )
            clock.set_color(_STATUS_COLORS[kind] if kind != "optimal" else "k")
            writer.grab_frame()


class _GifWriter:
    """Frames to a GIF with one palette for the whole animation and no dithering (matplotlib's
    ``PillowWriter`` quantises each frame on its own with dithering: a shaded 3-D scene then
    compresses badly, ~60 kB a frame, and its colours flicker). Same protocol as matplotlib's
    movie writers (``saving``, ``grab_frame``)."""

    def __init__(self, fps: int, colors: Sequence[str] = ()) -> None:
        self.fps = fps
        self.colors = list(colors)
        self._frames: list[Any] = []

    @contextlib.contextmanager
    def saving(self, fig: Any, outfile: str, dpi: float) -> Iterator[None]:
        self.fig, self.outfile, self.dpi = fig, outfile, dpi
        self._frames = []
        yield
        self.finish()

    def grab_frame(self) -> None:
        from PIL import Image

        buf = io.BytesIO()
        self.fig.savefig(buf, format="rgba", dpi=self.dpi)
        w, h = self.fig.get_size_inches()
        size = (int(w * self.dpi), int(h * self.dpi))  # as the Agg renderer sizes it
        self._frames.append(Image.frombuffer("RGBA", size, buf.getvalue(), "raw", "RGBA", 0, 1))

    def finish(self) -> None:
        from matplotlib.colors import to_rgb
        from PIL import Image

        rgb = [f.convert("RGB") for f in self._frames]
        # one palette from the first, middle and last frames together, and a band of each key
        # colour (statuses, keep inside/outside, controllers): a small legend patch keeps its hue
        picks = [rgb[0], rgb[len(rgb) // 2], rgb[-1]]
        w, h = rgb[0].width, rgb[0].height
        band = max(h // 8, 1)
        sheet = Image.new("RGB", (w, h * len(picks) + band * len(self.colors)), "white")
        for n, im in enumerate(picks):
            sheet.paste(im, (0, n * h))
        for n, c in enumerate(self.colors):
            r, g, b = (round(255 * x) for x in to_rgb(c))
            sheet.paste(
                (r, g, b), (0, h * len(picks) + n * band, w, h * len(picks) + (n + 1) * band)
            )
        pal = sheet.quantize(colors=GIF_COLORS, dither=Image.Dither.NONE)
        frames = [im.quantize(palette=pal, dither=Image.Dither.NONE) for im in rgb]
        frames[0].save(
            self.outfile,
            format="GIF",
            save_all=True,
            append_images=frames[1:],
            duration=round(1000 / self.fps),
            loop=0,
        )


def write_animation(
    runs: Sequence[SimResult],
    out: Path,
    spec: Any,
    speed: float | None = None,
    *,
    fmt: str | None = None,
    max_frames: int = MAX_FRAMES,
    dpi: int = 80,
) -> Path:
    """Write ``out/animation.mp4`` (ffmpeg) or ``out/animation.gif``; returns its path.

    Parameters
    ----------
    runs
        The runs of one spec; :func:`pick_run` chooses the one shown.
    out
        The output folder (created if missing).
    spec
        The spec of the runs (its constraints are drawn).
    speed
        Run seconds per animation second (None: the default of :func:`plan_frames`).
    fmt
        ``"mp4"`` or ``"gif"``; None: :func:`animation_format`.
    max_frames, dpi
        Frame budget and resolution (a figure of 9.6 x 6 inches).
    """
    from matplotlib import animation

    from .io import atomic_write

    run = pick_run(runs, spec)
    if not len(run.t):
        raise UsageError(
            f"animate: the run of {run.controller} recorded no state; nothing to animate"
        )
    fmt = animation_format() if fmt is None else fmt
    if fmt not in ("mp4", "gif"):
        raise UsageError(f"animate: expected the format mp4 or gif, got {fmt!r}")
    if fmt == "mp4" and not animation.writers.is_available("ffmpeg"):
        raise UsageError(
            "animate: mp4 needs ffmpeg, which matplotlib cannot find (animation.ffmpeg_path); "
            "install it or write a gif"
        )
    plan = plan_frames(float(run.t[-1]), speed, max_frames=max_frames)
    from .io import ensure_writable_dir

    out = ensure_writable_dir(Path(out), "animate: out")  # a file there: a clear UsageError
    path = out / f"animation.{fmt}"
    if fmt == "mp4":
        writer: Any = animation.FFMpegWriter(
            fps=plan.fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"]
        )
    else:
        from .plots import COLORS, SAFE, UNSAFE

        key = [*_STATUS_COLORS.values(), SAFE, UNSAFE, *COLORS.values()]
        writer = _GifWriter(plan.fps, list(dict.fromkeys(key)))
    # rendered in a private temporary folder, then written beside the other outputs atomically
    with tempfile.TemporaryDirectory(prefix="geocbf-animation-") as tmp:
        target = Path(tmp) / path.name
        _render(run, spec, plan, writer, target, dpi)
        data = target.read_bytes()
    atomic_write(path, lambda fh: fh.write(data), mode="wb")
    return path


def animation_note(path: Path) -> str:
    """A one-line description of a written animation for the terminal (size in kB)."""
    try:
        size = os.stat(path).st_size
    except OSError:
        size = 0
    return f"{size / 1024:.0f} kB"
