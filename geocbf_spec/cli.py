"""Command-line front end: ``geocbf schema | check | simulate | verify``.

Exit codes (SPEC.md): 0 success / pass, 1 verification failed, 2 invalid input (spec, file,
options, outputs; also a full disk under stdout), 3 inconclusive; 4 is an internal error (a bug:
please report it); 130 interrupted; 141 stdout closed early (``| head``), quietly, as for a
program killed by SIGPIPE. Errors are one readable message on stderr, never a traceback
(``--debug`` shows it).
"""

from __future__ import annotations

import argparse
import errno
import io
import json
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import GeocbfError, UsageError
from .io import check_path_args, package_version
from .progress import progress_printer
from .textsafe import for_terminal, message_for_terminal, tolerant_streams

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_INCONCLUSIVE, EXIT_INTERNAL = 0, 1, 2, 3, 4
EXIT_BROKEN_PIPE = 141
"""stdout closed before the output was written (``geocbf ... | head``): 128 + SIGPIPE, the
status a shell shows for a program killed by SIGPIPE; nothing is printed."""


class _Parser(argparse.ArgumentParser):
    """argparse that raises UsageError (exit 2, one line) instead of printing usage and exiting."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message} (see --help)")


# Start-up: building the parser imports nothing heavy (tests/test_cli_startup.py), so that
# ``--help``, ``--version`` and a mistyped option answer in a fraction of a second; numba, scipy,
# pydantic and the models are imported by the command that needs them. The two texts below that
# need such a module are computed when they are shown.
class _VersionAction(argparse.Action):
    """``--version``: the package's version and which solve the compiled step uses (issue 17);
    the latter asks :mod:`geocbf_spec.fast.cdaqp` (numba), so only when the option is given."""

    def __init__(self, option_strings: Sequence[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, *_args: Any, **_kw: Any) -> None:
        from .fast.cdaqp import status_line

        # as argparse's own "version" action prints it: filled to the width, on stdout, exit 0
        formatter = parser.formatter_class(prog=parser.prog)
        formatter.add_text(f"geocbf {package_version()} ({status_line()})")
        sys.stdout.write(formatter.format_help())
        parser.exit()


class _MaxStepsAction(argparse.Action):
    """``--max-steps`` (stores its value): the help names the default limit, read from the spec
    models' module (pydantic) when the help is formatted, not when the parser is built."""

    def __call__(
        self, _parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any, *_: Any
    ) -> None:
        setattr(namespace, self.dest, values)

    @property  # type: ignore[override]
    def help(self) -> str:
        from .spec.models import INTERACTIVE_MAX_STEPS

        return (
            "refuse runs of more integration steps (t_final/dt times the number of "
            f"controllers) than this; default {INTERACTIVE_MAX_STEPS:.3g}"
        )

    @help.setter
    def help(self, _value: str | None) -> None:
        pass  # argparse.Action.__init__ assigns it; the text is the property's


# ---------------------------------------------------------------------------------------- schema
def cmd_schema(args: argparse.Namespace) -> int:
    from .io import write_text
    from .spec import spec_json_schema

    text = json.dumps(spec_json_schema(), indent=2) + "\n"
    if args.out is not None:  # a file, a device, a FIFO or - (stdout)
        write_text(Path(args.out), text)
    else:
        sys.stdout.write(text)
    return EXIT_OK


# ----------------------------------------------------------------------------------------- check
def _fmt(x: Any) -> str:
    return np.array2string(
        np.asarray(x, dtype=float), precision=4, suppress_small=True, max_line_width=200
    )


def cmd_check(args: argparse.Namespace) -> int:
    from . import compile_spec, load_any_spec
    from .build import initial_state
    from .spec.product import ProductSpec

    spec = load_any_spec(args.spec)
    if isinstance(spec, ProductSpec):  # the spec layer told the forms apart
        from .cli_product import check_product

        return check_product(args.spec, spec)
    ctrl = compile_spec(spec)
    q0, v0 = initial_state(spec)
    rows = ctrl.evaluate(0.0, q0, v0)
    man = ctrl.manifold
    c1 = ctrl.clf.c1(man.lambda_min)
    sysd = spec.system.model_dump()
    print(f"spec      {for_terminal(args.spec)}: {for_terminal(repr(spec.name))} -- OK")
    print(
        f"system    {man.name}: "
        + ", ".join(f"{k}={v}" for k, v in sysd.items() if k != "manifold")
    )
    print(f"reference {spec.reference.kind}")
    print(
        f"control   {ctrl.kind} (kp={ctrl.kp:g}, kd={ctrl.kd:g}), backend {ctrl.backend_name}, "
        f"fallback {ctrl.fallback}, bounds "
        f"{'none' if ctrl.bounds is None else _fmt(ctrl.bounds[0]) + '..' + _fmt(ctrl.bounds[1])}"
    )
    from .verify.cli import FALLBACK_MEANING

    print(
        f"fallback  {ctrl.fallback}: where the QP is infeasible, {FALLBACK_MEANING[ctrl.fallback]}"
    )
    print(
        f"CLF       alpha={ctrl.clf.alpha:g} eps={ctrl.clf.eps:g} eta={ctrl.clf.eta:g}  "
        f"c1={c1:.4g} (> 0: V is positive definite)"
    )
    print(
        f"initial   V={float(rows.V):.6g}  tracking error "
        f"{float(man.distance(q0, ctrl.reference(0.0).p)):.4g}"
    )
    if ctrl.constraints.size == 0:
        print("constraints: none")
    else:
        print(f"{'constraint':<20}{'gamma':>8}{'mu':>8}{'g(x0)':>12}{'h(x0)':>12}  shape")
        cs = ctrl.constraints
        degree = [2] * cs.size
        for blk in cs.blocks:
            for i in blk.index:
                degree[int(i)] = blk.shape.relative_degree
        for i in range(cs.size):
            # a relative-degree-1 shape (speed) has no gamma: h = g
            gamma = f"{cs.gamma[i]:>8.3g}" if degree[i] == 2 else f"{'-':>8}"
            print(
                f"{for_terminal(cs.names[i]):<20}{gamma}{cs.mu[i]:>8.3g}"
                f"{float(rows.g[i]):>12.5g}{float(rows.h[i]):>12.5g}  "
                f"{for_terminal(cs.describe(i))}"
            )
    print("initial state is in the interior of the safe set (Prop. 2 (i)): every g >= 0, h > 0")
    from .build import feedforward_bound_conflicts, moving_reference_conflicts

    for note in moving_reference_conflicts(spec, man, ctrl.constraints, ctrl.reference):
        print(f"warning   {for_terminal(note)}")  # moving constraints: a warning, not a failure
    for note in feedforward_bound_conflicts(spec, man, ctrl.clf, ctrl.reference):
        print(f"warning   {for_terminal(note)}")  # u_ff outside the box: a warning, not a failure
    return EXIT_OK


# -------------------------------------------------------------------------------------- simulate
def _count(text: str) -> int:
    """argparse type of a step count: a positive integer, also written as 5e7 or 50_000_000."""
    try:
        value = float(text)
        ok = value.is_integer() and value >= 1
    except (ValueError, OverflowError):
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(
            f"expected a positive integer number of steps (e.g. 50000000 or 5e7), got {text!r}"
        )
    return int(value)


def _max_steps_option(api: Any, max_steps: int) -> dict[str, int]:
    """``{"max_steps": N}`` if the simulate API takes that limit (so that it agrees with ours)."""
    import inspect

    return {"max_steps": max_steps} if "max_steps" in inspect.signature(api).parameters else {}


def cmd_simulate(args: argparse.Namespace) -> int:
    from . import CONTROLLER_KINDS, load_any_spec
    from .api import simulate_product_spec, simulate_spec
    from .build import input_bounds
    from .io import write_json, write_npz
    from .products import product_input_bounds
    from .spec.product import ProductSpec

    spec = load_any_spec(args.spec)
    product = isinstance(spec, ProductSpec)  # the spec layer told the forms apart
    bounds = (product_input_bounds if product else input_bounds)(spec)
    kinds: list[str] = []
    for k in args.controller or [spec.controller.kind]:
        for part in k.split(","):
            if part == "all":
                kinds.extend(CONTROLLER_KINDS)
            elif part not in CONTROLLER_KINDS:
                raise UsageError(
                    f"--controller: expected one of {', '.join(CONTROLLER_KINDS)} "
                    f"or all, got {part!r}"
                )
            else:
                kinds.append(part)
    kinds = list(dict.fromkeys(kinds))
    if args.t_final is not None and not 0 < args.t_final < float("inf"):
        raise UsageError(f"--t-final: expected a positive number, got {args.t_final}")
    if args.dt is not None and not 0 < args.dt < float("inf"):
        raise UsageError(f"--dt: expected a positive number, got {args.dt}")
    if args.record_every < 1:
        raise UsageError(f"--record-every: expected an integer >= 1, got {args.record_every}")
    t_final = args.t_final if args.t_final is not None else spec.simulation.t_final
    dt = args.dt if args.dt is not None else spec.simulation.dt
    if dt > t_final:
        raise UsageError(f"--dt: expected dt <= t_final = {t_final:g}, got dt = {dt:g}")
    from .spec.models import INTERACTIVE_MAX_STEPS, MAX_RECORDS, MAX_STEPS

    if t_final / dt > MAX_STEPS:
        raise UsageError(
            f"--dt/--t-final: expected at most {MAX_STEPS:g} steps t_final/dt, got "
            f"{t_final / dt:.3g}; increase --dt or shorten --t-final"
        )
    n_steps = round(t_final / dt)  # per controller, as simulate() counts them
    max_steps = INTERACTIVE_MAX_STEPS if args.max_steps is None else args.max_steps
    if n_steps * len(kinds) > max_steps:
        raise UsageError(
            f"simulate: the run needs about {n_steps * len(kinds):.3g} steps (t_final/dt = "
            f"{t_final:g}/{dt:g} = {n_steps:.3g} for each of {len(kinds)} controller(s)), more "
            f"than the limit {max_steps:.3g}; pass --max-steps {n_steps * len(kinds)} to run "
            "it anyway, or increase --dt / shorten --t-final"
        )
    records = (n_steps // args.record_every + 2) * len(kinds)
    if records > MAX_RECORDS:
        every = n_steps // (MAX_RECORDS // len(kinds) - 1) + 1
        raise UsageError(
            f"--record-every: the run would keep about {records:.3g} recorded states in memory "
            f"(more than {MAX_RECORDS:.3g}, several GB); pass --record-every {every} or more"
        )
    animate = args.animate or args.animate_speed is not None
    if animate:  # a bad --animate-speed is refused before anything runs
        from .animate import plan_frames

        plan_frames(t_final, args.animate_speed)
    from .io import RunFolder
    from .report_html import INDEX, input_texts, simulate_page, write_page

    texts = input_texts(args.spec)  # the spec as it was run (not as it is at the end)
    out = Path(args.out)
    with RunFolder(
        out,
        command="simulate",
        spec_path=args.spec,
        force=args.force,
        argv=getattr(args, "argv", None),
    ) as run:  # refuses another run's folder before anything runs; swapped in whole at the end
        base = run.staging
        dirs = {k: base if len(kinds) == 1 else base / k for k in kinds}
        if not args.quiet:
            from .fast import kernels_cached

            if not kernels_cached():
                print(
                    "compiling the control kernels (first use: 10-40 s; cached afterwards)",
                    file=sys.stderr,
                )
        runs = []
        for k in kinds:
            d = dirs[k]
            d.mkdir(exist_ok=True)
            progress = None if args.quiet else progress_printer(f"simulate {k}")
            if not args.quiet:
                print(
                    f"simulate {k}: {n_steps} steps (dt = {dt:g} s to t = {t_final:g} s)",
                    file=sys.stderr,
                )
            r = (simulate_product_spec if product else simulate_spec)(
                spec,
                kind=k,
                t_final=args.t_final,
                dt=args.dt,
                record_every=args.record_every,
                progress=progress,
                **_max_steps_option(simulate_spec, max_steps),
            )
            write_npz(
                d / "trajectory.npz",
                t=r.t,
                q=r.q,
                v=r.v,
                u=r.u,
                V=r.V,
                g=r.g,
                h=r.h,
                status=r.status.astype(str),
                delta=r.delta,
                tracking_error=r.tracking_error,
                manifold_error=r.manifold_error,
                q_ref=r.q_ref,
                solve_time=r.solve_time,
            )
            summary = r.summary(jump_threshold=spec.simulation.jump_threshold, input_bounds=bounds)
            summary["spec"] = str(args.spec)
            if not args.no_plots:
                if product:
                    from .plots_product import plot_product_all as plot_all
                else:
                    from .plots import plot_all

                summary["plots"] = [str(p.name) for p in plot_all([r], d, spec, bounds)]
            write_json(d / "summary.json", summary)
            runs.append((r, summary))
        if len(kinds) > 1:
            if not args.no_plots:
                if product:
                    from .plots_product import plot_product_all as plot_all
                else:
                    from .plots import plot_all

                plot_all([r for r, _ in runs], base, spec, bounds)
            write_json(base / "comparison.json", [s for _, s in runs])
        anim = None
        if animate:
            from .animate import write_animation

            anim = write_animation([r for r, _ in runs], base, spec, args.animate_speed)
        body = simulate_page(base, spec, [s for _, s in runs], texts, anim)
        write_page(base / INDEX, f"geocbf simulate: {spec.name}", body)
        run.commit({"spec_name": spec.name, "controllers": kinds})
    # One-screen summary table.
    print(
        f"{for_terminal(spec.name)}: t_final={runs[0][0].t[-1]:g}s, outputs in {for_terminal(out)}"
    )
    print(
        f"{'controller':<15}{'safe':<6}{'min g':>11}{'final err':>11}{'manifold err':>14}"
        f"{'fallback steps':>16}{'max|u_j|':>10}{'jumps':>7}{'step us':>9}  stop"
    )
    for _r, s in runs:
        print(
            f"{s['controller']:<15}{'yes' if s['safe'] else 'NO':<6}"
            f"{min(s['min_g'], default=float('nan')):>11.4g}{s['final_tracking_error']:>11.3g}"
            f"{s['max_manifold_error']:>14.2e}{s['infeasible_steps']:>16d}{s['max_abs_u']:>10.3g}"
            f"{s['input_jumps']:>7d}{s['median_step_time_us']:>9.0f}  {s['stop_reason']}"
            + ("  FLAGGED" if s["flags"] else "")
        )
    limits = {f"{s['input_jump_threshold']:.3g}" for _r, s in runs}
    if spec.simulation.jump_threshold is not None:
        why = "simulation.jump_threshold"
    elif spec.qp.input_bounds is not None:
        why = "default: a tenth of the input box's widest component; simulation.jump_threshold"
    else:
        why = "default: a tenth of the run's input range; simulation.jump_threshold"
    limit = (
        f"{limits.pop()} ({why})"
        if len(limits) == 1
        else f"its run's input_jump_threshold in summary.json ({why})"
    )
    print(
        "max|u_j|: the largest input component over the run (inf-norm); jumps: steps where "
        f"some u_j changes by more than {limit}"
    )
    for _r, s in runs:
        for flag in s["flags"]:
            print(f"flag      {s['controller']}: {for_terminal(flag)}")
    if anim is not None:
        from .animate import animation_note

        print(f"animation {for_terminal(out / anim.name)} ({animation_note(out / anim.name)})")
    print(f"report    {for_terminal(out / INDEX)} (one self-contained page)")
    return EXIT_OK


# ------------------------------------------------------------------------------------ stdout
def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that Python's final flush does not fail a second time."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        pass  # stdout is not a file (captured): nothing to silence


def _stdout_full(exc: BaseException) -> bool:
    """Report a full disk under stdout (an OSError without a file name) and silence stdout."""
    if not (isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)):
        return False
    if exc.filename is not None:
        return False
    print("error: no space left on device while writing stdout", file=sys.stderr)
    _silence_stdout()
    return True


# ---------------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="geocbf",
        description="Geometric CLF-CBF-QP controllers: check, simulate, verify a YAML spec.",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.add_argument(
        "--version", action=_VersionAction, help="show program's version number and exit"
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("schema", help="print the JSON Schema of the spec format")
    s.add_argument("--out", help="write to this file instead of stdout")
    s.set_defaults(func=cmd_schema)

    s = sub.add_parser("check", help="validate a spec and print a summary")
    s.add_argument("spec")
    s.set_defaults(func=cmd_check)

    s = sub.add_parser(
        "simulate", help="closed-loop simulation; trajectory.npz, summary.json, plots"
    )
    s.add_argument("spec")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument(
        "--controller",
        action="append",
        help="controller kind (repeat, comma-separate, or 'all'); default: the spec's",
    )
    s.add_argument("--t-final", type=float, dest="t_final")
    s.add_argument("--dt", type=float)
    s.add_argument("--record-every", type=int, default=1, dest="record_every")
    s.add_argument(
        "--max-steps",
        type=_count,
        dest="max_steps",
        action=_MaxStepsAction,
    )
    s.add_argument(
        "--force",
        action="store_true",
        help="replace the run already in --out, whole (never a folder of non-geocbf files)",
    )
    s.add_argument("--no-plots", action="store_true", dest="no_plots")
    s.add_argument(
        "--animate",
        action="store_true",
        help="also write animation.mp4 (animation.gif without ffmpeg) of the first QP "
        "controller's motion",
    )
    s.add_argument(
        "--animate-speed",
        type=float,
        dest="animate_speed",
        metavar="X",
        help="run seconds per animation second (implies --animate; default: real time, or the "
        "speed-up that keeps the animation within 200 frames)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=cmd_simulate)

    from .testing.cli import add_testgen_parser
    from .verify.cli import add_verify_parser

    add_verify_parser(sub)
    add_testgen_parser(sub)

    s = sub.add_parser("completion", help="print a shell completion script (bash)")
    s.add_argument("shell", choices=["bash"], help="the shell (zsh: use bashcompinit)")
    s.set_defaults(func=cmd_completion)
    return p


def cmd_completion(args: argparse.Namespace) -> int:
    from .completion import bash_script

    sys.stdout.write(bash_script(build_parser()))
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``geocbf`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    tolerant_streams()
    try:
        args = build_parser().parse_args(argv)
        check_path_args(args)  # no empty path, no NUL byte, for every path option
        args.argv = argv  # recorded in run manifests
        code = int(args.func(args))
        sys.stdout.flush()  # a full disk or a closed pipe on stdout shows here, not at exit
        return code
    except GeocbfError as exc:
        if debug:
            traceback.print_exc()
        print(f"error: {message_for_terminal(exc)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed early (| head): quiet, like a program SIGPIPE kills
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except Exception as exc:  # a bug: one line, the traceback only with --debug
        if _stdout_full(exc):
            return EXIT_INPUT
        if debug:
            traceback.print_exc()
        print(
            f"internal error ({type(exc).__name__}): {message_for_terminal(exc)} -- please "
            "report this; rerun with "
            "--debug for the traceback",
            file=sys.stderr,
        )
        return EXIT_INTERNAL
    finally:  # stdout already failed (reported above): keep Python's exit flush from failing
        try:
            sys.stdout.flush()
        except (OSError, ValueError):
            _silence_stdout()


if __name__ == "__main__":
    sys.exit(main())
