"""Figures of closed-loop runs (matplotlib, headless Agg backend).

One function per figure; each takes one or several :class:`~geocbf_spec.simulate.SimResult` (several
are overlaid, as in the paper's figures) and writes a PNG atomically (:func:`save_figure`, with the
mode of any other output: ``0666`` less the umask).

Every string that comes from a spec (names) goes through :func:`literal`: it is drawn as written,
never as mathtext or TeX (``$\\foo$`` would otherwise crash the figure), with control characters
made visible and its length bounded.
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .manifolds import entry as manifold_entry
from .shapes.base import Picture
from .simulate import SimResult
from .textsafe import for_terminal

__all__ = [
    "MAX_FIGURE_TEXT",
    "MAX_LEGEND_ROWS",
    "literal",
    "plain_text",
    "plot_all",
    "plot_motion_3d",
    "plot_timeseries",
    "save_figure",
]

MAX_FIGURE_TEXT = 100
"""Characters of one piece of user text (a spec or constraint name) drawn in a figure."""
MAX_LEGEND_ROWS = 12
"""Constraints listed by name in a legend (per run); the others are counted in one more row."""

COLORS = {
    "geometric_pd": "tab:orange",
    "clf_min_norm": "tab:green",
    "clf_qp": "tab:purple",
    "clf_cbf_qp": "tab:blue",
    "safety_filter": "tab:brown",  # told apart from clf_cbf_qp (issue 16)
}


def literal(text: object) -> str:
    """``text`` for a matplotlib title, label or legend entry, drawn exactly as written.

    ``$`` is escaped (no mathtext; matplotlib turns ``\\$`` back into ``$``), control characters
    are written as escapes (no extra lines) and the text is cut after :data:`MAX_FIGURE_TEXT`
    characters. The figures are drawn with ``text.usetex`` off, so nothing else is special.
    """
    return for_terminal(text, MAX_FIGURE_TEXT).replace("$", r"\$")


@contextlib.contextmanager
def plain_text() -> Iterator[None]:
    """Draw with TeX off whatever the user's matplotlibrc says, and without a warning per
    character the font lacks (a name in another script is drawn with boxes, not 8 lines of
    warnings on the terminal)."""
    with matplotlib.rc_context({"text.usetex": False}), warnings.catch_warnings():
        # "missing from current font" (matplotlib 3.8), "missing from font(s) X" (3.9+)
        warnings.filterwarnings("ignore", r"Glyph \d+ .*missing from", UserWarning)
        yield


def _plain_text(func: Callable[..., Any]) -> Callable[..., Any]:
    """Draw (and save) the figure inside :func:`plain_text`."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with plain_text():
            return func(*args, **kwargs)

    return wrapper


def save_figure(fig: Any, path: Path, **savefig_kw: Any) -> None:
    """Write ``fig`` as a PNG atomically (:func:`geocbf_spec.io.atomic_write`) and close it."""
    from .io import atomic_write

    try:
        atomic_write(Path(path), lambda fh: fig.savefig(fh, format="png", **savefig_kw), mode="wb")
    finally:
        plt.close(fig)


def _save(fig: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=110, bbox_inches="tight")


_QP_KINDS = ("clf_qp", "clf_cbf_qp", "safety_filter")
"""Controller kinds that solve a QP (the others are closed-form laws, only ever clipped)."""
_STATUS_CODES = {"optimal": 0, "saturated": 1}
"""Rows of the status panel; every other status is a fallback (row 2)."""


def _inputs(r: SimResult) -> np.ndarray:
    """The recorded inputs as ``(N, n)`` (``(0, 0)`` for a run that recorded nothing)."""
    u = np.asarray(r.u, dtype=float)
    if not u.size:
        return np.zeros((len(r.t), 0))
    return u.reshape(len(r.t), u.shape[-1] if u.ndim > 1 else -1)


def _log_panel(ax: Any, t: np.ndarray, x: np.ndarray, **kw: Any) -> float | None:
    """``x`` on a log axis, its non-positive samples left out (not clamped to a floor); returns
    the smallest positive value drawn (None if none)."""
    x = np.asarray(x, dtype=float)
    pos = np.isfinite(x) & (x > 0)
    ax.semilogy(t, np.where(pos, x, np.nan), **kw)
    return float(x[pos].min()) if pos.any() else None


def _log_floor(ax: Any, smallest: list[float | None]) -> None:
    """Start a log axis at the data: a little below its smallest positive value."""
    vals = [v for v in smallest if v is not None]
    if vals:
        ax.set_ylim(bottom=0.8 * min(vals))


@_plain_text
def plot_timeseries(
    runs: Sequence[SimResult],
    path: Path,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    spec_name: str | None = None,
    input_unit: str = "",
) -> None:
    """g_i(t), h_i(t) with the zero line, tracking error and V (log axes starting at the data),
    each input component against its bounds, and the controller status.

    Parameters
    ----------
    runs
        The runs, overlaid (one colour per controller).
    path
        The PNG written.
    bounds
        ``(lower, upper)`` of the input box, drawn on each component's panel.
    spec_name
        The spec's name, drawn as written in the title.
    input_unit
        The unit of an input component (the manifold entry's ``input_unit``).
    """
    l = runs[0].g.shape[1]
    n_in = max([_inputs(r).shape[1] for r in runs] + [1])
    fig = plt.figure(figsize=(15, 11 + 0.8 * max(0, n_in - 3)))
    gs = fig.add_gridspec(3, 2, hspace=0.3, wspace=0.8, top=0.94)  # room for the legends
    ax_g = fig.add_subplot(gs[0, 0])
    ax_h = fig.add_subplot(gs[0, 1], sharex=ax_g)
    ax_e = fig.add_subplot(gs[1, 0], sharex=ax_g)
    ax_V = fig.add_subplot(gs[1, 1], sharex=ax_g)
    sub = gs[2, 0].subgridspec(n_in, 1, hspace=0.15)
    ax_us = [fig.add_subplot(sub[j], sharex=ax_g) for j in range(n_in)]
    ax_s = fig.add_subplot(gs[2, 1], sharex=ax_g)
    styles = ["-", "--", ":", "-."]
    low_e: list[float | None] = []
    low_V: list[float | None] = []
    shown_status = []
    for r in runs:
        c = COLORS.get(r.controller, None)
        for i in range(l):
            name = r.constraint_names[i] if r.constraint_names else f"c{i}"
            ls = styles[i % len(styles)]
            label = f"{literal(r.controller)}: {literal(name)}"  # capped by the legend
            ax_g.plot(r.t, r.g[:, i], ls, color=c, label=label)
            ax_h.plot(r.t, r.h[:, i], ls, color=c)
        low_e.append(_log_panel(ax_e, r.t, r.tracking_error, color=c, label=literal(r.controller)))
        low_V.append(_log_panel(ax_V, r.t, r.V, color=c))
        u = _inputs(r)
        for j in range(u.shape[1]):
            ax_us[j].plot(r.t, u[:, j], color=c, lw=1.0, label=literal(r.controller))
        if r.controller in _QP_KINDS or any(st != "optimal" for st in r.status):
            shown_status.append(r)
    _log_floor(ax_e, low_e)
    _log_floor(ax_V, low_V)
    unit = f" [{input_unit}]" if input_unit else ""
    for j, ax in enumerate(ax_us):
        if bounds is not None and j < len(bounds[0]):
            kw: dict[str, Any] = {"color": "0.4", "ls": "--", "lw": 0.8, "zorder": 1}  # under data
            ax.axhline(float(bounds[0][j]), label="bounds", **kw)
            ax.axhline(float(bounds[1][j]), **kw)
        ax.set_ylabel(f"u{j + 1}{unit}", fontsize=8)
        if j < n_in - 1:
            ax.tick_params(labelbottom=False)
    ax_us[0].set_title(
        "input components" + (" against their bounds" if bounds is not None else " (no bounds)"),
        fontsize=9,
    )
    h_u, _l = ax_us[0].get_legend_handles_labels()
    legend_outside(ax_us[0], h_u)
    # The status panel: QP runs (optimal / fallback), and closed-form laws where they clipped.
    for k, r in enumerate(shown_status):
        y = np.array([_STATUS_CODES.get(st, 2) for st in r.status], dtype=float)
        ax_s.step(
            r.t,
            y + 0.06 * k,
            where="post",
            color=COLORS.get(r.controller),
            label=literal(r.controller),
        )
    if shown_status:
        ax_s.set_yticks([0, 1, 2], ["optimal", "saturated", "fallback"])
        ax_s.set_ylim(-0.3, 2.3 + 0.06 * len(shown_status))
        legend_outside(ax_s)
        ax_s.set_title("controller status (saturated: a closed-form law clipped)", fontsize=9)
    else:  # closed-form laws that never clipped: no panel, one line saying so
        ax_s.set_axis_off()
        ax_s.text(
            0.5,
            0.5,
            "no QP, never clipped: " + ", ".join(literal(r.controller) for r in runs),
            ha="center",
            va="center",
            transform=ax_s.transAxes,
            fontsize=9,
        )
        ax_s.set_title("controller status", fontsize=9)
    for ax in (ax_g, ax_h):
        ax.axhline(0.0, color="r", lw=1.0)
    ax_g.set_ylabel("g_i(q)  (safe >= 0)")
    ax_h.set_ylabel("h_i(q, v)")
    ax_e.set_ylabel("tracking error d(q, q_d)")
    ax_V.set_ylabel("V")
    ax_us[-1].set_xlabel("t [s]")
    ax_s.set_xlabel("t [s]")
    legend_outside(ax_g)
    legend_outside(ax_e)
    head = f"{literal(spec_name)}: " if spec_name is not None else ""
    fig.suptitle(head + "closed loop, " + ", ".join(literal(r.controller) for r in runs))
    _save(fig, path)


def sphere_wire(ax: Any, center: np.ndarray, radius: float, color: str) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 40j, 0 : np.pi : 20j]
    x = center[0] + radius * np.cos(u) * np.sin(v)
    y = center[1] + radius * np.sin(u) * np.sin(v)
    z = center[2] + radius * np.cos(v)
    ax.plot_wireframe(x, y, z, color=color, alpha=0.15, lw=0.5)


def _circle_frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    base = np.array([0.0, 1.0, 0.0]) if abs(a[0]) > 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = base - (base @ a) * a
    e1 /= np.linalg.norm(e1)
    return a, e1, np.cross(a, e1)


def _cone_circle(ax: Any, axis: np.ndarray, half_angle: float, color: str, **kw: Any) -> list[Any]:
    """The circle where a cone of half-angle ``half_angle`` about ``axis`` meets the unit sphere."""
    a, e1, e2 = _circle_frame(axis)
    s = np.linspace(0, 2 * np.pi, 200)
    pts = np.cos(half_angle) * a[:, None] + np.sin(half_angle) * (
        np.cos(s) * e1[:, None] + np.sin(s) * e2[:, None]
    )
    return list(ax.plot(pts[0], pts[1], pts[2], color=color, lw=kw.pop("lw", 2), **kw))


def _cap_surface(ax: Any, axis: np.ndarray, half_angle: float, color: str, alpha: float) -> None:
    """The spherical cap ``{x on S2: angle(x, axis) <= half_angle}``, shaded."""
    a, e1, e2 = _circle_frame(axis)
    th = np.linspace(0.0, half_angle, 16)[:, None]
    ph = np.linspace(0.0, 2 * np.pi, 48)[None, :]
    pts = [
        1.002 * (np.cos(th) * a[k] + np.sin(th) * (np.cos(ph) * e1[k] + np.sin(ph) * e2[k]))
        for k in range(3)
    ]
    ax.plot_surface(*pts, color=color, alpha=alpha, linewidth=0, shade=False)


DRAW = SimpleNamespace(
    sphere_wire=sphere_wire, cone_circle=_cone_circle, color=COLORS.get, literal=literal
)
"""The plotting toolkit handed to a manifold entry's ``plot_motion`` hook."""

SAFE, UNSAFE = "tab:green", "tab:red"
"""Colours of keep-inside (the safe region drawn) and keep-outside (the forbidden region drawn)."""
SCENE_REACH = 2.0
"""A constraint's anchor point (a plane's foot, a surface's centre) within this many metres of
the path's box (or the box's size, if larger) is brought into the R3 scene."""
MOTION_TIMES = 4
"""Times (evenly spaced over the run) at which a moving constraint is drawn."""


def _keep_color(keep: str) -> str:
    return UNSAFE if keep == "outside" else SAFE


class Scene:
    """The scene box of a non-compact manifold's picture (trajectories with a margin)."""

    def __init__(self, pts: np.ndarray, near: np.ndarray | None = None) -> None:
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if not len(pts):  # nothing recorded: a unit box at the origin
            pts = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if near is not None and len(near):  # constraints' anchor points close to the path
            reach = max(SCENE_REACH, float((hi - lo).max()))
            near = near[np.all(np.isfinite(near), axis=1)]
            gap = np.max(np.maximum(lo - near, near - hi), axis=1)
            close = near[gap <= reach]
            if len(close):
                lo, hi = np.minimum(lo, close.min(axis=0)), np.maximum(hi, close.max(axis=0))
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        half = np.full(3, 1.15 * float(half.max()) + 0.5)  # a cube: walls near the path show
        self.lo, self.hi = mid - half, mid + half

    def mask(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, ...]:
        """The mesh with the points outside the box set to NaN (not drawn)."""
        P = np.stack([X, Y, Z], axis=-1)
        out = np.any((P < self.lo) | (P > self.hi), axis=-1)
        return tuple(np.where(out, np.nan, np.asarray(c, dtype=float)) for c in (X, Y, Z))

    def clip_polygon(self, poly: np.ndarray) -> np.ndarray:
        """A planar polygon ``(m, 3)`` clipped to the box (Sutherland-Hodgman, 6 planes)."""
        for k in range(3):
            for bound, sgn in ((self.lo[k], 1.0), (self.hi[k], -1.0)):
                if not len(poly):
                    return poly
                out = []
                for j in range(len(poly)):
                    a, b = poly[j - 1], poly[j]
                    da, db = sgn * (a[k] - bound), sgn * (b[k] - bound)
                    if db >= 0:
                        if da < 0:
                            out.append(a + (b - a) * (da / (da - db)))
                        out.append(b)
                    elif da >= 0:
                        out.append(a + (b - a) * (da / (da - db)))
                poly = np.array(out).reshape(-1, 3)
        return poly

    def plane_polygon(self, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """The plane through ``point`` with ``normal`` inside the box: a large square clipped."""
        n = normal / np.linalg.norm(normal)
        _a, e1, e2 = _circle_frame(n)
        mid = 0.5 * (self.lo + self.hi)
        c = mid - ((mid - point) @ n) * n  # the plane's point closest to the box centre
        R = 4.0 * float(np.linalg.norm(self.hi - self.lo))
        sq = np.array([c + R * (x * e1 + y * e2) for x, y in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        return self.clip_polygon(sq)


def _label(pic: Picture, moving: bool) -> str:
    lab = f"{literal(pic.label)} (keep {pic.keep})"
    return f"{lab}, t = {pic.t:.3g} s" if moving else lab


def _same(a: Picture, b: Picture) -> bool:
    return a.data.keys() == b.data.keys() and all(
        np.array_equal(np.asarray(a.data[k]), np.asarray(b.data[k])) for k in a.data
    )


def scene_pictures(
    man: Any, cs: Any, runs: Sequence[SimResult]
) -> list[tuple[Picture, bool, float]]:
    """``(picture, moving, alpha)`` of every constraint, in the user's order; a moving one at
    :data:`MOTION_TIMES` times of the run (fading in with time; a constraint of a moving block
    whose picture does not change is drawn once)."""
    out: list[tuple[int, Picture, bool, float]] = []
    names = tuple(cs.names)
    t_end = float(runs[0].t[-1]) if runs and len(runs[0].t) else 0.0
    for blk in cs.blocks:
        sub = tuple(names[i] for i in blk.index)
        times = np.linspace(0.0, t_end, MOTION_TIMES) if blk.shape.moving else np.zeros(1)
        per_t = [blk.shape.picture(man, float(t), sub) for t in times]
        for j, i in enumerate(blk.index):
            pics = [p[j] for p in per_t]
            if all(_same(pics[0], p) for p in pics[1:]):
                out.append((int(i), pics[0], False, 1.0))
                continue
            for n, pic in enumerate(pics):
                out.append((int(i), pic, True, 0.35 + 0.65 * (n + 1) / len(pics)))
    out.sort(key=lambda x: x[0])
    return [(p, m, a) for _i, p, m, a in out]


def _is_plane(pic: Picture) -> bool:
    """A ``surface`` that is a plane (it carries its ``point`` and ``normal``): drawn as the
    plane's polygon inside the scene box, not as its finite patch."""
    return pic.kind == "surface" and "point" in pic.data and "normal" in pic.data


def _refined(X: np.ndarray, n: int = 25) -> np.ndarray:
    """A mesh coordinate linearly resampled to at least ``n`` points per direction (so that
    masking it to the scene keeps the part inside: a cylinder drawn with 2 rings along its axis
    is 25 rings after this)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    for ax in (0, 1):
        m = X.shape[ax]
        if 1 < m < n:
            s = np.linspace(0.0, m - 1.0, n)
            k = np.minimum(s.astype(int), m - 2)
            w = (s - k).reshape((-1, 1) if ax == 0 else (1, -1))
            lo, hi = np.take(X, k, axis=ax), np.take(X, k + 1, axis=ax)
            X = (1.0 - w) * lo + w * hi
    return X


def _mesh(pic: Picture, scene: Scene | None) -> tuple[np.ndarray, ...]:
    X, Y, Z = (_refined(pic.data[k]) for k in ("X", "Y", "Z"))
    return scene.mask(X, Y, Z) if scene is not None else (X, Y, Z)


def _trace_handles(ax: Any, pic: Picture, runs: Sequence[SimResult]) -> list[Any]:
    """The trace ``R(t) b`` of a picture's ``body_axis`` on the unit sphere (o start, s end)."""
    from matplotlib.lines import Line2D

    b = np.asarray(pic.data["body_axis"], dtype=float)
    out = []
    for r in runs:
        if np.ndim(r.q) != 3 or not len(r.q):
            continue
        tr = np.asarray(r.q) @ b
        col = COLORS.get(r.controller, "k")
        ax.plot(*tr.T, color=col, lw=2.6, alpha=0.9)
        ax.plot(*tr[:1].T, "ko", ms=5)
        ax.plot(*tr[-1:].T, "ks", ms=5)
        out.append(
            Line2D(
                [],
                [],
                color=col,
                lw=2.6,
                label=f"{literal(r.controller)}: body axis of {literal(pic.label)}",
            )
        )
    return out


def set_scene_limits(ax: Any, scene: Scene | None) -> None:
    """Equal-aspect 3-D limits: the scene's box, or the unit sphere's where there is none."""
    if scene is not None:
        ax.set_xlim(scene.lo[0], scene.hi[0])
        ax.set_ylim(scene.lo[1], scene.hi[1])
        ax.set_zlim(scene.lo[2], scene.hi[2])
        ax.set_box_aspect(tuple(scene.hi - scene.lo))
    else:
        for setlim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
            setlim(-1.05, 1.05)
        ax.set_box_aspect((1, 1, 1))


def draw_3d(
    ax: Any,
    pic: Picture,
    moving: bool,
    alpha: float,
    scene: Scene | None,
    runs: Sequence[SimResult],
    traced: set[str],
) -> list[Any]:
    """Draw one picture on a 3-D axes; returns its legend handles (none if nothing is drawn).

    Kinds: ``surface`` (a mesh ``X, Y, Z``; a plane when it carries ``point`` and ``normal``),
    ``curve`` (polylines ``X, Y, Z``; with ``direction`` and ``half_angle`` a cone on the unit
    sphere whose forbidden cap is shaded, with ``body_axis`` also that axis's trace),
    ``attitude`` (``R``, ``half_angle``: the cones about the centre attitude's axes) and
    ``none`` (nothing: e.g. ``speed``; its distance is still plotted).
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    col = _keep_color(pic.keep)
    d = pic.data
    label = _label(pic, moving)
    if _is_plane(pic):
        if scene is None:
            return []
        poly = scene.plane_polygon(np.asarray(d["point"], float), np.asarray(d["normal"], float))
        if len(poly) < 3:
            return []
        ax.add_collection3d(
            Poly3DCollection([poly], facecolor=col, alpha=0.12 * alpha, edgecolor=col, lw=0.8)
        )
        return [Patch(facecolor=col, alpha=0.3 * alpha, label=f"{label}: plane")]
    if pic.kind == "surface":
        X, Y, Z = _mesh(pic, scene)
        ax.plot_surface(X, Y, Z, color=col, alpha=0.18 * alpha, linewidth=0, shade=True)
        ax.plot_wireframe(X, Y, Z, color=col, alpha=0.25 * alpha, lw=0.4, rstride=3, cstride=3)
        return [Patch(facecolor=col, alpha=0.4 * alpha, label=label)]
    if pic.kind == "curve":
        X, Y, Z = (np.atleast_2d(np.asarray(d[k], dtype=float)) for k in ("X", "Y", "Z"))
        for x, y, z in zip(X, Y, Z, strict=True):
            ax.plot(x, y, z, color=col, lw=2, alpha=alpha)
        out: list[Any] = [Line2D([], [], color=col, lw=2, alpha=alpha, label=label)]
        if "direction" in d and "half_angle" in d:
            # the forbidden region on the sphere: the cap itself (keep outside) or the rest
            axis, th = np.asarray(d["direction"], float), float(d["half_angle"])
            out_cap = pic.keep == "outside"
            _cap_surface(
                ax, axis if out_cap else -axis, th if out_cap else np.pi - th, UNSAFE, 0.22 * alpha
            )
            out = [Patch(facecolor=UNSAFE, alpha=0.35 * alpha, label=f"{label}: forbidden")]
        if "body_axis" in d and pic.label not in traced:  # once per constraint
            traced.add(pic.label)
            out += _trace_handles(ax, pic, runs)
        return out
    if pic.kind == "attitude":
        # within angle theta of R_i every body axis R e_k is within theta of R_i e_k
        R, th = np.asarray(d["R"], float), float(d["half_angle"])
        for k, ls in enumerate(["-", "--", ":"]):
            _cone_circle(ax, R[:, k], th, col, ls=ls, alpha=alpha)
        return [
            Line2D(
                [],
                [],
                color=col,
                lw=2,
                alpha=alpha,
                label=f"{label}: cones about its axes 1-3 (-, --, :)",
            )
        ]
    return []  # "none" and kinds without a 3-D picture


def _draw_2d(
    ax: Any, pic: Picture, alpha: float, dims: tuple[int, int], scene: Scene | None
) -> None:
    """One picture projected onto the coordinate plane ``dims`` (the convex hull of its points:
    exact for the projection of a convex surface or of a planar polygon)."""
    col = _keep_color(pic.keep)
    d = pic.data
    if _is_plane(pic):
        if scene is None:
            return
        pts = scene.plane_polygon(np.asarray(d["point"], float), np.asarray(d["normal"], float))
    elif pic.kind == "surface":
        X, Y, Z = _mesh(pic, scene)
        pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=-1)
    elif pic.kind == "curve":
        P = [np.asarray(d[k], dtype=float).ravel() for k in ("X", "Y", "Z")]
        ax.plot(P[dims[0]], P[dims[1]], color=col, alpha=alpha)
        return
    else:
        return
    pts = pts[np.all(np.isfinite(pts), axis=-1)][:, list(dims)]
    if len(pts) < 2:
        return
    hull = _hull(pts)
    if hull is None:  # a plane seen edge-on: a segment
        ax.plot(pts[:, 0], pts[:, 1], color=col, alpha=alpha, lw=2.0)
        return
    if pic.keep == "outside":  # the forbidden region filled; a keep-inside one outlined
        ax.fill(hull[:, 0], hull[:, 1], color=col, alpha=0.15 * alpha, lw=0)
    ax.plot(*np.vstack([hull, hull[:1]]).T, color=col, alpha=0.8 * alpha, lw=1.2)


def _hull(pts: np.ndarray) -> np.ndarray | None:
    """Convex hull vertices of 2-D points in order, or None when they are (nearly) collinear."""
    from scipy.spatial import ConvexHull, QhullError

    span = pts.max(axis=0) - pts.min(axis=0)
    if span.min() <= 1e-9 * max(1.0, float(span.max())):
        return None
    try:
        h = ConvexHull(pts)
    except QhullError:
        return None
    return np.asarray(pts[h.vertices])


def legend_outside(ax: Any, handles: list[Any] | None = None, title: str | None = None) -> None:
    """The axes' legend to the right of it (never over the data), capped in rows."""
    if handles is None:
        handles, _labels = ax.get_legend_handles_labels()
    if not handles:
        return
    extra = len(handles) - MAX_LEGEND_ROWS
    if extra > 0:
        from matplotlib.lines import Line2D

        handles = [*handles[:MAX_LEGEND_ROWS], Line2D([], [], ls="", label=f"... and {extra} more")]
    ax.legend(
        handles=handles,
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        borderaxespad=0.0,
        title=title,
        title_fontsize=7,
    )


def _distances(man: Any, cs: Any, r: SimResult) -> list[tuple[int, np.ndarray, str]]:
    """``(constraint index, distance over time, unit)`` of every constraint along a run."""
    out: list[tuple[int, np.ndarray, str]] = []
    if not len(r.t):
        return out
    for blk in cs.blocks:
        vals, unit = blk.shape.natural_distance(man, np.asarray(r.t), r.q, r.v)
        vals = np.asarray(vals, dtype=float).reshape(len(r.t), -1)
        for j, i in enumerate(blk.index):
            out.append((int(i), vals[:, j], str(unit)))
    out.sort(key=lambda x: x[0])
    return out


def _plot_distances(fig: Any, where: Any, man: Any, cs: Any, runs: Sequence[SimResult]) -> None:
    """One panel per unit: every constraint's distance to its boundary (>= 0 safe) against t."""
    series = [(r, _distances(man, cs, r)) for r in runs]
    units = list(dict.fromkeys(u for _r, ds in series for _i, _v, u in ds))
    if not units:
        ax = fig.add_subplot(where)
        empty = cs.size and not any(len(r.t) for r in runs)
        ax.set_title("no samples recorded" if empty else "no constraints", fontsize=9)
        ax.set_axis_off()
        return
    sub = where.subgridspec(len(units), 1, hspace=0.8)
    styles = ["-", "--", ":", "-."]
    for k, unit in enumerate(units):
        ax = fig.add_subplot(sub[k])
        for r, ds in series:
            c = COLORS.get(r.controller)
            rows = [(i, v) for i, v, u in ds if u == unit]
            for n, (i, v) in enumerate(rows):
                name = r.constraint_names[i] if r.constraint_names else cs.names[i]
                lab = f"{literal(r.controller)}: {literal(name)}"  # capped by the legend
                ax.plot(r.t, v, styles[n % len(styles)], color=c, label=lab)
        ax.axhline(0.0, color="r", lw=1.0)
        what = unit or "g (no natural unit)"
        ax.set_ylabel(f"distance [{what}]" if unit else what, fontsize=8)
        ax.set_title(f"distance to each constraint's boundary, {what} (>= 0 safe)", fontsize=9)
        ax.set_xlabel("t [s]")
        legend_outside(ax)


@_plain_text
def plot_motion_3d(
    runs: Sequence[SimResult], path: Path, spec: Any, constraints: Any = None
) -> None:
    """The motion with every constraint drawn from its shape's pictures, and the distances.

    Panels: the 3-D scene (R3: the trajectory among the constraint surfaces, planes clipped to
    the scene box, moving ones at several times, equal aspect; S2: the path on the unit sphere;
    SO3: the body-axis traces, a pointing constraint's forbidden cap shaded); on a non-compact
    manifold also its xy and xz projections; and each constraint's distance to its boundary in
    natural units against time. Every panel has its legend outside the axes. The pictures come
    from :meth:`Shape.picture <geocbf_spec.shapes.Shape.picture>` and are drawn by their
    ``kind`` (``surface``, ``curve``, ``attitude``, ``none``: see ``draw_3d``); the distances
    from :meth:`Shape.natural_distance <geocbf_spec.shapes.Shape.natural_distance>`.
    """
    from .build import build_spec

    ent = manifold_entry(spec.system.manifold)
    built = build_spec(spec)
    man = built.manifold
    cs = constraints if constraints is not None else built.constraints
    runs = [r for r in runs if len(r.t)] or list(runs)
    flat = ent.point_form == "vector" and not ent.compact
    fig = plt.figure(figsize=(17, 12) if flat else (13, 12))
    gs = fig.add_gridspec(2, 2 if flat else 1, height_ratios=(1.6, 1.0), hspace=0.25, wspace=0.6)
    ax = fig.add_subplot(gs[0, 0], projection="3d")
    scene = None
    if flat and runs:
        pts = np.concatenate(
            [np.asarray(r.q, float).reshape(-1, 3) for r in runs]
            + [np.asarray(runs[0].q_ref, float).reshape(-1, 3)]
        )
    pics = scene_pictures(man, cs, runs) if runs else []
    if flat and runs:
        anchors = [
            np.asarray(p.data[k], float).reshape(3)
            for p, _m, _a in pics
            for k in ("point", "center")
            if k in p.data
        ]
        scene = Scene(pts, np.array(anchors).reshape(-1, 3))
    ent.plot_motion(ax, DRAW, [], runs)
    handles, _labels = ax.get_legend_handles_labels()
    shape_handles: list[Any] = []
    traced: set[str] = set()
    for pic, moving, alpha in pics:
        shape_handles += draw_3d(ax, pic, moving, alpha, scene, runs, traced)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    set_scene_limits(ax, scene)
    ax.set_title("motion and constraints", fontsize=10)
    legend_outside(ax, handles + shape_handles)
    if flat:
        for k, (dims, name) in enumerate((((0, 1), "xy"), ((0, 2), "xz"))):
            a2 = fig.add_subplot(gs[k, 1])
            for pic, _moving, alpha in pics:
                _draw_2d(a2, pic, alpha, dims, scene)
            for r in runs:
                q = np.asarray(r.q, float).reshape(-1, 3)
                a2.plot(
                    q[:, dims[0]],
                    q[:, dims[1]],
                    color=COLORS.get(r.controller),
                    label=literal(r.controller),
                )
                if len(q):
                    a2.plot(*q[0, list(dims)], "ko", ms=4)
                    a2.plot(*q[-1, list(dims)], "ks", ms=4)
            qr = np.asarray(runs[0].q_ref, float).reshape(-1, 3) if runs else np.zeros((0, 3))
            if len(qr) and np.allclose(qr, qr[0]):
                a2.plot(qr[0, dims[0]], qr[0, dims[1]], "k*", ms=12, label="goal")
            elif len(qr):
                a2.plot(qr[:, dims[0]], qr[:, dims[1]], "k--", lw=1, label="reference")
            if scene is not None:
                a2.set_xlim(scene.lo[dims[0]], scene.hi[dims[0]])
                a2.set_ylim(scene.lo[dims[1]], scene.hi[dims[1]])
            a2.set_aspect("equal", adjustable="box")
            a2.set_xlabel("xyz"[dims[0]])
            a2.set_ylabel("xyz"[dims[1]])
            a2.set_title(f"{name} projection (o start, s end)", fontsize=9)
            h2, _l2 = a2.get_legend_handles_labels()
            legend_outside(a2, h2 + shape_handles)
    _plot_distances(fig, gs[1, 0], man, cs, runs)
    fig.suptitle(f"{literal(spec.name)}: motion and constraints")
    _save(fig, path)


def plot_all(
    runs: Sequence[SimResult],
    out: Path,
    spec: Any,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Path]:
    """Write every figure for ``runs`` into ``out``; returns the paths written."""
    paths = [out / "timeseries.png", out / "motion3d.png"]
    ent = manifold_entry(spec.system.manifold)
    plot_timeseries(runs, paths[0], bounds, spec_name=spec.name, input_unit=ent.input_unit)
    plot_motion_3d(runs, paths[1], spec)
    return paths
