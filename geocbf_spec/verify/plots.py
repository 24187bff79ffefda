"""Figures of a ``geocbf verify --out DIR`` run (issue 15 item 6), generic over manifolds, shapes.

* ``verify_margins.png`` -- one panel per check that has a sampled distribution: the exact margin
  at the sampled states of C (feasibility; a symmetric-log axis with 0 marked, the counts in the
  title) with, below it, each constraint's row margin on its own (``max_u a_i . u + b_i`` over
  the input box: which row is tight); each constraint's ``|phi0_i|`` at the drawn states of K
  on a log axis (singular_set: the near-D tail), with the thresholds tau of the report marked;
  and the Lipschitz audit's largest and median ratios against the radius (from the report).
* ``verify_states.png`` -- the counterexamples of every check, the lowest-margin sampled states
  and, after ``--certify``, the largest undecided cells (their centres, and their boxes: the
  position part of each cell's chart box mapped through the chart, :func:`cell_edges`), drawn on
  the manifold with every constraint's picture: on the unit sphere for unit-vector points (S2;
  a cell is a curved quadrilateral), the body axes ``R e_k`` on the unit sphere for attitudes
  (SO3), and three planar slices through the worst state for vector points in a box (R3; a cell
  is its rectangle in each slice), each with every constraint's zero level ``g_i = 0`` on the
  slice (the shapes' ``values``: no shape is named here).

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
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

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

if TYPE_CHECKING:
    from .product import ProductVerifyContext

Array = NDArray[Any]
"""Any numpy array."""

__all__ = [
    "LOWEST_SHOWN",
    "MAX_CELLS_DRAWN",
    "MAX_PARTS_DRAWN",
    "MAX_PLOT_STATES",
    "body_parts",
    "cell_box",
    "cell_edges",
    "on_sphere",
    "position_coordinates",
    "product_sample",
    "save_product_verify_plots",
    "save_verify_plots",
    "slice_panels",
    "sphere_panel",
]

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
MAX_CELLS_DRAWN = 5
"""Undecided certify cells drawn as boxes (the largest first; the legend says how many of all)."""
CELL_EDGE_SAMPLES = 24
"""Points per edge of a drawn cell (its edges are curves on a curved chart)."""
CELL_CHART_TOL = 1e-9
"""Largest distance between a cell's recorded centre and the chart point found for it."""
CELL_CHART_STEPS = 50
"""Gauss-Newton steps that find a cell's chart coordinates from its recorded centre."""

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
        _margins_figure(ctx, data, sample, p, data["spec"]["name"])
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
    plain = dataclasses.replace(ctx.domain, proposal=None)
    qk, vk, tk = plain.timed_states(idx)
    phi0_k = np.linalg.norm(ctx.rows(qk, vk, tk).phi0, axis=-1)
    return {**_margins_at(ctx, q, v, t), "n": n, "phi0_k": phi0_k}


def _margins_at(
    ctx: VerifyContext, q: Array, v: Array, t: Any, margin: Array | None = None
) -> dict[str, Any]:
    """The exact margins of the states ``(q, v, t)`` that are in C, each row's margin on its
    own and the lowest-margin states (any context: one body or a product). ``margin``: the
    states are all in C and these are their exact margins (not computed again)."""
    if margin is None:
        an = ctx.analyse(q, v, t, only_in_c=True)
        inc, rows = an.in_c, an.rows
        m = an.margin.margin[inc]
    else:
        rows = ctx.rows(q, v, t)
        inc, m = np.ones(len(q), dtype=bool), np.asarray(margin, dtype=float)
    a, b = ctx.scaled(rows)
    alone = b + np.maximum(a * ctx.lo, a * ctx.hi).sum(axis=-1)  # each row's margin on its own
    order = np.argsort(m, kind="stable")[: min(LOWEST_SHOWN, int(np.isfinite(m).sum()))]
    tt = np.broadcast_to(np.asarray(t, dtype=float), inc.shape)[inc]
    return {
        "n_in_c": int(inc.sum()),
        "margin": m,
        "alone": alone[inc],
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
    ctx: VerifyContext, data: dict[str, Any], s: dict[str, Any], path: Path, name: str
) -> None:
    """The margins figure (module doc); ``s["phi0_k"]`` None: no near-D panel."""
    import matplotlib.pyplot as plt

    names = _names(ctx)
    l = len(names)
    m = s["margin"][np.isfinite(s["margin"])]  # +inf: no constraint rows at all
    lip = [r for r in data.get("lipschitz", {}).get("per_rho") or [] if r.get("max_ratio")]
    near_d = s.get("phi0_k") is not None
    drawn = s.get("drawn_note") or f"first {s['n']} drawn"
    rows = (1 + (1 + near_d if l else 0)) + bool(lip)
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
            f"feasibility: exact margin, {m.size} states of C of the {drawn} "
            f"(min {float(m.min()):.4g}; {neg} < 0)",
            fontsize=9,
        )
        legend_outside(ax)
    else:
        ax.set_title(f"feasibility: none of the {drawn} states is in C", fontsize=9)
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
    if l and near_d:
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
    fig.suptitle(f"{literal(name)}: verify margins", fontsize=11)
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


# ----------------------------------------------------------------------------- certify cells
def position_coordinates(chart: Any) -> list[int]:
    """The coordinates of a certify chart (:class:`~.certify.Chart`) that the configuration
    ``q`` depends on, its position part: each coordinate is moved at three points of the chart's
    box and kept when ``q`` changes (the chart map decides; no chart is named here)."""
    lo, hi = np.asarray(chart.lo, dtype=float), np.asarray(chart.hi, dtype=float)
    pts = lo + (hi - lo) * np.array([[0.5], [0.3], [0.7]])  # (3, D), inside the box
    q0 = np.asarray(chart.state(pts)[0], dtype=float).reshape(len(pts), -1)
    out = []
    for j in range(lo.shape[0]):
        X = pts.copy()
        X[:, j] += 0.1 * (hi[j] - lo[j])
        q1 = np.asarray(chart.state(X)[0], dtype=float).reshape(len(pts), -1)
        if np.abs(q1 - q0).max() > 0.0:
            out.append(j)
    return out


def cell_box(chart: Any, cell: dict[str, Any]) -> tuple[Array, Array] | None:
    """The chart box ``(lo, hi)`` of a certify cell of the report (``largest_undecided``: its
    chart, ``widths`` and centre ``q``), or None when no chart point maps to its centre.

    The report keeps a cell's centre on the manifold, not in the chart: the position
    coordinates (:func:`position_coordinates`) are found by Gauss-Newton on the chart map from
    the chart's centre, within the chart's box, to :data:`CELL_CHART_TOL`. The other coordinates
    (velocities, not drawn) are centred on the chart's centre. A cell that records its chart
    corner ``lo`` is taken as it is."""
    w = np.asarray(cell["widths"], dtype=float)
    clo, chi = np.asarray(chart.lo, dtype=float), np.asarray(chart.hi, dtype=float)
    if cell.get("lo") is not None:
        lo = np.asarray(cell["lo"], dtype=float)
        return lo, lo + w
    P = position_coordinates(chart)
    target = np.asarray(cell["q"], dtype=float).reshape(-1)
    x = 0.5 * (clo + chi)

    def q_at(xp: Array) -> Array:
        X = np.repeat(x[None], len(xp), axis=0)
        X[:, P] = xp
        return np.asarray(chart.state(X)[0], dtype=float).reshape(len(xp), -1)

    xp = x[P].copy()
    step = 1e-6 * (chi - clo)[P]
    for _ in range(CELL_CHART_STEPS):
        r = q_at(xp[None])[0] - target
        if np.linalg.norm(r) <= CELL_CHART_TOL:
            break
        E = np.diag(step)
        J = ((q_at(xp + E) - q_at(xp - E)) / (2.0 * step[:, None])).T  # (point size, |P|)
        xp = np.clip(xp + np.linalg.lstsq(J, -r, rcond=None)[0], clo[P], chi[P])
    if not np.linalg.norm(q_at(xp[None])[0] - target) <= CELL_CHART_TOL:
        return None
    c = x.copy()
    c[P] = xp
    return c - 0.5 * w, c + 0.5 * w


def cell_edges(chart: Any, lo: Array, hi: Array, n: int = CELL_EDGE_SAMPLES) -> list[Array]:
    """The edges of a cell's position part mapped onto the manifold: ``(n, *point)`` polylines.

    The position coordinates (:func:`position_coordinates`) span a box; each of its edges (one
    coordinate moving, the others at a corner) is sampled ``n`` times through the chart map,
    the other coordinates at the cell's centre. With two position coordinates (a surface chart)
    the four edges come in order around the rectangle, so their concatenation is the closed
    boundary of the curved quadrilateral; with three (a box in R^3) they are the box's 12
    edges, whose projection onto a coordinate plane is the box's rectangle there."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    P = position_coordinates(chart)
    c = 0.5 * (lo + hi)
    s = np.linspace(0.0, 1.0, int(n))
    runs: list[tuple[int, dict[int, float], bool]] = []  # (moving coordinate, corner, reversed)
    if len(P) == 2:
        a, b = P
        runs = [(a, {b: lo[b]}, False), (b, {a: hi[a]}, False),
                (a, {b: hi[b]}, True), (b, {a: lo[a]}, True)]  # fmt: skip
    else:
        for a in P:
            others = [j for j in P if j != a]
            for corner in range(2 ** len(others)):
                fixed = {j: (hi[j] if corner >> k & 1 else lo[j]) for k, j in enumerate(others)}
                runs.append((a, fixed, False))
    out = []
    for a, fixed, rev in runs:
        X = np.repeat(c[None], len(s), axis=0)
        for j, val in fixed.items():
            X[:, j] = val
        X[:, a] = lo[a] + (hi[a] - lo[a]) * (s[::-1] if rev else s)
        out.append(np.asarray(chart.state(X)[0], dtype=float))
    return out


def _cell_patches(ctx: VerifyContext, data: dict[str, Any]) -> tuple[list[list[Array]], str]:
    """The edges of the largest undecided certify cells (at most :data:`MAX_CELLS_DRAWN`, cells
    of the same position box drawn once) and their legend label."""
    bb = data.get("certificate", {}).get("branch_and_bound") or {}
    cells = sorted(bb.get("largest_undecided") or [], key=lambda c: -float(c["volume"]))
    if not cells:
        return [], ""
    from .certify import charts_for

    charts = charts_for(ctx)
    by_name = {} if isinstance(charts, str) else {c.name: c for c in charts}
    out: list[list[Array]] = []
    seen: set[tuple[Any, ...]] = set()
    drawn = 0
    for cell in cells[:MAX_CELLS_DRAWN]:
        chart = by_name.get(cell.get("chart"))
        box = None if chart is None else cell_box(chart, cell)
        if chart is None or box is None:
            continue
        drawn += 1
        P = position_coordinates(chart)
        key = (str(cell.get("chart")), *(round(float(x), 12) for x in (*box[0][P], *box[1][P])))
        if key in seen:
            continue
        seen.add(key)
        out.append(cell_edges(chart, *box))
    total = int((bb.get("counts") or {}).get("undecided", len(cells)))
    label = f"undecided certify cells as boxes: the {drawn} largest of {total}" + (
        f" ({len(out)} distinct position boxes)" if len(out) < drawn else ""
    )
    return out, label


def _states(
    ctx: VerifyContext,
    data: dict[str, Any],
    s: dict[str, Any],
    point: Callable[[Any], Array] | None = None,
    q0: Array | None = None,
) -> list[tuple[str, Array, str]]:
    """``(kind, configurations (m, *point_shape), legend label)`` of what is drawn; ``point``
    maps a report's ``q`` entry to a configuration (default: reshaped to the point shape; a
    product's per-body mapping is stacked), ``q0`` is the initial configuration (default: the
    spec's)."""
    shape = tuple(ctx.manifold.point_shape)
    if point is None:

        def point(x: Any) -> Array:
            return np.asarray(x, dtype=float).reshape(shape)

    out: list[tuple[str, Array, str]] = []
    every = _counterexamples(data)
    for kind, ces, what in (
        ("counterexample", [c for c in every if not _refuted(c)], "counterexamples"),
        ("refuted", [c for c in every if _refuted(c)], "centres of refuted certify cells"),
    ):
        if ces:
            q = np.array([point(c["q"]) for c in ces]).reshape(-1, *shape)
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
        lab = f"centres of the largest undecided certify cells ({len(cells)}; volume {vol:.3g})"
        out.append(("undecided", q, lab))
    if q0 is None:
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

    states = _states(ctx, data, s)
    patches, patch_label = _cell_patches(ctx, data)
    t = _worst_t(data, s) if ctx.moving else 0.0
    title = f"{literal(data['spec']['name'])}: verify states (verdict {data['verdict']})"
    blocks = [(blk.shape, np.asarray(blk.index)) for blk in ctx.constraints.blocks]
    names = _names(ctx)
    if on_sphere(ctx.manifold):
        fig = plt.figure(figsize=(11.0, 8.0))
        ax = fig.add_subplot(projection="3d")
        sphere_panel(ax, ctx.manifold, blocks, names, t, ctx.moving, states, patches, patch_label)
    else:
        fig, axes = plt.subplots(1, 3, figsize=(17.0, 5.6))
        box = ctx.domain.box
        slice_panels(list(axes), ctx.manifold, blocks, names, box, t, states, patches, patch_label)
        fig.tight_layout()
    fig.suptitle(title, fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=100, bbox_inches="tight")


def on_sphere(man: Any) -> bool:
    """The manifold's points are drawn on the unit sphere: unit vectors (the points) or
    attitudes (their body axes), by the registry's ``point_form`` and ``unit_points``."""
    ent = manifold_entry(man)
    return bool(ent.point_form == "rotation" or ent.unit_points)


def _pictures(
    man: Any, blocks: list[tuple[Any, Array]], names: tuple[str, ...], t: float
) -> list[Any]:
    out: list[tuple[int, Any]] = []
    for shape, index in blocks:
        sub = tuple(names[int(i)] for i in index)
        for j, pic in enumerate(shape.picture(man, float(t), sub)):
            out.append((int(index[j]), pic))
    out.sort(key=lambda x: x[0])
    return [p for _i, p in out]


def sphere_panel(
    ax: Any,
    man: Any,
    blocks: list[tuple[Any, Array]],
    names: list[str],
    t: float,
    moving: bool,
    states: list[tuple[str, Array, str]],
    patches: list[list[Array]],
    patch_label: str,
    heading: str = "",
) -> None:
    """One 3-D axes: the unit sphere with the constraints' pictures (``blocks``: ``(shape,
    constraint indices)`` on ``man``), the states (unit vectors, or an attitude's body axes) and
    the cells' boundaries ``patches`` (polylines on the sphere)."""
    from matplotlib.lines import Line2D

    attitudes = manifold_entry(man).point_form == "rotation"
    sphere_wire(ax, np.zeros(3), 1.0, "gray")
    handles: list[Any] = []
    traced: set[str] = set()
    for pic in _pictures(man, blocks, tuple(names), t):
        handles += draw_3d(ax, pic, moving, PICTURE_ALPHA, None, [], traced)
    handles += _sphere_states(ax, attitudes, states)
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    col = _KINDS["undecided"][0]
    for edges in patches:
        loop = [np.asarray(e, dtype=float).reshape(len(e), -1) for e in edges]
        for p in loop:
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color=col, lw=1.6)
        closed = all(
            np.allclose(a[-1], b[0]) for a, b in zip(loop, loop[1:] + loop[:1], strict=True)
        )
        if closed:  # a surface chart's cell: its quadrilateral shaded
            ax.add_collection3d(Poly3DCollection([np.concatenate(loop)], facecolor=col,
                                                 alpha=0.2, edgecolor="none"))  # fmt: skip
    if patches:
        handles.append(Line2D([], [], color=col, lw=1.6, label=patch_label))
    for setlim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
        setlim(-1.05, 1.05)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    where = "body axes R e_1, R e_2, R e_3 (o, ^, s)" if attitudes else ""
    ax.set_title(f"{heading}on the unit sphere{': ' + where if where else ''}", fontsize=9)
    legend_outside(ax, handles)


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


def slice_panels(
    axes: list[Any],
    man: Any,
    blocks: list[tuple[Any, Array]],
    names: list[str],
    box: tuple[Any, Any] | None,
    t: float,
    states: list[tuple[str, Array, str]],
    patches: list[list[Array]],
    patch_label: str,
    heading: str = "",
) -> None:
    """Three coordinate-plane slices (``axes``) of the position box through the worst state,
    with every constraint's zero level and forbidden side on the slice (``blocks``: ``(shape,
    constraint indices)`` on the vector manifold ``man``), the states projected and the cells'
    boxes ``patches`` projected (each box's edges: its rectangle in the plane)."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    pts = np.concatenate([q.reshape(len(q), -1) for _k, q, _l in states]) if states else None
    if box is None:  # a vector manifold without a box: the drawn states' extent
        base = pts if pts is not None and len(pts) else np.zeros((1, 3))
        lo, hi = base.min(axis=0) - 1.0, base.max(axis=0) + 1.0
    else:
        lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
    worst = next((q.reshape(len(q), -1)[0] for k, q, _l in states if k != "initial"), None)
    through = 0.5 * (lo + hi) if worst is None else worst
    cmap = plt.get_cmap("tab10")
    axis_names = "xyz"
    legend: list[Any] = []
    cell_col = _KINDS["undecided"][0]
    for k, (a, dims) in enumerate(zip(axes, ((0, 1), (0, 2), (1, 2)), strict=True)):
        third = 3 - dims[0] - dims[1]
        xs = np.linspace(lo[dims[0]], hi[dims[0]], SLICE_GRID)
        ys = np.linspace(lo[dims[1]], hi[dims[1]], SLICE_GRID)
        X, Y = np.meshgrid(xs, ys)
        Q = np.empty((*X.shape, 3))
        Q[..., dims[0]], Q[..., dims[1]], Q[..., third] = X, Y, through[third]
        flat = Q.reshape(-1, 3)
        for shape, index in blocks:
            if shape.relative_degree != 2:
                continue  # a velocity limit has no configuration level
            g = np.asarray(shape.values(man, t, flat)).reshape(*X.shape, -1)
            for j, i in enumerate(index):
                rgba = cmap(int(i) % 10)
                gi = g[..., j]
                if (gi < 0).any():
                    a.contourf(X, Y, gi, levels=[-np.inf, 0.0], colors=[rgba], alpha=0.12)
                if gi.min() < 0 < gi.max():
                    a.contour(X, Y, gi, levels=[0.0], colors=[rgba], linewidths=1.4)
                if k == 0 and int(i) < MAX_LEGEND_ROWS:
                    legend.append(Line2D([], [], color=rgba, lw=1.4, label=f"{names[i]}: g = 0"))
        for edges in patches:
            for e in edges:
                p = np.asarray(e, dtype=float).reshape(len(e), -1)
                a.plot(p[:, dims[0]], p[:, dims[1]], color=cell_col, lw=1.4, zorder=2)
        if k == 0 and patches:
            legend.append(Line2D([], [], color=cell_col, lw=1.4, label=patch_label))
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
            f"{heading}slice {axis_names[third]} = {through[third]:.4g} (shaded: g_i < 0; all "
            "states projected)",
            fontsize=8,
        )
    legend_outside(axes[-1], legend)


# --------------------------------------------------------------------------------- products
def save_product_verify_plots(
    spec: Any, rep: dict[str, Any], folder: Path, checked: tuple[Array, ...] | None = None
) -> list[tuple[Path, str]]:
    """Write the verify figures of a product spec's report ``rep``
    (:func:`~.product.verify_product_spec`) into ``folder``: the same two figures as one body's,
    drawn per body with the same panels.

    * ``verify_margins.png`` -- the exact margin of every checked state (the report's own
      sample, drawn again from its seed by :func:`~.product.sample_feasibility`), each
      constraint's row margin on its own, and the Lipschitz ratios by radius;
    * ``verify_states.png`` -- one row per part of a body (an SE3 body has a position and an
      attitude): positions in three R3 slices with that part's constraints, unit vectors and
      attitudes (their body axes) on the unit sphere; the counterexamples of every check, the
      lowest-margin checked states and the initial state. Constraints between bodies
      (separations) have no level in one body's slice and are not drawn there.

    ``checked``: the run's own checked states ``(q, v, t, margin)`` when the caller kept them
    (:func:`~.product.verify_product_spec`'s ``sample_out``); otherwise drawn again.

    Returns the figures written with their captions (for ``index.html``).
    """
    folder = Path(folder)
    ctx, s = product_sample(spec, rep, checked)
    name = str(rep.get("spec_name", spec.name))
    out: list[tuple[Path, str]] = []
    with plain_text():
        p = folder / "verify_margins.png"
        _margins_figure(ctx, rep, s, p, name)
        what = (
            f"exact margin of the {len(s['margin'])} checked states of the safe set, each "
            "constraint's row margin on its own, Lipschitz ratios by radius"
        )
        out.append((p, what))
        p = folder / "verify_states.png"
        _product_states_figure(ctx, rep, s, p, name)
        out.append((p, "counterexamples and lowest-margin states per body"))
    return out


def product_sample(
    spec: Any, rep: dict[str, Any], checked: tuple[Array, ...] | None = None
) -> tuple[ProductVerifyContext, dict[str, Any]]:
    """The context of a product report and its checked states (``checked``, or drawn again from
    the report's seed): ``margin`` holds every checked state's margin (the report's
    ``min_margin`` is its minimum), the row margins and lowest states are those of the first
    :data:`MAX_PLOT_STATES` checked states."""
    from ..spec.models import Verification
    from .product import ProductVerifyContext, sample_feasibility

    f = rep["feasibility"]
    ctx = ProductVerifyContext(spec, int(f["seed"]), velocity_bound=float(f["velocity_bound"]),
                               input_bound=Verification().input_bound)  # fmt: skip
    drawn = int(f["drawn"])
    if checked is None:
        checked = sample_feasibility(
            ctx.ctrl,
            drawn,
            velocity_bound=float(f["velocity_bound"]),
            position_box=ctx.domain.box,
            input_bound=Verification().input_bound,
            t_final=ctx.t_final,
            seed=int(f["seed"]),
            keep=0,
            keep_checked=True,
        ).checked
    if checked is None:  # nothing of the sample is in C
        zq = np.zeros((0, int(np.prod(ctx.manifold.point_shape))))
        zv = np.zeros((0, int(ctx.manifold.dim)))
        checked = (zq, zv, np.zeros(0), np.zeros(0))
    q, v, t, margin = checked
    k = min(len(q), MAX_PLOT_STATES)
    s = _margins_at(ctx, q[:k], v[:k], t[:k], margin[:k]) if k else _empty_margins(ctx)
    s.update(margin=margin, n=drawn, phi0_k=None,
             drawn_note=f"{drawn} drawn (the report's sample)")  # fmt: skip
    return ctx, s


def _empty_margins(ctx: VerifyContext) -> dict[str, Any]:
    l, P = len(ctx.constraints.names), tuple(ctx.manifold.point_shape)
    return {"n_in_c": 0, "margin": np.zeros(0), "alone": np.zeros((0, l)),
            "low_q": np.zeros((0, *P)), "low_m": np.zeros(0), "low_t": np.zeros(0)}  # fmt: skip


MAX_PARTS_DRAWN = 8
"""Parts of bodies drawn in a product's ``verify_states.png`` (one row each; the title says how
many are left out)."""


def body_parts(man: Any) -> list[tuple[str, Any, int, tuple[int, ...]]]:
    """The leaves of a product manifold: ``(label, manifold, offset in the flat point, path of
    body indices)``, a composite body (SE3) giving its parts (``name.position``, ...)."""
    from ..manifolds.product import ProductManifold

    out: list[tuple[str, Any, int, tuple[int, ...]]] = []

    def walk(m: Any, label: str, offset: int, path: tuple[int, ...]) -> None:
        if not isinstance(m, ProductManifold):
            out.append((label, m, offset, path))
            return
        for j, (nm, sub) in enumerate(zip(m.body_names, m.body_manifolds, strict=True)):
            walk(sub, f"{label}.{nm}" if label else str(nm), offset + int(m.point_offsets[j]),
                 (*path, j))  # fmt: skip

    walk(man, "", 0, ())
    return out


def _part_blocks(ctx: VerifyContext, path: tuple[int, ...]) -> list[tuple[Any, Array]]:
    """``(shape, constraint indices)`` of the one-body constraints on the part at ``path``
    (the :class:`~geocbf_spec.shapes.product.OnBody` lifts unwrapped down to it)."""
    from ..manifolds.product import ProductManifold
    from ..shapes.product import OnBody

    out = []
    for blk in ctx.constraints.blocks:
        m, shape = ctx.manifold, blk.shape
        where: tuple[int, ...] = ()
        while isinstance(shape, OnBody) and isinstance(m, ProductManifold):
            where = (*where, int(shape.body))
            m, shape = m.body_manifolds[shape.body], shape.inner
        if where == path and not isinstance(m, ProductManifold):
            out.append((shape, np.asarray(blk.index)))
    return out


def _product_states_figure(
    ctx: ProductVerifyContext, rep: dict[str, Any], s: dict[str, Any], path: Path, name: str
) -> None:
    import matplotlib.pyplot as plt

    man = ctx.product
    flat_n = int(np.prod(man.point_shape))

    def point(x: Any) -> Array:
        return np.asarray(man.stack(x), dtype=np.float64).reshape(flat_n)

    q0 = np.asarray(ctx.q0, dtype=float).reshape(flat_n)
    states = _states(ctx, rep, s, point=point, q0=q0)
    parts = body_parts(man)
    shown = parts[:MAX_PARTS_DRAWN]
    t = _worst_t(rep, s) if ctx.moving else 0.0
    names = _names(ctx)
    height = 5.0 * len(shown)
    fig = plt.figure(figsize=(17.0, height))
    grid = fig.add_gridspec(len(shown), 3)
    on_parts = {int(i) for _l, _p, _o, w in parts for _s, idx in _part_blocks(ctx, w) for i in idx}
    for r, (label, part, off, where) in enumerate(shown):
        size = int(np.prod(part.point_shape))
        mine = [(k, q.reshape(len(q), -1)[:, off : off + size].reshape(len(q), *part.point_shape),
                 lab) for k, q, lab in states]  # fmt: skip
        blocks = _part_blocks(ctx, where)
        head = f"{literal(label)}: "
        if on_sphere(part):
            ax = fig.add_subplot(grid[r, 0:2], projection="3d")
            sphere_panel(ax, part, blocks, names, t, ctx.moving, mine, [], "", heading=head)
        else:
            axes = [fig.add_subplot(grid[r, c]) for c in range(3)]
            slice_panels(axes, part, blocks, names, ctx.domain.box, t, mine, [], "", heading=head)
    left = len(parts) - len(shown)
    more = f"; {left} more parts not drawn" if left else ""
    between = len(names) - len(on_parts)
    if between:
        more += f"; {between} constraint rows between bodies, not drawn in one body's panels"
    fig.suptitle(f"{literal(name)}: verify states per body (verdict {rep['verdict']}{more})",
                 fontsize=11)  # fmt: skip
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.6 / height))  # room for the title
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=100, bbox_inches="tight")
