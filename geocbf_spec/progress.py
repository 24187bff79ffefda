"""Progress of a long run on stderr, shared by ``simulate`` and ``verify``."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

__all__ = ["format_duration", "progress_printer"]


def format_duration(s: float) -> str:
    """A duration in seconds as short text (``"< 1 s"``, ``"42 s"``, ``"3 min"``, ``"1.5 h"``)."""
    if s < 1:
        return "< 1 s"
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 2 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} days"


def progress_printer(label: str, every: int = 10) -> Callable[[float], None]:
    """A callback ``cb(fraction done)`` printing ``label: N%`` and an ETA to stderr.

    In place on a terminal (every 1%); otherwise a line every ``every`` percent and at least one
    a minute, so a long run in a log is never silent.
    """
    tty = sys.stderr.isatty()
    t0 = time.monotonic()
    last = {"p": -1, "t": t0}

    def cb(frac: float) -> None:
        pct = int(100 * frac)
        step = 1 if tty else every
        now = time.monotonic()
        if pct // step == last["p"] and (tty or now - last["t"] < 60.0):
            return
        last["p"] = pct // step
        last["t"] = now
        eta = ""
        if 0 < frac < 1:
            eta = f", ETA {format_duration((now - t0) * (1 - frac) / frac)}"
        if tty:
            sys.stderr.write(f"\r{label}: {pct:3d}%{eta}\033[K" + ("\n" if pct >= 100 else ""))
        else:
            sys.stderr.write(f"{label}: {pct}%{eta}\n")
        sys.stderr.flush()

    return cb
