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

_COLORS = {
    "geometric_pd": "tab:orange",
    "clf_min_norm": "tab:green",
    "clf_qp": "tab:purple",
    "clf_cbf_qp": "tab:blue",
    "safety_filter": "tab:cyan",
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


@_plain_text
def plot_timeseries(
    runs: Sequence[SimResult], path: Path, bounds: tuple[np.ndarray, np.ndarray] | None = None
) -> None:
    """g_i(t), h_i(t) with the zero line, tracking error (log), |u| and components, V(t), status."""
    l = runs[0].g.shape[1]
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    (ax_g, ax_h), (ax_e, ax_V), (ax_u, ax_s) = axes
    styles = ["-", "--", ":", "-."]
    for r in runs:
        c = _COLORS.get(r.controller, None)
        for i in range(l):
            name = r.constraint_names[i] if r.constraint_names else f"c{i}"
            ls = styles[i % len(styles)]
            label = f"{literal(r.controller)}: {literal(name)}" if i < MAX_LEGEND_ROWS else None
            ax_g.plot(r.t, r.g[:, i], ls, color=c, label=label)
            ax_h.plot(r.t, r.h[:, i], ls, color=c)
        ax_e.semilogy(
            r.t, np.maximum(r.tracking_error, 1e-16), color=c, label=literal(r.controller)
        )
        ax_V.semilogy(r.t, np.maximum(r.V, 1e-16), color=c)
        ax_u.plot(
            r.t, np.linalg.norm(r.u, axis=1), color=c, lw=1.5, label=f"|u| {literal(r.controller)}"
        )
        if len(runs) == 1:
            for j in range(3):
                ax_u.plot(r.t, r.u[:, j], lw=0.8, alpha=0.7, label=f"u{j + 1}")
        codes = {"optimal": 0, "saturated": 1}
        y = [codes.get(s, 2) for s in r.status]
        ax_s.step(r.t, y, where="post", color=c)
    if l > MAX_LEGEND_ROWS:  # a legend of every constraint grows the figure without bound
        ax_g.plot([], [], " ", label=f"... and {l - MAX_LEGEND_ROWS} more constraints")
    if bounds is not None:
        for b in (bounds[0], bounds[1]):
            for j in range(3):
                ax_u.axhline(b[j], color="k", ls=":", lw=0.8)
    for ax in (ax_g, ax_h):
        ax.axhline(0.0, color="r", lw=1.0)
    ax_g.set_ylabel("g_i(q)  (safe >= 0)")
    ax_h.set_ylabel("h_i(q, v)")
    ax_e.set_ylabel("tracking error d(q, q_d)")
    ax_V.set_ylabel("V")
    ax_u.set_ylabel("input u")
    ax_s.set_ylabel("QP status")
    ax_s.set_yticks([0, 1, 2], ["optimal", "saturated", "fallback"])
    ax_u.set_xlabel("t [s]")
    ax_s.set_xlabel("t [s]")
    ax_g.legend(fontsize=7, loc="best")
    ax_e.legend(fontsize=7, loc="best")
    ax_u.legend(fontsize=7, loc="best", ncol=2)
    fig.suptitle("closed loop: " + ", ".join(literal(r.controller) for r in runs))
    _save(fig, path)


def _sphere_wire(ax: Any, center: np.ndarray, radius: float, color: str) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 40j, 0 : np.pi : 20j]
    x = center[0] + radius * np.cos(u) * np.sin(v)
    y = center[1] + radius * np.sin(u) * np.sin(v)
    z = center[2] + radius * np.cos(v)
    ax.plot_wireframe(x, y, z, color=color, alpha=0.15, lw=0.5)


def _cone_circle(ax: Any, axis: np.ndarray, half_angle: float, color: str) -> None:
    """The circle where a cone of half-angle ``half_angle`` about ``axis`` meets the unit sphere."""
    a = axis / np.linalg.norm(axis)
    base = np.array([0.0, 1.0, 0.0]) if abs(a[0]) > 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = base - (base @ a) * a
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    s = np.linspace(0, 2 * np.pi, 200)
    pts = np.cos(half_angle) * a[:, None] + np.sin(half_angle) * (
        np.cos(s) * e1[:, None] + np.sin(s) * e2[:, None]
    )
    ax.plot(pts[0], pts[1], pts[2], color=color, lw=2)


_DRAW = SimpleNamespace(
    sphere_wire=_sphere_wire, cone_circle=_cone_circle, color=_COLORS.get, literal=literal
)
"""The plotting toolkit handed to a manifold entry's ``plot_motion`` hook."""


@_plain_text
def plot_motion_3d(runs: Sequence[SimResult], path: Path, spec: Any) -> None:
    """3-D picture of the motion with the constraint surfaces.

    R3: the trajectory with the constraint spheres. S2: the path on the unit sphere with the cone
    circles. SO3: the traces of the body axes ``R e_k`` on the unit sphere with the attitude cones
    (the image of each constraint's centre axes, and circles of the constraint's rotation angle).
    """
    man = manifold_entry(spec.system.manifold)
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(111, projection="3d")
    cons = list(spec.constraints)
    man.plot_motion(ax, _DRAW, cons, runs)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    try:
        ax.set_box_aspect((1, 1, 1))
    except AttributeError:  # old matplotlib
        pass
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"{literal(spec.name)}: motion and constraints")
    _save(fig, path)


def plot_all(
    runs: Sequence[SimResult],
    out: Path,
    spec: Any,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Path]:
    """Write every figure for ``runs`` into ``out``; returns the paths written."""
    paths = [out / "timeseries.png", out / "motion3d.png"]
    plot_timeseries(runs, paths[0], bounds)
    plot_motion_3d(runs, paths[1], spec)
    return paths
