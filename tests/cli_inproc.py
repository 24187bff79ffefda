"""``geocbf ARGS`` run in the test's own process, for tests of what the CLI prints and writes.

A fresh interpreter costs about 2 core-s before the command starts (numpy, scipy, numba and
the cached kernels imported again): the tests whose subject is a fresh process (what gets
imported, umask, signals, a closed or full stdout, a real exit) keep ``subprocess``; the others,
which check the exit code, the output and the files of a command, call :func:`run_cli`.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*argv: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    """``geocbf_spec.cli.main(argv)`` in ``cwd`` with stdout and stderr captured: the exit
    code, stdout and stderr in the form ``subprocess.run(..., capture_output=True,
    text=True)`` returns them (argparse's usage errors exit through ``SystemExit``: its code)."""
    from geocbf_spec.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse: --help, usage errors
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    return subprocess.CompletedProcess(["geocbf", *argv], code, out.getvalue(), err.getvalue())
