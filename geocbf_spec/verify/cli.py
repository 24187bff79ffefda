"""``geocbf verify SPEC_OR_CAMPAIGN``: the command-line front end of the verifier.

Exit codes: a spec exits with its verdict's code (0 pass, 1 fail, 3 inconclusive); a campaign
exits 0 when the result matches its expectation and 1 when it does not; a sweep (``--sweep`` or a
campaign with a ``sweep:`` block) exits 0 if every variant passes, 1 if any fails and 3
otherwise; ``--replay`` exits 1 when the replayed state is infeasible and 0 otherwise; 2 is
invalid input (spec, campaign, options, a sweep variant that does not validate).

Scale: ``--workers K`` (processes) or ``--scheduler tcp://host:8786`` (an existing Dask cluster)
run the deterministic feasibility shards; ``--out DIR`` keeps every finished shard under
``DIR/shards`` so a rerun resumes (the report is identical in every case). ``--out`` refuses a
folder of another spec's run and ``--json`` an existing file that is not a verify report, unless
``--force`` (:class:`geocbf_spec.io.RunFolder`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UsageError

__all__ = ["add_verify_parser", "cmd_verify", "replay_state"]


def add_verify_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``verify`` subcommand to an argparse subparsers object."""
    s = subparsers.add_parser(
        "verify",
        help="check Prop. 2's assumptions and Remark 5 (feasibility, singular set, Lipschitz)",
        description=(
            "Verify a spec (or run a campaign file from verify/): exact QP feasibility margins "
            "on sampled states of the safe set, the singular set D, a Lipschitz audit of the "
            "controller and the initial state. Exit 0 pass / 1 fail / 3 inconclusive (a "
            "campaign: 0 when it matches its expectation, 1 when not; a sweep: 0 when every "
            "variant passes, 1 when any fails, 3 otherwise; 2 invalid input). The report is "
            "identical for any --workers, --scheduler or resumed --out run."
        ),
    )
    s.add_argument("target", metavar="SPEC_OR_CAMPAIGN", help="a spec YAML or a campaign YAML")
    s.add_argument("--samples", type=int, help="states drawn from K (default: the spec's)")
    s.add_argument("--seed", type=int, help="sampling seed (default: the spec's)")
    s.add_argument("--json", dest="json_path", metavar="PATH", help="write the JSON report here")
    s.add_argument(
        "--workers", type=int, default=1, help="processes (the report does not depend on it)"
    )
    s.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the feasibility shards on an existing Dask cluster, e.g. tcp://host:8786 "
        "(needs geocbf[dask]; the report does not depend on it)",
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
    s.set_defaults(func=cmd_verify)
    return s


def _progress(label: str) -> Any:
    tty = sys.stderr.isatty()
    last = {"p": -1}

    def cb(frac: float) -> None:
        pct = int(100 * frac)
        step = 1 if tty else 25
        if pct // step == last["p"]:
            return
        last["p"] = pct // step
        if tty:
            sys.stderr.write(f"\r{label}: {pct:3d}%" + ("\n" if pct >= 100 else ""))
        else:
            sys.stderr.write(f"{label}: {pct}%\n")
        sys.stderr.flush()

    return cb


def _load(target: str) -> tuple[Any, Any, str]:
    """``(campaign or None, spec, source)``."""
    from ..api import load_spec
    from ..errors import SpecError
    from ..spec import parse_yaml
    from .campaign import is_campaign, load_campaign

    p = Path(target)
    if not p.is_file():
        raise SpecError(f"{target}: the file does not exist", file=target)
    data, _ = parse_yaml(p.read_bytes(), source=target)
    if is_campaign(data):
        camp, spec, source = load_campaign(p, data)
        return camp, spec, source
    return None, load_spec(p), target


def replay_state(spec: Any, state: dict[str, Any]) -> dict[str, Any]:
    """Re-check one state: exact margin, independent LP margin, the QP backend's status.

    Parameters
    ----------
    spec
        The spec.
    state
        ``{"q": ..., "v": ..., "t": ...}`` (``t`` is recorded; feasibility does not depend on it).

    Returns
    -------
    dict
        ``margin``, ``linprog_margin``, ``qp_status``, ``qp_feasible``, ``infeasible``,
        ``binding_rows``, ``g``, ``h``.
    """
    from ..errors import StateError
    from .context import VerifyContext
    from .core import _audit_controller, _binding_names, recheck_state

    ctx = VerifyContext(spec, 0)
    try:
        q = np.asarray(state["q"], dtype=float)
        v = np.asarray(state["v"], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"--replay: expected {{'q': [...], 'v': [...]}}, got {state!r}") from exc
    qp = _audit_controller(ctx)
    qp.check_state(q, v)  # StateError (exit 2) when not on the manifold
    an = ctx.analyse(q[None], v[None])
    out = {
        "t": float(state.get("t", 0.0)),
        "margin": float(an.margin.margin[0]),
        "binding_rows": _binding_names(ctx, an.margin.lam[0]),
        "in_C": bool(an.in_c[0]),
        "g": an.rows.g[0].tolist(),
        "h": an.rows.h[0].tolist(),
        "input_box": {"lower": ctx.lo.tolist(), "upper": ctx.hi.tolist()},
    }
    try:
        out.update(recheck_state(ctx, q, v, qp))
    except StateError as exc:  # pragma: no cover
        raise UsageError(f"--replay: {exc}") from exc
    out["infeasible"] = out["margin"] < -ctx.tol.audit_margin
    return out


def cmd_verify(args: argparse.Namespace) -> int:
    """Run ``geocbf verify`` (see the module doc for the exit codes)."""
    from .campaign import compare
    from .core import verify_spec

    if args.samples is not None and args.samples < 1:
        raise UsageError(f"--samples: expected an integer >= 1, got {args.samples}")
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed: expected an integer >= 0, got {args.seed}")
    if args.workers < 1:
        raise UsageError(f"--workers: expected an integer >= 1, got {args.workers}")
    json_path, out_dir = _check_outputs(args)
    if args.scheduler is not None and args.workers > 1:
        raise UsageError("--scheduler and --workers: give one (the cluster has its own workers)")
    camp, spec, source = _load(args.target)
    if args.replay is not None:
        try:
            state = json.loads(args.replay)
        except json.JSONDecodeError as exc:
            raise UsageError(f"--replay: not valid JSON ({exc.msg}): {args.replay!r}") from None
        if not isinstance(state, dict):
            raise UsageError(f"--replay: expected a JSON object with q and v, got {args.replay!r}")
        out = replay_state(spec, state)
        from ..textsafe import for_terminal

        print(
            f"replay {for_terminal(args.target)}: margin {out['margin']:.6g} (linprog "
            f"{out['linprog_margin']:.6g}), QP {out.get('qp_status')} "
            f"(feasible {out.get('qp_feasible')}), in C {out['in_C']}, binding "
            f"{out['binding_rows']} -> {'INFEASIBLE' if out['infeasible'] else 'feasible'}"
        )
        if json_path is not None:
            from ..io import write_json

            write_json(json_path, out)
        return 1 if out["infeasible"] else 0
    options: dict[str, Any] = camp.settings.options() if camp is not None else {}
    samples = args.samples if args.samples is not None else options.pop("samples", None)
    seed = args.seed if args.seed is not None else options.pop("seed", None)
    options.pop("samples", None)
    options.pop("seed", None)
    progress = None if args.quiet else _progress("verify: feasibility sampling")
    verify_kw: dict[str, Any] = dict(
        samples=samples,
        seed=seed,
        workers=args.workers,
        progress=progress,
        scheduler=args.scheduler,
        **options,
    )
    from .sweep import parse_sweep, run_sweep

    grid = parse_sweep(args.sweep)
    if camp is not None and camp.sweep:
        grid = {**{k: list(v) for k, v in camp.sweep.items()}, **grid}
    if grid and out_dir is None:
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

                base, _ = parse_yaml(Path(args.target).read_bytes(), source=args.target)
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
            )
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
        if run is not None:
            report.write(run.staging / "report.json")
            run.commit({"kind": "report", "spec_name": spec.name})
    if json_path is not None:  # after the commit: never inside a folder about to be swapped
        report.write(json_path)
    replay = f"geocbf verify {shlex.quote(args.target)} --replay"
    print(report.text(replay=replay))
    return code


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
