"""Figures of product-system runs (SPEC.md "Product systems"; matplotlib, headless Agg).

:func:`plot_product_timeseries` draws each body's tracking error, the pairwise minimum distance
of every separation constraint against its distance, min g and each body's inputs against their
bounds; :func:`plot_product_motion_3d` draws every body with a position in one 3-D scene, with
the body frames of rigid bodies (SE3) along the path. :func:`plot_product_all` writes both
(``timeseries.png``, ``motion3d.png``) atomically through :func:`geocbf_spec.plots.save_figure`;
every name from the spec is drawn as written (:func:`geocbf_spec.plots.literal`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .animate import draw_constraint_scene
from .manifolds import entry as manifold_entry
from .manifolds.base import Manifold
from .manifolds.product import ProductManifold
from .manifolds.registry import find_body_entry
from .plots import literal, plain_text, save_figure, set_scene_limits
from .shapes.product import OnBody, Separation
from .simulate import SimResult

__all__ = [
    "FRAMES_PER_RUN",
    "BodyTrack",
    "body_tracks",
    "plot_product_all",
    "plot_product_motion_3d",
    "plot_product_timeseries",
    "world_constraints",
]

FRAMES_PER_RUN = 8
"""About how many body frames are drawn along each rigid body's path (one every few seconds)."""
MOTION_ELEVATION_DEG = 40.0
"""Camera elevation of the 3-D scene (a team moving in a plane is seen from above, not edge on)."""
FRAME_AXIS_FRACTION = 0.06
"""Length of a drawn body-frame axis, as a fraction of the scene's extent."""

G_LINEAR_RANGE = 1e-3
"""The min-g panel is linear within this distance of zero and logarithmic beyond it (symlog)."""

_STYLES = ("-", "--", ":", "-.")
_AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")


def _bodies(man: Manifold) -> list[tuple[str, Manifold, slice, slice]]:
    """The bodies drawn: ``(name, manifold, point slice, input slice)``. A team (a product
    without a position of its own) gives its bodies; a rigid body (SE3) or any other manifold is
    one body."""
    if isinstance(man, ProductManifold) and man.position_part() is None:
        return [
            (man.body_names[j], man.body_manifolds[j], man.point_slice(j), man.input_slice(j))
            for j in range(man.size)
        ]
    P = math.prod(man.point_shape)
    return [(str(man.name), man, slice(0, P), slice(0, int(man.input_dim)))]


def _palette(bodies: Sequence[tuple[str, Manifold, slice, slice]]) -> list[Any]:
    """One colour per body, the same in both figures; without red, green and blue when a rigid
    body's frame (drawn in those) is in the scene."""
    cmap: Any = plt.get_cmap("tab10" if len(bodies) <= 10 else "tab20")  # a ListedColormap
    base = list(cmap.colors)
    if any(_has_frames(bm) for _n, bm, _p, _u in bodies) and len(bodies) <= 7:
        base = [c for i, c in enumerate(base) if i not in (0, 2, 3)]
    return base


def _has_frames(bm: Manifold) -> bool:
    """The body has a frame drawn along its path (its composite body entry's ``frames``)."""
    e = find_body_entry(bm)
    return e is not None and e.frames is not None


def _frames(bm: Manifold, q: np.ndarray) -> np.ndarray | None:
    """The body frames ``(N, 3, 3)`` of a body's flat points ``q (N, P)``, or None."""
    e = find_body_entry(bm)
    if e is None or e.frames is None:
        return None
    return np.asarray(e.frames(bm, q), dtype=float)


def _input_groups(man: Manifold, prefix: str) -> list[tuple[str, int, str]]:
    """``(label, size, unit)`` of each group of input components of one body: a product's
    sub-bodies (an SE3 body's force and torque) each are a group with its own unit."""
    if isinstance(man, ProductManifold):
        out = []
        for nm, sub in zip(man.body_names, man.body_manifolds, strict=True):
            for lab, k, unit in _input_groups(sub, f"{prefix}.{nm}" if prefix else nm):
                out.append((lab, k, unit))
        return out
    try:
        unit = manifold_entry(man).input_unit
    except Exception:  # an unregistered manifold: no unit shown
        unit = ""
    return [(prefix, int(man.input_dim), unit)]


def _point(bm: Manifold, q: np.ndarray, sl: slice) -> np.ndarray:
    x = np.asarray(q, dtype=float)[..., sl]
    return x.reshape((*x.shape[:-1], *bm.point_shape))


def _position(bm: Manifold, q: np.ndarray, sl: slice) -> np.ndarray | None:
    """The body's position ``(N, 3)`` over a run, or None (a body without a position)."""
    part = bm.position_part()
    if part is None:
        return None
    off, scale, _free = part
    x = np.asarray(q, dtype=float)[..., sl]
    return scale * x[..., off : off + 3]


def _separations(man: Manifold, cs: Any) -> list[tuple[str, Any, np.ndarray]]:
    """``(name, shape, index)`` of each separation block; ``name`` is the spec's constraint
    name (a block of several pairs names its rows ``name[a,b]``,
    :func:`geocbf_spec.products.build_product`)."""
    out = []
    for blk in getattr(cs, "blocks", ()):
        if isinstance(blk.shape, Separation):
            idx = np.asarray(blk.index, dtype=int)
            name = str(cs.names[int(idx[0])])
            if len(idx) > 1:
                a, b = blk.shape.body_names[0]
                suffix = f"[{a},{b}]"
                if name.endswith(suffix):
                    name = name[: -len(suffix)]
            out.append((name, blk.shape, idx))
    return out


def _inputs(r: SimResult) -> np.ndarray:
    u = np.asarray(r.u, dtype=float)
    return u.reshape(len(r.t), -1) if u.size else np.zeros((len(r.t), 0))


def _log_line(ax: Any, t: np.ndarray, x: np.ndarray, **kw: Any) -> float | None:
    x = np.asarray(x, dtype=float)
    pos = np.isfinite(x) & (x > 0)
    ax.semilogy(t, np.where(pos, x, np.nan), **kw)
    return float(x[pos].min()) if pos.any() else None


def legend_outside(ax: Any, **kw: Any) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, **kw)


def plot_product_timeseries(
    runs: Sequence[SimResult],
    path: Path,
    man: Manifold,
    constraints: Any,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    spec_name: str | None = None,
) -> Any:
    """Per-body tracking error (log axis starting at the data), the minimum pairwise distance of
    each separation constraint against its distance, min g, and each body's inputs against their
    bounds; written to ``path``.

    Parameters
    ----------
    runs
        The runs of one product spec, overlaid (one line style per controller).
    path
        The PNG written.
    man, constraints
        The product manifold and the constraint set the runs were simulated with.
    bounds
        The stacked ``(lower, upper)`` input box, or None.
    spec_name
        The spec's name, drawn as written.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (saved and closed).
    """
    with plain_text():
        return _timeseries(runs, Path(path), man, constraints, bounds, spec_name)


def _timeseries(
    runs: Sequence[SimResult],
    path: Path,
    man: Manifold,
    cs: Any,
    bounds: tuple[np.ndarray, np.ndarray] | None,
    spec_name: str | None,
) -> Any:
    bodies = _bodies(man)
    seps = _separations(man, cs)
    groups: list[tuple[str, int, str, int]] = []  # label, size, unit, first input column
    for nm, bm, _psl, usl in bodies:
        col = usl.start
        for lab, k, unit in _input_groups(bm, nm if len(bodies) > 1 else ""):
            groups.append((lab or nm, k, unit, col))
            col += k
    n_top = 2 + (1 if seps else 0)
    n_u_rows = math.ceil(len(groups) / 2)
    height = 3.0 * n_top + 2.2 * n_u_rows
    fig = plt.figure(figsize=(14, height))
    gs = fig.add_gridspec(
        n_top + n_u_rows, 2, hspace=0.55, wspace=0.45, top=1.0 - 1.0 / height, bottom=0.6 / height
    )
    ax_e = fig.add_subplot(gs[0, :])
    ax_d = fig.add_subplot(gs[1, :], sharex=ax_e) if seps else None
    ax_g = fig.add_subplot(gs[n_top - 1, :], sharex=ax_e)
    ax_us = [fig.add_subplot(gs[n_top + k // 2, k % 2], sharex=ax_e) for k in range(len(groups))]
    colors = _palette(bodies)
    low: list[float | None] = []
    low_g = np.inf
    for ri, r in enumerate(runs):
        ls = _STYLES[ri % len(_STYLES)]

        def first(name: str, ri: int = ri) -> str | None:
            return None if ri else literal(name)  # colours name bodies; styles, controllers

        q = np.asarray(r.q, dtype=float).reshape(len(r.t), -1)
        qr = np.asarray(r.q_ref, dtype=float).reshape(len(r.t), -1)
        for b, (nm, bm, psl, _usl) in enumerate(bodies):
            err = (
                np.asarray(r.tracking_error, dtype=float)
                if len(bodies) == 1
                else np.asarray(bm.distance(_point(bm, q, psl), _point(bm, qr, psl)), float)
            )
            low.append(
                _log_line(ax_e, r.t, err, ls=ls, color=colors[b % len(colors)], label=first(nm))
            )
        if ax_d is not None:
            for si, (sname, shape, _idx) in enumerate(seps):
                gap, _unit = shape.natural_distance(man, r.t, q)
                dist = np.asarray(gap, dtype=float) + np.asarray(shape.distance)
                c = colors[si % len(colors)]
                ax_d.plot(r.t, dist.min(axis=-1), ls=ls, color=c, label=first(sname))
                if ri == 0:
                    for d in np.unique(np.asarray(shape.distance)):
                        ax_d.axhline(float(d), color=c, lw=0.9, ls="--", alpha=0.8)
        g = np.asarray(r.g, dtype=float)
        if g.ndim == 2 and g.shape[1]:
            low_g = min(low_g, float(np.nanmin(g)))
            ax_g.plot(r.t, g.min(axis=1), ls=ls, color="tab:blue", label=None if ri else "min g")
        u = _inputs(r)
        for ax, (_lab, k, _unit, col) in zip(ax_us, groups, strict=True):
            for c in range(k):
                if col + c < u.shape[1]:
                    ax.plot(
                        r.t,
                        u[:, col + c],
                        ls=ls,
                        lw=1.0,
                        color=_AXIS_COLORS[c % 3] if k <= 3 else colors[c % len(colors)],
                        label=None if ri else f"u{c + 1}",
                    )
    if len(runs) > 1:  # one key entry per controller (its line style) on every panel
        for key_ax in [ax_e, ax_d, ax_g, *ax_us[:1]]:
            if key_ax is None:
                continue
            for ri, r in enumerate(runs):
                key_ax.plot(
                    [], [], ls=_STYLES[ri % len(_STYLES)], color="0.3", label=literal(r.controller)
                )
    vals = [v for v in low if v is not None]
    if vals:
        ax_e.set_ylim(bottom=0.8 * min(vals))
    ax_e.set_ylabel("tracking error")
    ax_e.set_title("tracking error per body (each body's distance to its reference)", fontsize=9)
    legend_outside(ax_e, ncol=1 if len(bodies) <= 12 else 2)
    if ax_d is not None:
        ax_d.set_ylabel("min pairwise distance [m]")
        ax_d.set_title(
            "separation: minimum over each constraint's pairs (dashed: its distance)", fontsize=9
        )
        ax_d.set_ylim(bottom=0.0)
        legend_outside(ax_d)
    ax_g.axhline(0.0, color="r", lw=1.0)
    ax_g.set_ylabel("min_i g_i  (safe >= 0)")
    ax_g.set_title("the smallest constraint value over time", fontsize=9)
    if len(runs) > 1:
        legend_outside(ax_g)
    ax_g.set_yscale("symlog", linthresh=G_LINEAR_RANGE)
    bottom, _top = ax_g.get_ylim()
    ax_g.set_ylim(bottom=min(bottom, -G_LINEAR_RANGE) if low_g < 0 else -G_LINEAR_RANGE)
    for ax, (lab, k, unit, col) in zip(ax_us, groups, strict=True):
        if bounds is not None:
            lo = np.unique(np.asarray(bounds[0], dtype=float)[col : col + k])
            hi = np.unique(np.asarray(bounds[1], dtype=float)[col : col + k])
            for y in (*lo, *hi):
                if np.isfinite(y):
                    ax.axhline(float(y), color="0.4", ls="--", lw=0.8, zorder=1)
        ax.set_ylabel(f"u [{unit}]" if unit else "u", fontsize=8)
        ax.set_title(f"{literal(lab)}: inputs" + (f" [{unit}]" if unit else ""), fontsize=9)
        ax.tick_params(labelsize=7)
    if ax_us:
        handles, labels = ax_us[0].get_legend_handles_labels()
        fig.legend(  # under the input panels, clear of the data
            handles,
            labels,
            loc="upper center",
            bbox_to_anchor=(0.5, 0.0),
            ncol=len(handles),
            fontsize=8,
            title="input components",
            title_fontsize=8,
        )
        for ax in ax_us[-2:]:
            ax.set_xlabel("t [s]")
    else:
        ax_g.set_xlabel("t [s]")
    head = f"{literal(spec_name)}: " if spec_name is not None else ""
    fig.suptitle(
        head
        + "product closed loop, "
        + ", ".join(literal(r.controller) for r in runs)
        + ("" if bounds is not None else " (no input bounds)")
    )
    save_figure(fig, path, dpi=100, bbox_inches="tight")
    return fig


def plot_product_motion_3d(
    runs: Sequence[SimResult],
    path: Path,
    man: Manifold,
    *,
    constraints: Any = None,
    spec_name: str | None = None,
) -> Any:
    """Every body with a position in one 3-D scene (equal aspect; o start, s end, x its final
    reference), with each rigid body's frame (three short axes, red/green/blue = body x/y/z)
    drawn every few seconds along its path, and each one-body constraint on a body's position
    drawn from its shape's picture (keep-out balls, cylinders, planes, ellipsoids; a moving one
    at several times, fading in with time); written to ``path``.

    Parameters
    ----------
    runs
        The runs, overlaid (one line style per controller).
    path
        The PNG written.
    man
        The product manifold the runs were simulated with.
    constraints
        Their constraint set (None: no constraint is drawn). Only constraints whose picture is
        in world positions are drawn: those of a body (or a body's part) whose configuration is
        its position (an R3 body, an SE3 body's ``position``); a pendulum's or an attitude's
        constraints and separations are not (the timeseries figure has the separations).
    spec_name
        The spec's name, drawn as written.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (saved and closed).
    """
    with plain_text():
        return _motion(runs, Path(path), man, constraints, spec_name)


def _world_blocks(man: Manifold, cs: Any) -> list[Any]:
    """The blocks of ``cs`` whose pictures are drawn in world positions: through the
    :class:`~geocbf_spec.shapes.product.OnBody` lifts, the shape's manifold has a free position
    of scale 1 (its configuration is the position: R3, an SE3 body's position part)."""
    out = []
    for blk in getattr(cs, "blocks", ()):
        m, shape = man, blk.shape
        while isinstance(shape, OnBody) and isinstance(m, ProductManifold):
            m, shape = m.body_manifolds[shape.body], shape.inner
        if isinstance(m, ProductManifold):
            continue  # a shape of a whole product (separation)
        part = m.position_part()
        if part is not None and part[2] and part[1] == 1.0 and tuple(m.point_shape) == (3,):
            out.append(blk)
    return out


def world_constraints(man: Manifold, cs: Any) -> Any:
    """The part of the constraint set ``cs`` drawn in world positions (``names``, ``blocks``:
    the blocks of one body whose configuration is its position, see
    :func:`plot_product_motion_3d`), for the pictures of :mod:`geocbf_spec.plots`."""
    return SimpleNamespace(names=tuple(cs.names), blocks=tuple(_world_blocks(man, cs)))


@dataclass(frozen=True)
class BodyTrack:
    """One positioned body along a run: its ``name``, ``color`` (as in the figures),
    ``position (N, 3)`` and body ``frames (N, 3, 3)`` (None: no frame drawn)."""

    name: str
    color: Any
    position: np.ndarray
    frames: np.ndarray | None


def body_tracks(man: Manifold, q: Any) -> list[BodyTrack]:
    """The bodies of ``man`` that have a position, along the recorded points ``q (N, P)``."""
    bodies = _bodies(man)
    colors = _palette(bodies)
    q = np.asarray(q, dtype=float).reshape(np.shape(q)[0], -1)
    out = []
    for b, (nm, bm, psl, _usl) in enumerate(bodies):
        p = _position(bm, q, psl)
        if p is None:
            continue
        out.append(BodyTrack(nm, colors[b % len(colors)], p, _frames(bm, q[..., psl])))
    return out


def _motion(
    runs: Sequence[SimResult], path: Path, man: Manifold, cs: Any, spec_name: str | None
) -> Any:
    bodies = _bodies(man)
    fig = plt.figure(figsize=(10, 8))
    ax = fig.add_subplot(111, projection="3d")
    colors = _palette(bodies)
    pts: list[np.ndarray] = []
    frames: list[tuple[np.ndarray, np.ndarray]] = []
    drawn = 0
    every = 0.0
    for ri, r in enumerate(runs):
        ls = _STYLES[ri % len(_STYLES)]
        q = np.asarray(r.q, dtype=float).reshape(len(r.t), -1)
        qr = np.asarray(r.q_ref, dtype=float).reshape(len(r.t), -1)
        for b, (nm, bm, psl, _usl) in enumerate(bodies):
            p = _position(bm, q, psl)
            if p is None or not len(p):
                continue
            drawn += 1
            c = colors[b % len(colors)]
            ax.plot(
                p[:, 0], p[:, 1], p[:, 2], ls=ls, color=c, lw=1.3, label=None if ri else literal(nm)
            )
            ax.scatter(*p[0], color=c, marker="o", s=25)
            ax.scatter(*p[-1], color=c, marker="s", s=25)
            pr = _position(bm, qr, psl)
            if pr is not None and ri == 0:
                ax.scatter(*pr[-1], color=c, marker="x", s=40)
                pts.append(pr)
            pts.append(p)
            R = _frames(bm, np.asarray(q, dtype=float)[..., psl])
            if R is not None:
                t = np.asarray(r.t, dtype=float)
                span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
                every = max(span / FRAMES_PER_RUN, 1e-12)
                ks = sorted(
                    {int(np.searchsorted(t, t[0] + every * m)) for m in range(FRAMES_PER_RUN + 1)}
                    - {len(t)}
                )
                for k in ks:
                    frames.append((p[k], R[k]))
    if pts:
        allp = np.concatenate(pts)
        allp = allp[np.isfinite(allp).all(axis=1)]
    else:
        allp = np.zeros((0, 3))
    world = _world_blocks(man, cs) if cs is not None else []
    shape_handles: list[Any] = []
    if world and len(allp):  # the constraints near the paths, in the scene box of plots.py
        scene, shape_handles = draw_constraint_scene(
            ax, man, world_constraints(man, cs), runs, allp
        )
        set_scene_limits(ax, scene)
        half = 0.5 * float(np.max(scene.hi - scene.lo))
    elif len(allp):
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        mid = 0.5 * (lo + hi)
        half = max(0.5 * float((hi - lo).max()), 1e-3) * 1.08
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
    if len(allp):
        length = FRAME_AXIS_FRACTION * 2 * half
        for pos, R in frames:
            for a in range(3):
                e = pos + length * R[:, a]
                ax.plot(
                    [pos[0], e[0]], [pos[1], e[1]], [pos[2], e[2]], color=_AXIS_COLORS[a], lw=1.2
                )
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=MOTION_ELEVATION_DEG, azim=-60)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    if len(runs) > 1:  # colours name bodies, line styles controllers
        for ri, r in enumerate(runs):
            ax.plot([], [], ls=_STYLES[ri % len(_STYLES)], color="0.3", label=literal(r.controller))
    if frames:
        for a, nm in enumerate(("body x", "body y", "body z")):
            ax.plot([], [], color=_AXIS_COLORS[a], label=f"frame: {nm}")
    if drawn:
        ax.plot([], [], "o", color="0.3", label="start")
        ax.plot([], [], "s", color="0.3", label="end")
        ax.plot([], [], "x", color="0.3", label="final reference")
    else:
        ax.text2D(0.5, 0.5, "no body has a position", ha="center", transform=ax.transAxes)
    handles, labels = ax.get_legend_handles_labels()
    handles += shape_handles
    labels += [h.get_label() for h in shape_handles]
    if handles:
        ax.legend(
            handles,
            labels,
            loc="upper left",
            bbox_to_anchor=(1.05, 1.0),
            fontsize=8,
            ncol=1 if len(handles) <= 20 else 2,
        )
    head = f"{literal(spec_name)}: " if spec_name is not None else ""
    ax.set_title(
        head
        + "motion (o start, s end"
        + (f", body frames every {every:.3g} s" if frames else "")
        + ")"
    )
    save_figure(fig, path, dpi=100, bbox_inches="tight")
    return fig


def plot_product_all(
    runs: Sequence[SimResult],
    out: Path,
    spec: Any,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Path]:
    """Write ``timeseries.png`` and ``motion3d.png`` of product runs into ``out``.

    Parameters
    ----------
    runs
        The runs of ``spec`` (one per controller kind).
    out
        The folder written into (made if missing).
    spec
        The :class:`~geocbf_spec.spec.product.ProductSpec` (its manifold and constraints are
        built by :func:`geocbf_spec.products.build_product`).
    bounds
        The stacked input box (:func:`geocbf_spec.products.product_input_bounds`) or None.

    Returns
    -------
    list of Path
        The files written.
    """
    from .products import build_product

    ctrl, _q0, _v0 = build_product(spec)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "timeseries.png", folder / "motion3d.png"]
    plot_product_timeseries(
        runs, paths[0], ctrl.manifold, ctrl.constraints, bounds, spec_name=spec.name
    )
    plot_product_motion_3d(
        runs, paths[1], ctrl.manifold, constraints=ctrl.constraints, spec_name=spec.name
    )
    return paths
