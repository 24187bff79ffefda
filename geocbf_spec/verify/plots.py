"""Figures of a ``geocbf verify --out DIR`` run (issue 15 item 6), generic over manifolds, shapes.

* ``verify_margins.png`` -- one panel per check that has a sampled distribution: the exact margin
  at the sampled states of C (feasibility; a symmetric-log axis with 0 marked, the counts in the
  title) with, below it, each constraint's row margin on its own (``max_u a_i . u + b_i`` over
  the input box: which row is tight); each constraint's ``|phi0_i|`` at the drawn states of K
  on a log axis (singular_set: the near-D tail), with the thresholds tau of the report marked;
  and the Lipschitz audit's largest and median ratios against the radius (from the report).
* ``verify_states.png`` -- the counterexamples of every check, the lowest-margin sampled states
  and, after ``--certify``, the centres of the largest undecided cells, drawn on the manifold with
  every constraint's picture: on the unit sphere for unit-vector points (S2), the body axes
  ``R e_k`` on the unit sphere for attitudes (SO3), and three planar slices through the worst
  state for vector points in a box (R3), each with every constraint's zero level ``g_i = 0`` on
  the slice (the shapes' ``values``: no shape is named here).

The sampled margins are *recomputed* from the report's settings: the same seed gives the same
sampling sequence (:mod:`.sampling`), so the first ``MAX_PLOT_STATES`` indices are the states
the feasibility check drew first, with their exact margins; the counterexamples, the falsified
states and the certify cells are read from the report. What is drawn depends on the manifold
registry's ``point_form`` and ``unit_points`` and on each shape's ``picture``, never on a name.

Untrusted text (spec and constraint names) is drawn literally (:func:`geocbf_spec.plots.literal`:
no mathtext, no TeX).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..manifolds import entry as manifold_entry
from ..plots import (
    MAX_LEGEND_ROWS,
    draw_3d,
    legend_outside,
    literal,
    plain_text,
    save_figure,
    sphere_wire,
)
from .context import VerifyContext

Array = NDArray[Any]
"""Any numpy array."""

__all__ = ["LOWEST_SHOWN", "MAX_PLOT_STATES", "save_verify_plots"]

MAX_PLOT_STATES = 20000
"""Sampled states whose margins the histograms show (the first indices of the run's sequence)."""
LOWEST_SHOWN = 20
"""Lowest-margin sampled states drawn on the manifold."""
SLICE_GRID = 161
"""Grid points per direction of an R3 slice's constraint levels."""
PICTURE_ALPHA = 0.5
"""Opacity scale of the constraints' pictures (the states stay visible over a shaded region)."""
HIST_BINS = 60
"""Bins of a histogram."""

_KINDS = {
    "counterexample": ("tab:red", "X", 80),
    "lowest": ("tab:orange", "o", 22),
    "refuted": ("darkred", "P", 80),
    "undecided": ("tab:purple", "D", 40),
    "initial": ("k", "*", 120),
}
"""Colour, marker and marker area of each kind of drawn state."""


def save_verify_plots(spec: Any, data: dict[str, Any], folder: Path) -> list[tuple[Path, str]]:
    """Write the verify figures of the report ``data`` of ``spec`` into ``folder``.

    Parameters
    ----------
    spec
        The validated spec that was verified (a campaign's merged spec).
    data
        The report's JSON data (:attr:`~geocbf_spec.verify.VerifyReport.data`).
    folder
        Where the PNGs go (the run's staging folder).

    Returns
    -------
    list of (path, caption)
        The figures written, with what each shows (for ``index.html``).
    """
    folder = Path(folder)
    ctx = VerifyContext(spec, int(data["settings"]["seed"]))
    n = int(min(MAX_PLOT_STATES, max(1, int(data["domain"]["drawn"]))))
    sample = _sample(ctx, n)
    out: list[tuple[Path, str]] = []
    with plain_text():
        p = folder / "verify_margins.png"
        _margins_figure(ctx, data, sample, p)
        out.append(
            (
                p,
                f"exact margin of the first {sample['n_in_c']} sampled states of C, each "
                "constraint's row margin on its own, |phi0_i| over K, Lipschitz ratios by radius",
            )
        )
        p = folder / "verify_states.png"
        _states_figure(ctx, data, sample, p)
        out.append((p, "counterexamples, lowest-margin states and undecided cells on the manifold"))
    return out


# ------------------------------------------------------------------------------------ data
def _sample(ctx: VerifyContext, n: int) -> dict[str, Any]:
    """The first ``n`` states of the run's sequence: margins and multipliers in C, ``|phi0_i|``
    over K (the same indices mapped without the proposal, as the report's near-D figures)."""
    idx = np.arange(n, dtype=np.int64)
    q, v, t = ctx.domain.timed_states(idx)
    an = ctx.analyse(q, v, t, only_in_c=True)
    inc = an.in_c
    plain = dataclasses.replace(ctx.domain, proposal=None)
    qk, vk, tk = plain.timed_states(idx)
    phi0_k = np.linalg.norm(ctx.rows(qk, vk, tk).phi0, axis=-1)
    m = an.margin.margin[inc]
    a, b = ctx.scaled(an.rows)
    alone = b + np.maximum(a * ctx.lo, a * ctx.hi).sum(axis=-1)  # each row's margin on its own
    order = np.argsort(m, kind="stable")[: min(LOWEST_SHOWN, int(np.isfinite(m).sum()))]
    tt = t[inc] if np.ndim(t) else np.zeros(int(inc.sum()))
    return {
        "n": n,
        "n_in_c": int(inc.sum()),
        "margin": m,
        "alone": alone[inc],
        "phi0_k": phi0_k,
        "low_q": q[inc][order],
        "low_m": m[order],
        "low_t": tt[order],
    }


def _symlog_edges(x: Array, bins: int) -> tuple[Array, float]:
    """Histogram edges even on a symmetric-log scale, and its linear threshold (the order of
    magnitude of the smallest nonzero |x| that matters: its 1 % quantile)."""
    ax = np.abs(x[np.isfinite(x)])
    nz = ax[ax > 0]
    lt = 10.0 ** math.floor(math.log10(float(np.quantile(nz, 0.01)))) if nz.size else 1.0
    lt = max(lt, 1e-12)

    def fwd(y: Array) -> Array:
        return np.sign(y) * np.log10(1.0 + np.abs(y) / lt)

    def inv(z: Array) -> Array:
        return np.sign(z) * lt * (10.0 ** np.abs(z) - 1.0)

    lo = float(np.min(x)) if x.size else -1.0
    hi = float(np.max(x)) if x.size else 1.0
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    if hi - lo <= 0:
        hi = lo + 1.0
    z = np.linspace(float(fwd(np.array(lo))), float(fwd(np.array(hi))), bins + 1)
    edges = inv(z)
    edges[0], edges[-1] = lo, hi
    return np.unique(edges), lt


def _names(ctx: VerifyContext) -> list[str]:
    return [literal(nm) for nm in ctx.constraints.names]


def _capped(labels: list[str]) -> list[int]:
    """Indices drawn with a legend entry (at most :data:`MAX_LEGEND_ROWS`)."""
    return list(range(min(len(labels), MAX_LEGEND_ROWS)))


# ---------------------------------------------------------------------------------- margins
def _margins_figure(
    ctx: VerifyContext, data: dict[str, Any], s: dict[str, Any], path: Path
) -> None:
    import matplotlib.pyplot as plt

    names = _names(ctx)
    l = len(names)
    m = s["margin"][np.isfinite(s["margin"])]  # +inf: no constraint rows at all
    lip = [r for r in data.get("lipschitz", {}).get("per_rho") or [] if r.get("max_ratio")]
    rows = (3 if l else 1) + bool(lip)
    fig, axes = plt.subplots(rows, 1, figsize=(9.0, 3.5 * rows), squeeze=False)
    ax = axes[0, 0]
    neg = int((m < 0).sum())
    if not l:
        ax.set_title("feasibility: no constraint rows (the margin is +inf)", fontsize=9)
    elif m.size:
        edges, lt = _symlog_edges(m, HIST_BINS)
        ax.hist(m[m >= 0], bins=edges, color="tab:green", label=f"margin >= 0 ({m.size - neg})")
        if neg:
            ax.hist(m[m < 0], bins=edges, color="tab:red", label=f"margin < 0 ({neg})")
        ax.set_xscale("symlog", linthresh=lt)
        ax.set_yscale("log")
        ax.axvline(0.0, color="k", lw=1.2, label="0 (infeasible to the left)")
        ces = _counterexamples(data)
        if ces:  # re-checked counterexamples (found by sampling, falsification or on D)
            worst = min(float(c["margin"]) for c in ces)
            ax.axvline(worst, color="tab:red", lw=1.2, ls="--",
                       label=f"worst counterexample {worst:.4g} ({len(ces)} in all)")  # fmt: skip
            lo_x = min(ax.get_xlim()[0], 2.0 * worst)
            ax.set_xlim(lo_x, ax.get_xlim()[1])
        ax.set_title(
            f"feasibility: exact margin, {m.size} states of C of the first {s['n']} drawn "
            f"(min {float(m.min()):.4g}; {neg} < 0)",
            fontsize=9,
        )
        legend_outside(ax)
    else:
        ax.set_title(f"feasibility: none of the first {s['n']} drawn states is in C", fontsize=9)
        ax.text(0.5, 0.5, "nothing to show", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("exact margin (input units of the unit-scaled rows; symmetric log)")
    ax.set_ylabel("states (log)")
    if l:
        ax = axes[1, 0]
        shown = _capped(names)
        al = s["alone"]
        fin = al[np.isfinite(al)]
        if fin.size:
            e2, lt2 = _symlog_edges(fin, HIST_BINS)
            for i in range(l):
                col = al[:, i][np.isfinite(al[:, i])]
                if not col.size:
                    continue
                bad = int((col < 0).sum())
                lab = f"{names[i]} (min {float(col.min()):.3g}; {bad} < 0)"
                ax.hist(col, bins=e2, histtype="step", lw=1.4, label=lab if i in shown else None)
            ax.set_xscale("symlog", linthresh=lt2)
            ax.set_yscale("log")
            ax.axvline(0.0, color="k", lw=1.2)
            legend_outside(ax)
        ax.set_title(
            "feasibility per constraint: the margin of its row alone, max over the input box of "
            "a_i . u + b_i (< 0: that row alone is infeasible)",
            fontsize=9,
        )
        ax.set_xlabel("row margin (symmetric log)")
        ax.set_ylabel("states (log)")
        ax = axes[2, 0]
        ph = s["phi0_k"]
        pos = ph[ph > 0]
        if pos.size:
            e = np.geomspace(float(pos.min()), float(pos.max()) * 1.0001 + 1e-300, HIST_BINS + 1)
            for i in range(l):
                col = ph[:, i]
                tag = f"{names[i]} (min {float(col.min()):.3g})" if i in shown else None
                ax.hist(col[col > 0], bins=e, histtype="step", lw=1.4, label=tag)
            ax.set_xscale("log")
            ax.set_yscale("log")
            taus = [n.get("tau") for n in data.get("singular_set", {}).get("near_D", [])[:1]]
            for tau in taus[0] if taus and taus[0] else []:
                ax.axvline(float(tau), color="gray", lw=0.6, ls=":")
            legend_outside(ax)
        ax.set_title(
            f"singular_set: |phi0_i| at the first {s['n']} drawn states of K (dotted: the tau "
            "of the near-D fractions)",
            fontsize=9,
        )
        ax.set_xlabel("|phi0_i| (log)")
        ax.set_ylabel("states (log)")
    if lip:
        _lipschitz_panel(axes[-1, 0], data["lipschitz"], lip)
    fig.suptitle(f"{literal(data['spec']['name'])}: verify margins", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=100, bbox_inches="tight")


def _lipschitz_panel(ax: Any, block: dict[str, Any], per_rho: list[dict[str, Any]]) -> None:
    """The Lipschitz audit's largest and median ratio ``|du| / d`` against the radius (log-log:
    a Lipschitz law stays flat as rho shrinks, a jump grows like 1/rho)."""
    rho = np.array([float(r["rho"]) for r in per_rho])
    mx = np.array([float(r["max_ratio"]) for r in per_rho])
    med = np.array([np.nan if r.get("median_ratio") is None else float(r["median_ratio"])
                    for r in per_rho])  # fmt: skip
    ax.loglog(rho, mx, "o-", color="tab:blue", label="largest ratio")
    ok = np.isfinite(med) & (med > 0)
    if ok.any():
        ax.loglog(rho[ok], med[ok], "s--", color="tab:gray", label="median ratio")
    if len(rho) > 1:  # a pure jump: ratio ~ C / rho, through the largest point at the largest rho
        i = int(np.argmax(rho))
        ax.loglog(rho, mx[i] * rho[i] / rho, ":", color="tab:red", lw=1, label="slope -1 (a jump)")
    slope = block.get("slope")
    what = f"slope {float(slope):.3g}" if isinstance(slope, int | float) else "no slope"
    ax.set_title(
        f"lipschitz: |u(x') - u(x)| / d(x, x') by radius ({what}; {block.get('status', '')})",
        fontsize=9,
    )
    ax.set_xlabel("perturbation radius rho (log)")
    ax.set_ylabel("ratio (log)")
    legend_outside(ax)


# ----------------------------------------------------------------------------------- states
def _counterexamples(data: dict[str, Any]) -> list[dict[str, Any]]:
    """Every check's re-checked counterexamples (distinct states, worst first)."""
    fe = data.get("feasibility", {})
    found = [
        *fe.get("counterexamples", []),
        *(fe.get("falsification") or {}).get("counterexamples", []),
        *data.get("singular_set", {}).get("counterexamples", []),
    ]
    seen, out = set(), []
    for ce in sorted(found, key=lambda c: float(c.get("margin", 0.0))):
        key = (repr(ce.get("q")), repr(ce.get("v")), repr(ce.get("t")))
        if key not in seen:
            seen.add(key)
            out.append(ce)
    return out


def _refuted(ce: dict[str, Any]) -> bool:
    """The counterexample is the re-checked centre of a refuted ``--certify`` cell."""
    return "refuted certify cell" in str(ce.get("where", ""))


def _states(
    ctx: VerifyContext, data: dict[str, Any], s: dict[str, Any]
) -> list[tuple[str, Array, str]]:
    """``(kind, configurations (m, *point_shape), legend label)`` of what is drawn."""
    shape = tuple(ctx.manifold.point_shape)
    out: list[tuple[str, Array, str]] = []
    every = _counterexamples(data)
    for kind, ces, what in (
        ("counterexample", [c for c in every if not _refuted(c)], "counterexamples"),
        ("refuted", [c for c in every if _refuted(c)], "centres of refuted certify cells"),
    ):
        if ces:
            q = np.array([np.asarray(c["q"], dtype=float) for c in ces]).reshape(-1, *shape)
            lo = min(float(c["margin"]) for c in ces)
            out.append((kind, q, f"{what} ({len(ces)}; min margin {lo:.4g})"))
    if len(s["low_q"]):
        lab = (
            f"lowest-margin sampled states ({len(s['low_q'])}; "
            f"{float(s['low_m'][0]):.4g}..{float(s['low_m'][-1]):.4g})"
        )
        out.append(("lowest", s["low_q"], lab))
    bb = data.get("certificate", {}).get("branch_and_bound") or {}
    cells = bb.get("largest_undecided") or []
    if cells:
        q = np.array([np.asarray(c["q"], dtype=float) for c in cells]).reshape(-1, *shape)
        vol = sum(float(c["volume"]) for c in cells)
        out.append(
            ("undecided", q, f"largest undecided certify cells ({len(cells)}; volume {vol:.3g})")
        )
    from ..build import initial_state

    q0 = np.asarray(initial_state(ctx.spec)[0], dtype=float)
    out.append(("initial", q0.reshape(1, *shape), "initial state"))
    return out


def _worst_t(data: dict[str, Any], s: dict[str, Any]) -> float:
    ces = _counterexamples(data)
    if ces:
        return float(ces[0].get("t", 0.0))
    return float(s["low_t"][0]) if len(s["low_t"]) else 0.0


def _states_figure(ctx: VerifyContext, data: dict[str, Any], s: dict[str, Any], path: Path) -> None:
    import matplotlib.pyplot as plt

    ent = manifold_entry(ctx.manifold)
    states = _states(ctx, data, s)
    t = _worst_t(data, s) if ctx.moving else 0.0
    title = f"{literal(data['spec']['name'])}: verify states (verdict {data['verdict']})"
    if ent.point_form == "rotation" or ent.unit_points:
        fig = plt.figure(figsize=(11.0, 8.0))
        ax = fig.add_subplot(projection="3d")
        sphere_wire(ax, np.zeros(3), 1.0, "gray")
        handles: list[Any] = []
        traced: set[str] = set()
        for pic in scene_pictures(ctx, t):
            handles += draw_3d(ax, pic, ctx.moving, PICTURE_ALPHA, None, [], traced)
        handles += _sphere_states(ax, ent.point_form == "rotation", states)
        for setlim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
            setlim(-1.05, 1.05)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        where = "body axes R e_1, R e_2, R e_3 (o, ^, s)" if ent.point_form == "rotation" else ""
        ax.set_title(f"on the unit sphere{': ' + where if where else ''}", fontsize=9)
        legend_outside(ax, handles)
    else:
        fig = _slices(ctx, states, t)
    fig.suptitle(title, fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=100, bbox_inches="tight")


def scene_pictures(ctx: VerifyContext, t: float) -> list[Any]:
    cs = ctx.constraints
    names = tuple(cs.names)
    out: list[tuple[int, Any]] = []
    for blk in cs.blocks:
        sub = tuple(names[i] for i in blk.index)
        for j, pic in enumerate(blk.shape.picture(ctx.manifold, float(t), sub)):
            out.append((int(blk.index[j]), pic))
    out.sort(key=lambda x: x[0])
    return [p for _i, p in out]


def _sphere_states(ax: Any, attitudes: bool, states: list[tuple[str, Array, str]]) -> list[Any]:
    """Draw unit-vector points of every kind (colour and marker by kind), or each attitude's
    three body axes ``R e_k`` (colour by kind, marker by axis: o, ^, s)."""
    from matplotlib.lines import Line2D

    handles: list[Any] = []
    axis_marks = "o^s"
    for kind, q, label in states:
        col, mk, size = _KINDS[kind]
        if attitudes:
            for k, amk in enumerate(axis_marks):
                ax.scatter(*q[:, :, k].T, color=col, marker=amk, s=size, depthshade=False,
                           edgecolors="k", linewidths=0.3)  # fmt: skip
            handles.append(Line2D([], [], ls="", marker="o", color=col, mec="k", label=label))
        else:
            ax.scatter(*q.T, color=col, marker=mk, s=size, depthshade=False, edgecolors="k",
                       linewidths=0.3)  # fmt: skip
            handles.append(Line2D([], [], ls="", marker=mk, color=col, mec="k", label=label))
    if attitudes:
        for k, amk in enumerate(axis_marks):
            handles.append(
                Line2D([], [], ls="", marker=amk, color="w", mec="k", label=f"body axis {k + 1}")
            )
    return handles


def _slices(ctx: VerifyContext, states: list[tuple[str, Array, str]], t: float) -> Any:
    """Three coordinate-plane slices of the position box through the worst state, with every
    constraint's zero level and forbidden side on the slice."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    man = ctx.manifold
    box = ctx.domain.box
    pts = np.concatenate([q.reshape(len(q), -1) for _k, q, _l in states]) if states else None
    if box is None:  # a vector manifold without a box: the drawn states' extent
        base = pts if pts is not None and len(pts) else np.zeros((1, 3))
        lo, hi = base.min(axis=0) - 1.0, base.max(axis=0) + 1.0
    else:
        lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
    worst = next((q.reshape(len(q), -1)[0] for k, q, _l in states if k != "initial"), None)
    through = 0.5 * (lo + hi) if worst is None else worst
    names = _names(ctx)
    fig, axes = plt.subplots(1, 3, figsize=(17.0, 5.6))
    cmap = plt.get_cmap("tab10")
    axis_names = "xyz"
    legend: list[Any] = []
    for k, (a, dims) in enumerate(zip(axes, ((0, 1), (0, 2), (1, 2)), strict=True)):
        third = 3 - dims[0] - dims[1]
        xs = np.linspace(lo[dims[0]], hi[dims[0]], SLICE_GRID)
        ys = np.linspace(lo[dims[1]], hi[dims[1]], SLICE_GRID)
        X, Y = np.meshgrid(xs, ys)
        Q = np.empty((*X.shape, 3))
        Q[..., dims[0]], Q[..., dims[1]], Q[..., third] = X, Y, through[third]
        flat = Q.reshape(-1, 3)
        for blk in ctx.constraints.blocks:
            if blk.shape.relative_degree != 2:
                continue  # a velocity limit has no configuration level
            g = np.asarray(blk.shape.values(man, ctx.times(t), flat)).reshape(*X.shape, -1)
            for j, i in enumerate(blk.index):
                rgba = cmap(int(i) % 10)
                gi = g[..., j]
                if (gi < 0).any():
                    a.contourf(X, Y, gi, levels=[-np.inf, 0.0], colors=[rgba], alpha=0.12)
                if gi.min() < 0 < gi.max():
                    a.contour(X, Y, gi, levels=[0.0], colors=[rgba], linewidths=1.4)
                if k == 0 and int(i) < MAX_LEGEND_ROWS:
                    legend.append(Line2D([], [], color=rgba, lw=1.4, label=f"{names[i]}: g = 0"))
        for kind, q, label in states:
            col, mk, size = _KINDS[kind]
            p = q.reshape(len(q), -1)
            a.scatter(p[:, dims[0]], p[:, dims[1]], color=col, marker=mk, s=size,
                      edgecolors="k", linewidths=0.3, zorder=3)  # fmt: skip
            if k == 0:
                legend.append(Line2D([], [], ls="", marker=mk, color=col, mec="k", label=label))
        a.set_xlim(lo[dims[0]], hi[dims[0]])
        a.set_ylim(lo[dims[1]], hi[dims[1]])
        a.set_aspect("equal", adjustable="box")
        a.set_xlabel(axis_names[dims[0]])
        a.set_ylabel(axis_names[dims[1]])
        a.set_title(
            f"slice {axis_names[third]} = {through[third]:.4g} (shaded: g_i < 0; all states "
            "projected)",
            fontsize=8,
        )
    legend_outside(axes[-1], legend)
    fig.tight_layout()
    return fig
