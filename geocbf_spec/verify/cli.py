"""``geocbf verify SPEC_OR_CAMPAIGN``: the command-line front end of the verifier.

Exit codes: a spec exits with its verdict's code (0 pass, 1 fail, 3 inconclusive); a campaign
exits 0 when the result matches its expectation and 1 when it does not, and so does a campaign
with a ``sweep:`` block (0 when every variant matches); a plain sweep (``--sweep`` on a spec)
exits 0 if every variant passes, 1 if any fails and 3 otherwise; ``--replay`` exits 1 when the
replayed state is infeasible and 0 otherwise; 2 is invalid input (spec, campaign, options, a
sweep variant that does not validate). A campaign's ``spec:`` path is relative to the campaign
file (the report names the resolved file).

Scale: ``--workers K`` (processes, at most one per shard) or ``--scheduler tcp://host:8786`` (an
existing Dask cluster; ``--scheduler-timeout`` bounds the connection) run the deterministic
feasibility shards; ``--out DIR`` keeps every finished shard under ``DIR/shards`` so a rerun
resumes (the report is identical in every case). Unless ``--quiet``, the planned work (samples,
shards, constraints, variants) and an ETA are printed on stderr before the run, then its progress.
Limits (refused up front with the estimate): :mod:`geocbf_spec.verify.limits`. ``--out`` refuses a
folder of another spec's run and ``--json`` an existing file that is not a verify report, unless
``--force`` (:class:`geocbf_spec.io.RunFolder`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UsageError

__all__ = ["add_verify_parser", "cmd_verify", "parse_replay", "replay_state"]


def _integer(text: str) -> int:
    """argparse type: an integer, also written ``2e4`` or ``20_000``."""
    t = text.strip()
    try:
        return int(t)
    except ValueError:
        pass
    try:
        x = float(t)
    except ValueError:
        x = math.nan
    if not math.isfinite(x) or not x.is_integer():
        shown = repr(text) if len(text) <= 40 else repr(text[:37]) + "..."
        raise argparse.ArgumentTypeError(f"expected an integer, got {shown}")
    return int(x)


def add_verify_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``verify`` subcommand to an argparse subparsers object."""
    s = subparsers.add_parser(
        "verify",
        help="check Prop. 2's assumptions and Remark 5 (feasibility, singular set, Lipschitz)",
        description=(
            "Verify a spec (or run a campaign file from verify/): exact QP feasibility margins "
            "on sampled states of the safe set, the singular set D, a Lipschitz audit of the "
            "controller and the initial state. Exit 0 pass / 1 fail / 3 inconclusive (a "
            "campaign, also a sweep campaign: 0 when it matches its expectation, 1 when not; "
            "a plain --sweep: 0 when every variant passes, 1 when any fails, 3 otherwise; 2 "
            "invalid input). A campaign's spec path is relative to the campaign file. The "
            "report is "
            "identical for any --workers, --scheduler or resumed --out run."
        ),
    )
    s.add_argument("target", metavar="SPEC_OR_CAMPAIGN", help="a spec YAML or a campaign YAML")
    s.add_argument(
        "--samples", type=_integer, help="states drawn from K, at most 1e9 (default: the spec's)"
    )
    s.add_argument(
        "--seed", type=_integer, help="sampling seed, 0 <= seed < 2**63 (default: the spec's)"
    )
    s.add_argument("--json", dest="json_path", metavar="PATH", help="write the JSON report here")
    s.add_argument(
        "--workers",
        type=_integer,
        default=1,
        help="processes, at most one per shard (the report does not depend on it)",
    )
    s.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the feasibility shards on an existing Dask cluster, tcp://HOST:PORT, e.g. "
        "tcp://127.0.0.1:8786 (needs geocbf[dask]; the report does not depend on it)",
    )
    s.add_argument(
        "--scheduler-timeout",
        type=float,
        default=None,
        metavar="SECONDS",
        dest="scheduler_timeout",
        help="seconds allowed to connect to --scheduler (default 10)",
    )
    s.add_argument(
        "--out",
        metavar="DIR",
        help="output folder: finished shards (DIR/shards, reused by a rerun: resume), "
        "report.json, and the sweep table and plot",
    )
    s.add_argument(
        "--sweep",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="verify a grid of variants (repeatable): gamma=1,2,4, mu=1,10 (every "
        "constraint), constraints[0].gamma=..., clf.eta=..., qp.input_bounds.max_abs=...; "
        "needs --out",
    )
    s.add_argument(
        "--falsify-evaluations",
        type=_integer,
        default=None,
        metavar="N",
        dest="falsify_evaluations",
        help="budget of the falsification search before the verdict, in margin evaluations "
        "(default 200000; 0 switches it off)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    s.add_argument(
        "--replay",
        metavar="STATE_JSON",
        help='re-check one state, e.g. \'{"q": [..], "v": [..], "t": 0}\' (from a report)',
    )
    s.add_argument(
        "--force",
        action="store_true",
        help="replace another run's --out folder or an existing --json file that is not a "
        "verify report",
    )
    s.add_argument(
        "--certify",
        action="store_true",
        help="also prove QP feasibility on K by interval branch and bound over charts of TM "
        "(PASS only when every cell is decided; see --cells)",
    )
    s.add_argument(
        "--cells",
        type=_integer,
        default=None,
        metavar="N",
        help="cell budget of --certify (cells evaluated; default: the spec's "
        "verification.certify_cells, else 200000)",
    )
    s.set_defaults(func=cmd_verify)
    return s


def _certify_progress(budget: int) -> Any:
    """A line on stderr per refinement level of ``--certify`` (a long run says where it is)."""

    def show(lv: dict[str, Any]) -> None:
        print(
            f"verify: certify depth {lv['depth']}: {lv['evaluated']}/{budget} cells, undecided "
            f"{lv['undecided_fraction']:.3g} of the chart volume, certified "
            f"{lv['certified_fraction']:.3g} ({lv['elapsed_s']:.0f} s)",
            file=sys.stderr,
            flush=True,
        )

    return show


def _progress(label: str) -> Any:
    """Verify's progress on stderr (a line every 25% off a terminal, with an ETA)."""
    from ..progress import progress_printer

    return progress_printer(label, every=25)


def _load(target: str) -> tuple[Any, Any, str]:
    """``(campaign or None, spec, source)``."""
    from ..api import load_any_spec
    from ..spec import parse_yaml
    from .campaign import is_campaign, load_campaign, read_input

    p = Path(target)
    data, _ = parse_yaml(read_input(p), source=target)  # stat first: size, regular file
    if is_campaign(data):
        camp, spec, source = load_campaign(p, data)
        return camp, spec, source
    return None, load_any_spec(p), target  # a ProductSpec for a product or SE3 spec


def parse_replay(text: str) -> dict[str, Any]:
    """The ``--replay`` JSON text as a mapping (bounded length and depth, no duplicate keys);
    :func:`replay_state` validates the values."""
    from .limits import MAX_REPLAY_CHARS

    form = '{"q": [...], "v": [...], "t": 0}'
    if len(text) > MAX_REPLAY_CHARS:
        raise UsageError(
            f"--replay: expected a JSON state {form} of at most {MAX_REPLAY_CHARS} characters, "
            f"got {len(text)} characters"
        )

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in items:
            if k in out:
                raise UsageError(f"--replay: the key {k!r} is given twice; expected {form}")
            out[k] = v
        return out

    try:
        state = json.loads(text, object_pairs_hook=pairs)
    except UsageError:
        raise
    except RecursionError:
        raise UsageError(f"--replay: the JSON is nested too deeply; expected {form}") from None
    except ValueError as exc:  # JSONDecodeError, or an integer beyond 4300 digits
        msg = exc.msg if isinstance(exc, json.JSONDecodeError) else "a number of over 4300 digits"
        raise UsageError(f"--replay: not valid JSON ({msg}); expected {form}") from None
    if not isinstance(state, dict):
        raise UsageError(
            f"--replay: expected a JSON object {form}, got a JSON {type(state).__name__}"
        )
    return state


def _state_numbers(name: str, x: Any) -> np.ndarray:
    """A replayed q, v or t as a float array: numbers only (no bool, no string), finite, at most
    ``MAX_MAGNITUDE`` in magnitude, at most 2 levels of lists."""
    from ..errors import StateError
    from ..spec.models import MAX_MAGNITUDE
    from .core import is_finite_real

    def walk(y: Any, depth: int) -> Any:
        if isinstance(y, list | tuple):
            if depth >= 2:
                raise UsageError(
                    f"--replay: {name}: expected a list of numbers (a 3x3 matrix on SO3), got "
                    "lists nested deeper"
                )
            return [walk(z, depth + 1) for z in y]
        if isinstance(y, bool) or not isinstance(y, int | float):
            raise UsageError(
                f"--replay: {name}: expected numbers, got {type(y).__name__} {str(y)[:40]!r}"
            )
        if not is_finite_real(y):
            what = f"an integer of {len(str(abs(y)))} digits" if isinstance(y, int) else repr(y)
            raise StateError(f"--replay: {name}: expected finite numbers, got {what}")
        if abs(y) > MAX_MAGNITUDE:
            raise StateError(
                f"--replay: {name}: expected numbers of magnitude at most {MAX_MAGNITUDE:g}, got "
                f"{float(y):.3g}"
            )
        return float(y)

    vals = walk(x, 0)
    try:
        return np.asarray(vals, dtype=float)
    except ValueError:
        raise UsageError(
            f"--replay: {name}: expected a vector (or a 3x3 matrix on SO3), got rows of "
            "different lengths"
        ) from None


def replay_state(spec: Any, state: dict[str, Any]) -> dict[str, Any]:
    """Re-check one state: exact margin, independent LP margin, the QP backend's status.

    Parameters
    ----------
    spec
        The spec.
    state
        ``{"q": ..., "v": ..., "t": ...}``: the constraints are evaluated at ``t`` when one of
        them moves (otherwise ``t`` is only recorded: feasibility does not depend on it).

    Returns
    -------
    dict
        ``margin``, ``linprog_margin``, ``qp_status``, ``qp_feasible``, ``infeasible``,
        ``binding_rows``, ``g``, ``h``.
    """
    from ..errors import StateError
    from .context import VerifyContext
    from .core import audit_controller, binding_names, recheck_state

    if not isinstance(state, dict):
        raise UsageError(
            f"--replay: expected a mapping {{'q': [...], 'v': [...], 't': 0}}, got "
            f"{type(state).__name__}"
        )
    keys = [str(k) for k in state]
    missing = [k for k in ("q", "v") if k not in state]
    extra = [k for k in keys if k not in ("q", "v", "t")]
    if missing or extra:
        got = ", ".join(repr(k[:40]) for k in keys[:10]) or "no keys"
        raise UsageError(
            f"--replay: expected exactly the keys q, v and optionally t, got {got}"
            + (f" (missing {', '.join(missing)})" if missing else "")
        )
    q = _state_numbers("q", state["q"])
    v = _state_numbers("v", state["v"])
    t = _state_numbers("t", state.get("t", 0.0))
    if t.ndim:
        raise UsageError("--replay: t: expected one number (seconds)")
    ctx = VerifyContext(spec, 0)
    qp = audit_controller(ctx)
    qp.check_state(q, v)  # StateError (exit 2) when of the wrong shape or not on the manifold
    with np.errstate(all="ignore"):
        an = ctx.analyse(q[None], v[None], float(t))
    rows_ok = np.isfinite(an.rows.g).all() and np.isfinite(an.rows.h).all()
    if not (rows_ok and np.isfinite(an.margin.margin).all()):
        raise StateError(
            "--replay: the constraint rows overflow at this state (not finite); replay a state "
            "of the verification domain (a report's counterexample)"
        )
    out = {
        "t": float(t),
        "margin": float(an.margin.margin[0]),
        "binding_rows": binding_names(ctx, an.margin.lam[0]),
        "in_C": bool(an.in_c[0]),
        "g": an.rows.g[0].tolist(),
        "h": an.rows.h[0].tolist(),
        "input_box": {"lower": ctx.lo.tolist(), "upper": ctx.hi.tolist()},
    }
    try:
        out.update(recheck_state(ctx, q, v, qp, float(t)))
    except StateError as exc:  # pragma: no cover
        raise UsageError(f"--replay: {exc}") from exc
    out["infeasible"] = out["margin"] < -ctx.tol.audit_margin
    if ctx.moving and "t" not in state:
        out["t_note"] = (
            "a constraint moves and no t was given: the state was checked at t = 0; give the "
            "counterexample's t (its 't' field)"
        )
    return out


def cmd_verify(args: argparse.Namespace) -> int:
    """Run ``geocbf verify`` (see the module doc for the exit codes)."""
    from ..textsafe import shown_value as _shown
    from .campaign import compare
    from .core import plan_text, verify_spec
    from .limits import (
        MAX_FALSIFY_EVALUATIONS,
        MAX_SAMPLES,
        MAX_SCHEDULER_TIMEOUT,
        MAX_SEED,
        MAX_WORKERS,
    )
    from .shards import check_scheduler_address

    if args.samples is not None and not 1 <= args.samples <= MAX_SAMPLES:
        raise UsageError(
            f"--samples: expected an integer in [1, {MAX_SAMPLES:g}] (MAX_SAMPLES), got "
            f"{_shown(args.samples)}"
        )
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise UsageError(
            f"--seed: expected an integer with 0 <= seed < 2**63, got {_shown(args.seed)}"
        )
    if not 1 <= args.workers <= MAX_WORKERS:
        raise UsageError(
            f"--workers: expected an integer in [1, {MAX_WORKERS}], got {_shown(args.workers)}"
        )
    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    if args.scheduler_timeout is not None and not (
        0 < args.scheduler_timeout <= MAX_SCHEDULER_TIMEOUT
    ):
        raise UsageError(
            f"--scheduler-timeout: expected seconds in (0, {MAX_SCHEDULER_TIMEOUT:g}], got "
            f"{args.scheduler_timeout}"
        )
    json_path, out_dir = _check_outputs(args)
    from ..tolerances import CERTIFY_CELLS, MAX_CERTIFY_CELLS

    cells = getattr(args, "cells", None)
    if cells is not None and not getattr(args, "certify", False):
        raise UsageError("--cells: it is the budget of --certify; add --certify")
    if cells is not None and not 1 <= cells <= MAX_CERTIFY_CELLS:
        raise UsageError(
            f"--cells: expected an integer in [1, {MAX_CERTIFY_CELLS:g}] (MAX_CERTIFY_CELLS), "
            f"got {_shown(cells)}"
        )
    certify_cells = (CERTIFY_CELLS if cells is None else cells) if args.certify else None
    if args.scheduler is not None and args.workers > 1:
        raise UsageError("--scheduler and --workers: give one (the cluster has its own workers)")
    camp, spec, source = _load(args.target)
    if certify_cells is not None and cells is None:  # the spec's budget, else the default
        own = getattr(getattr(spec, "verification", None), "certify_cells", None)
        certify_cells = own if own is not None else certify_cells
    from ..spec.product import ProductSpec

    if isinstance(spec, ProductSpec):  # sampled feasibility only, for now
        from .product import product_verify_command

        return product_verify_command(args, spec, json_path)
    if args.replay is not None:
        out = replay_state(spec, parse_replay(args.replay))
        from ..textsafe import for_terminal

        lp = out["linprog_margin"]
        print(
            f"replay {for_terminal(args.target)}: margin {out['margin']:.6g} (linprog "
            f"{'n/a' if lp is None else format(lp, '.6g')}), QP {out.get('qp_status')} "
            f"(feasible {out.get('qp_feasible')}), in C {out['in_C']}, binding "
            f"{out['binding_rows']} -> {'INFEASIBLE' if out['infeasible'] else 'feasible'}"
        )
        if "t_note" in out:
            print(f"note: {out['t_note']}", file=sys.stderr)
        if json_path is not None:
            from ..io import write_json

            write_json(json_path, out)
        return 1 if out["infeasible"] else 0
    options: dict[str, Any] = camp.settings.options() if camp is not None else {}
    samples = args.samples if args.samples is not None else options.pop("samples", None)
    seed = args.seed if args.seed is not None else options.pop("seed", None)
    options.pop("samples", None)
    options.pop("seed", None)
    if getattr(args, "falsify_evaluations", None) is not None:
        if not 0 <= args.falsify_evaluations <= MAX_FALSIFY_EVALUATIONS:
            raise UsageError(
                f"--falsify-evaluations: expected an integer in [0, {MAX_FALSIFY_EVALUATIONS:g}], "
                f"got {_shown(args.falsify_evaluations)}"
            )
        options["falsify_evaluations"] = args.falsify_evaluations
    progress = None if args.quiet else _progress("verify: feasibility sampling")
    if not args.quiet:
        from ..fast import kernels_cached

        if not kernels_cached(("verify_chunk.chunk_kernel-",)):
            print(
                "compiling the verify kernels (first use: 10-40 s; cached afterwards)",
                file=sys.stderr,
            )

    def plan(p: dict[str, Any]) -> None:
        print(plan_text(p), file=sys.stderr, flush=True)

    verify_kw: dict[str, Any] = dict(
        samples=samples,
        seed=seed,
        workers=args.workers,
        progress=progress,
        scheduler=args.scheduler,
        scheduler_timeout=args.scheduler_timeout,
        on_plan=None if args.quiet else plan,
        **options,
    )
    if certify_cells is not None:
        verify_kw["certify"] = certify_cells
        if not args.quiet:
            verify_kw["on_certify_level"] = _certify_progress(certify_cells)
    from .sweep import check_grid_size, parse_sweep, run_sweep

    grid = parse_sweep(args.sweep)
    if camp is not None and camp.sweep:
        grid = {**{k: list(v) for k, v in camp.sweep.items()}, **grid}
    if grid:
        n_var = check_grid_size(grid)
        if not args.quiet:
            print(
                f"sweep plan: {n_var} variant(s) of {', '.join(grid)}, each a full verification "
                "(the plan of each follows)",
                file=sys.stderr,
                flush=True,
            )
        if out_dir is None:
            raise UsageError("--sweep: give --out DIR for the table, the plot and the reports")
    from ..io import RunFolder

    run = None
    if out_dir is not None:  # refuses another spec's folder; swapped in whole at the end
        run = RunFolder(
            out_dir,
            command="verify",
            spec_path=args.target,
            force=args.force,
            argv=getattr(args, "argv", None),
            resumable=True,
        )
    with run if run is not None else contextlib.nullcontext():
        if grid:
            assert run is not None
            if camp is not None:
                from .campaign import campaign_base_data

                base = campaign_base_data(args.target, camp)
            else:
                from ..spec import parse_yaml
                from .campaign import read_input

                base, _ = parse_yaml(read_input(Path(args.target)), source=args.target)
            code, _rows = run_sweep(
                base,
                grid,
                run.staging,
                source=source,
                campaign=camp,
                campaign_path=args.target,
                verify_kw=verify_kw,
                shard_dir=run.shards,
                shown=run.final,
                progress_for=None if args.quiet else _progress,
            )
            from ..report_html import INDEX, input_texts, sweep_page, write_page

            body = sweep_page(
                run.staging, spec.name, _rows, list(grid), input_texts(args.target, camp)
            )
            write_page(run.staging / INDEX, f"geocbf verify sweep: {spec.name}", body)
            run.commit({"kind": "sweep", "spec_name": spec.name})
            return code
        report = verify_spec(
            spec,
            source=source,
            shard_dir=None if run is None else run.shards,
            **verify_kw,
        )
        code = report.exit_code
        if camp is not None:
            report.data["campaign"] = compare(camp, report, args.target)
            code = 0 if report.data["campaign"]["matches"] else 1
        replay = f"geocbf verify {shlex.quote(args.target)} --replay"
        if run is not None:
            from ..report_html import INDEX, input_texts, verify_page, write_page

            report.write(run.staging / "report.json")
            images = []
            bb = report.data["certificate"].get("branch_and_bound")
            if bb is not None:  # verify --certify --out: the refinement plot
                from .certify import save_levels_plot

                levels = run.staging / "certify_levels.png"
                if save_levels_plot(bb, levels):  # False: not certifiable, no levels, no file
                    images.append((levels, "certified and undecided volume by depth"))
            from .plots import save_verify_plots  # margins and states on the manifold

            images.extend(save_verify_plots(spec, report.data, run.staging))
            body = verify_page(report, input_texts(args.target, camp), replay, images)
            write_page(run.staging / INDEX, f"geocbf verify: {spec.name}", body)
            run.commit({"kind": "report", "spec_name": spec.name})
    if json_path is not None:  # after the commit: never inside a folder about to be swapped
        report.write(json_path)
    print(report.text(replay=replay))
    if report.counterexamples:
        print(fallback_note(spec.qp.fallback))
    return code


FALLBACK_MEANING = {
    "zero": (
        "v = 0, so the applied input is u = u_ff, the feed-forward alone (clipped into the "
        "input bounds): the paper's choice, with no safety guarantee"
    ),
    "least_violation": (
        "the v within the input bounds that minimises the largest CBF-row violation"
    ),
}
"""What each ``qp.fallback`` applies at a state where the QP is infeasible (MATH.md 4)."""


def fallback_note(fallback: str) -> str:
    """The line printed after counterexamples: what the controller applies at those states."""
    return (
        f"note: at an infeasible state the controller applies its fallback (qp.fallback = "
        f"{fallback}): {FALLBACK_MEANING.get(fallback, 'see the docs')}"
    )


def _is_verify_output(data: Any) -> bool:
    """A previous ``verify --json`` output: a report or a replayed state."""
    return isinstance(data, dict) and (
        {"verdict", "checks", "feasibility"} <= data.keys()
        or {"margin", "linprog_margin", "infeasible"} <= data.keys()
    )


def _check_outputs(args: argparse.Namespace) -> tuple[Path | None, Path | None]:
    """``(json path, out folder)``, refused before the run when writing them would lose data."""
    from ..io import check_output_file

    json_path = None
    if args.json_path is not None:
        json_path = Path(args.json_path)
        if args.json_path != "-" and not json_path.parent.is_dir():
            raise UsageError(f"--json: folder {json_path.parent} does not exist; create it first")
        check_output_file(
            args.json_path,
            "--json",
            force=args.force,
            ours=_is_verify_output,
            what="a geocbf verify report",
        )
    out_dir = None if args.out is None else Path(args.out)
    if json_path is not None and out_dir is not None and args.json_path != "-":
        j = Path(os.path.realpath(json_path))
        o = Path(os.path.realpath(out_dir))
        if j.is_relative_to(o):
            raise UsageError(
                f"--json: {json_path} is inside --out {out_dir}, which holds the run's own "
                f"report.json; give a path outside it"
            )
    return json_path, out_dir
