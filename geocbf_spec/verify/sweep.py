"""Parameter sweeps of ``geocbf verify``: a grid of spec variants, one table and one plot.

``geocbf verify SPEC --sweep gamma=1,2,4 --sweep mu=1,10 --out DIR`` (or a campaign with a
``sweep:`` block, ``{key: [values]}``) verifies every variant of the grid (the Cartesian product,
the last key varying fastest). A key is a path into the spec (``constraints[0].gamma``,
``clf.eta``, ``qp.input_bounds.max_abs``; ``[*]`` means every element) or a bare ``gamma`` /
``mu``, meaning that gain of every constraint. Each variant goes through the normal validation
(the spec loader; a campaign's variants through the campaign loader), and an invalid variant is an
error naming the parameter values.

Outputs in DIR: ``sweep.csv`` and ``sweep.json`` (one row per variant: the parameters, verdict,
check statuses, minimum margin, infeasible count), ``sweep.png`` (verdict and minimum margin
against the parameters), ``variants/variant_<k>.json`` (every full report) and ``shards/`` (the
resumable feasibility shards of every variant). Exit code: 0 if every variant passes, 1 if any
fails, 3 otherwise.
"""

from __future__ import annotations

import copy
import csv
import io
import itertools
import re
from pathlib import Path
from typing import Any

import yaml

from ..errors import SpecError, UsageError

__all__ = [
    "apply_assignment",
    "check_grid_size",
    "parse_sweep",
    "run_sweep",
    "sweep_exit_code",
    "variants",
]

_BARE = {"gamma": "constraints[*].gamma", "mu": "constraints[*].mu"}
_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+|\*)\]|(\.)")
_PATH = re.compile(r"[A-Za-z_]\w*(\[(\d+|\*)\])*(\.[A-Za-z_]\w*(\[(\d+|\*)\])*)*")


def parse_sweep(items: list[str]) -> dict[str, list[Any]]:
    """``["gamma=1,2,4", "clf.eta=0.5,1"]`` -> ``{"gamma": [1, 2, 4], "clf.eta": [0.5, 1]}``.

    Values are YAML scalars (``1``, ``2.5``, ``null``, ``true``).
    """
    out: dict[str, list[Any]] = {}
    for item in items:
        key, sep, vals = item.partition("=")
        key = key.strip()
        if not sep or not key or not vals.strip():
            raise UsageError(f"--sweep: expected KEY=V1,V2,..., got {item!r}")
        if key in out:
            raise UsageError(f"--sweep: {key} given twice; list every value in one --sweep")
        values = []
        for raw in vals.split(","):
            try:
                values.append(yaml.safe_load(raw.strip()))
            except yaml.YAMLError:
                raise UsageError(f"--sweep {key}: cannot read the value {raw!r}") from None
        _tokens(key)  # validates the path syntax
        out[key] = values
    return out


def _tokens(key: str) -> list[str | int]:
    path = _BARE.get(key, key)
    pos = 0
    toks: list[str | int] = []
    for m in _TOKEN.finditer(path):
        if m.start() != pos:
            break
        pos = m.end()
        if m.group(1):
            toks.append(m.group(1))
        elif m.group(2):
            toks.append(-1 if m.group(2) == "*" else int(m.group(2)))
    if not _PATH.fullmatch(path) or pos != len(path) or not toks:
        raise UsageError(
            f"--sweep: cannot read the key {key!r}; use a spec path like constraints[0].gamma, "
            "clf.eta or qp.input_bounds.max_abs (or a bare gamma / mu for every constraint)"
        )
    return toks


def _has_gamma(constraint: Any) -> bool:
    """A raw constraint mapping whose shape (default ``ball``; an unknown one is left to the
    spec validation) takes a ``gamma`` (relative degree 2)."""
    from ..shapes import shape_entry

    name = constraint.get("shape", "ball") if isinstance(constraint, dict) else "ball"
    try:
        return bool(shape_entry(str(name)).cls.relative_degree != 1)
    except UsageError:
        return True


def apply_assignment(data: dict[str, Any], key: str, value: Any) -> None:
    """Set ``key`` (module doc) to ``value`` in the raw spec mapping ``data`` (in place)."""
    toks = _tokens(key)

    def walk(node: Any, i: int, where: str) -> None:
        tok = toks[i]
        last = i == len(toks) - 1
        if isinstance(tok, str):
            if not isinstance(node, dict):
                raise SpecError(f"sweep {key}: {where or 'the spec'} is not a mapping")
            if last:
                node[tok] = copy.deepcopy(value)
                return
            if not isinstance(node.get(tok), dict | list):
                node[tok] = {}
            walk(node[tok], i + 1, f"{where}.{tok}" if where else tok)
            return
        if not isinstance(node, list):
            raise SpecError(f"sweep {key}: {where} is not a list")
        idx = range(len(node)) if tok == -1 else [tok]
        if tok == -1 and key == "gamma" and where == "constraints":
            # a bare gamma is the gain of every constraint that has one: relative-degree-1
            # shapes (speed) have none
            idx = [j for j in idx if _has_gamma(node[j])]
        if tok != -1 and not 0 <= tok < len(node):
            raise SpecError(
                f"sweep {key}: {where}[{tok}] does not exist ({where} has {len(node)} entries)",
                path=f"{where}[{tok}]",
            )
        for j in idx:
            if last:
                node[j] = copy.deepcopy(value)
            else:
                walk(node[j], i + 1, f"{where}[{j}]")

    walk(data, 0, "")


def check_grid_size(grid: dict[str, list[Any]]) -> int:
    """The number of variants of ``grid`` (without building them); UsageError above
    ``MAX_SWEEP_VARIANTS``."""
    from math import prod

    from .limits import MAX_SWEEP_VARIANTS

    n = prod(len(v) for v in grid.values())
    if n > MAX_SWEEP_VARIANTS:
        sizes = " x ".join(f"{len(v)} ({k})" for k, v in grid.items())
        raise UsageError(
            f"--sweep: the grid has {n:.4g} variants ({sizes}), above the limit "
            f"MAX_SWEEP_VARIANTS = {MAX_SWEEP_VARIANTS}; each variant is a full verification: "
            "sweep fewer values"
        )
    return n


def variants(grid: dict[str, list[Any]]) -> list[dict[str, Any]]:
    """The Cartesian product of the grid (the last key varies fastest)."""
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*grid.values())]


def _label(params: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items())


def build_variant(
    base: dict[str, Any], params: dict[str, Any], *, source: str, campaign: bool
) -> Any:
    """Validate one variant through the normal loader (a campaign's: the campaign loader)."""
    data = copy.deepcopy(base)
    for k, v in params.items():
        apply_assignment(data, k, v)
    src = f"{source} [{_label(params)}]"
    try:
        if campaign:
            from ..build import initial_state_problems
            from ..spec import validate_spec_data

            return validate_spec_data(data, source=src, validators=(initial_state_problems,))
        from ..api import loads_spec

        return loads_spec(yaml.safe_dump(data, sort_keys=False), source=src)
    except SpecError as exc:
        raise SpecError(
            f"sweep variant {_label(params)}: invalid spec: {exc.message}",
            path=exc.path,
            file=exc.file,
        ) from None


def sweep_exit_code(verdicts: list[str]) -> int:
    """0 if every variant passes, 1 if any fails, 3 otherwise."""
    if any(v == "fail" for v in verdicts):
        return 1
    return 0 if verdicts and all(v == "pass" for v in verdicts) else 3


_COLS = (
    "verdict",
    "feasibility",
    "singular_set",
    "lipschitz",
    "initial_state",
    "min_margin",
    "min_margin_away_from_D",
    "infeasible",
    "samples",
)


def _row(k: int, params: dict[str, Any], rep: Any, extra: dict[str, Any]) -> dict[str, Any]:
    f = rep.data["feasibility"]
    row: dict[str, Any] = {"variant": k, **params, "verdict": rep.verdict, **rep.checks}
    row.update(
        min_margin=f["min_margin"],
        min_margin_away_from_D=f["min_margin_away_from_D"],
        infeasible=f["infeasible"],
        samples=f["samples"],
        **extra,
    )
    return row


def _table_text(rows: list[dict[str, Any]], keys: list[str]) -> str:
    cols = ["variant", *keys, *_COLS] + [c for c in rows[0] if c not in ("variant", *keys, *_COLS)]

    from ..textsafe import for_terminal

    def fmt(x: Any) -> str:
        if isinstance(x, float):
            return f"{x:.4g}"
        return "n/a" if x is None else for_terminal(x)  # grid values are user text

    cells = [[fmt(r.get(c)) for c in cols] for r in rows]
    cols = [for_terminal(c) for c in cols]
    w = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    out = io.StringIO()
    out.write("  ".join(c.ljust(w[i]) for i, c in enumerate(cols)).rstrip() + "\n")
    for row in cells:
        out.write("  ".join(x.ljust(w[i]) for i, x in enumerate(row)).rstrip() + "\n")
    return out.getvalue()


def _plot(rows: list[dict[str, Any]], keys: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from ..plots import plain_text, save_figure

    with plain_text():  # user text is drawn as written
        save_figure(_figure(rows, keys), path, dpi=110)


def _figure(rows: list[dict[str, Any]], keys: list[str]) -> Any:
    import matplotlib.pyplot as plt
    import numpy as np

    from ..plots import literal  # every string from the grid (keys, values): no mathtext

    colors = {"pass": "tab:green", "fail": "tab:red", "inconclusive": "tab:orange"}
    x_key = keys[0]
    xs_raw = [r[x_key] for r in rows]
    numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in xs_raw)
    xticks = sorted(set(map(str, xs_raw)), key=lambda s: [str(x) for x in xs_raw].index(s))
    fig, ax = plt.subplots(figsize=(7, 4.2))
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(_label({k: r[k] for k in keys[1:]}) or "all", []).append(r)
    cycle = plt.rcParams["axes.prop_cycle"].by_key().get("color", ["0.5"])
    for gi, (name, grp) in enumerate(groups.items()):
        xs = [g[x_key] if numeric else xticks.index(str(g[x_key])) for g in grp]
        ys = [np.nan if g["min_margin"] is None else g["min_margin"] for g in grp]
        ax.plot(xs, ys, "-", color=cycle[gi % len(cycle)], lw=1.2, zorder=1, label=literal(name))
        ax.scatter(xs, ys, c=[colors[g["verdict"]] for g in grp], s=55, zorder=2, edgecolors="k")
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_yscale("symlog", linthresh=1e-2)
    if numeric and all(x > 0 for x in xs_raw) and max(xs_raw) / min(xs_raw) >= 10:
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(range(len(xticks)), [literal(x) for x in xticks])
    ax.set_xlabel(literal(x_key))
    ax.set_ylabel("min margin (negative = infeasible)")
    title = ", ".join(literal(k) for k in keys[1:]) or None
    lines = ax.legend(title=title, fontsize=7, loc="lower right")
    ax.add_artist(lines)
    handles = [ax.scatter([], [], c=c, edgecolors="k", label=v) for v, c in colors.items()]
    ax.legend(handles=handles, title="verdict", fontsize=7, loc="best")
    ax.set_title("geocbf verify sweep: verdict and minimum margin", fontsize=10)
    fig.tight_layout()
    return fig


_CSV_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def _csv_cell(v: Any) -> Any:
    """A sweep table cell: text a spreadsheet would run as a formula (a value from the spec or the
    command line starting with ``= + - @``, a tab or CR) is written with a leading ``'``, the
    usual guard; numbers are written as they are."""
    if v is None:
        return ""
    if isinstance(v, str) and v.startswith(_CSV_FORMULA_START):
        return "'" + v
    return v


def run_sweep(
    base: dict[str, Any],
    grid: dict[str, list[Any]],
    out: Path,
    *,
    source: str,
    campaign: Any = None,
    campaign_path: str | None = None,
    verify_kw: dict[str, Any],
    echo: Any = print,
    shard_dir: Path | None = None,
    shown: Path | None = None,
    progress_for: Any = None,
) -> tuple[int, list[dict[str, Any]]]:
    """Verify every variant of ``grid`` applied to the raw spec ``base``; write the outputs.

    Every variant is validated before the first verification runs (a bad variant fails fast).
    Shards go to ``shard_dir`` (default ``out/shards``); messages name ``shown`` (default
    ``out``), the folder a staged ``out`` becomes. ``progress_for(label)``, if given, makes a
    fresh progress callback for each variant (a printer shared by the variants would stay
    silent after the first reached 100%).

    Returns
    -------
    exit_code, rows
        A campaign (``campaign`` given) exits as a campaign does: 0 when every variant matches
        its expectation, 1 when one does not. A plain sweep: :func:`sweep_exit_code` of the
        verdicts. Then the table rows.
    """
    from ..io import write_json, write_text
    from ..textsafe import for_terminal
    from .campaign import compare
    from .core import verify_spec

    if not grid:
        raise UsageError("sweep: no parameters to sweep")
    keys = list(grid)
    check_grid_size(grid)
    combos = variants(grid)
    specs = [build_variant(base, p, source=source, campaign=campaign is not None) for p in combos]
    (out / "variants").mkdir(parents=True, exist_ok=True)
    rows = []
    for k, (params, spec) in enumerate(zip(combos, specs, strict=True)):
        echo(f"sweep variant {k + 1}/{len(combos)}: {for_terminal(_label(params))}")
        kw = dict(verify_kw)
        if progress_for is not None:
            kw["progress"] = progress_for(
                f"verify variant {k + 1}/{len(combos)}: feasibility sampling"
            )
        rep = verify_spec(
            spec,
            source=f"{source} [{_label(params)}]",
            shard_dir=out / "shards" if shard_dir is None else shard_dir,
            **kw,
        )
        extra: dict[str, Any] = {}
        if campaign is not None:
            cmp = compare(campaign, rep, campaign_path or source)
            rep.data["campaign"] = cmp
            extra["matches_expectation"] = cmp["matches"]
        rep.data["sweep"] = {"variant": k, "parameters": params}
        rep.write(out / "variants" / f"variant_{k}.json")
        rows.append(_row(k, params, rep, extra))
    if campaign is not None:
        code = 0 if all(r["matches_expectation"] for r in rows) else 1
        rule = "0 if every variant matches the campaign's expectation, 1 otherwise"
    else:
        code = sweep_exit_code([r["verdict"] for r in rows])
        rule = "0 if every variant passes, 1 if any fails, 3 otherwise"
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    wr.writeheader()
    for r in rows:
        wr.writerow({c: _csv_cell(v) for c, v in r.items()})
    write_text(out / "sweep.csv", buf.getvalue())
    write_json(
        out / "sweep.json",
        {
            "source": source,
            "parameters": grid,
            "exit_code": code,
            "exit_rule": rule,
            "rows": rows,
        },
    )
    _plot(rows, keys, out / "sweep.png")
    echo(_table_text(rows, keys))
    verdicts = [r["verdict"] for r in rows]
    matched = (
        ""
        if campaign is None
        else f", {sum(bool(r['matches_expectation']) for r in rows)} of {len(rows)} match the "
        "campaign's expectation"
    )
    echo(
        f"sweep: {len(rows)} variants, {verdicts.count('pass')} pass, {verdicts.count('fail')} "
        f"fail, {verdicts.count('inconclusive')} inconclusive{matched} -> exit {code} ({rule}); "
        f"table and plot in {out if shown is None else shown}"
    )
    return code, rows
