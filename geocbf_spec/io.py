"""Atomic output writing: a temporary file in the target folder, then ``os.replace``.

An interrupted run never leaves a half-written file; readers see the old file or the new one.
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .errors import OutputError, UsageError

__all__ = ["atomic_write", "ensure_writable_dir", "write_json", "write_npz", "write_text"]

_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write(path: Path, writer: Callable[[Any], None], mode: str = "w") -> None:
    """Call ``writer(fileobj)`` to a temp file beside ``path``, then rename it over ``path``."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder; choose a file name")
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise OutputError(
            f"cannot write {path}: {exc.strerror or exc} (in folder {path.parent}); choose "
            "another path"
        ) from None
    try:
        # mkstemp makes the file 0600; give the output the mode an ordinary write would (the
        # mode of the file it replaces, else 0666 less the umask).
        try:
            bits = stat.S_IMODE(os.stat(path).st_mode)
        except OSError:
            bits = 0o666 & ~_UMASK
        with os.fdopen(fd, mode) as fh:
            os.fchmod(fh.fileno(), bits)
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):  # disk full, quota, permissions: the old file is intact
            raise OutputError(
                f"cannot write {path}: {exc.strerror or exc}; the previous file (if any) is "
                "unchanged: free some space or choose another folder"
            ) from exc
        raise


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON atomically (numpy arrays become lists; NaN is refused)."""
    text = json.dumps(data, indent=2, default=_default, allow_nan=False)
    atomic_write(path, lambda fh: fh.write(text + "\n"))


def write_text(path: Path, text: str) -> None:
    """Write text atomically."""
    atomic_write(path, lambda fh: fh.write(text))


def write_npz(path: Path, **arrays: Any) -> None:
    """``np.savez_compressed`` atomically."""
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays), mode="wb")


def ensure_writable_dir(path: Path, option: str = "--out") -> Path:
    """Create ``path`` (and parents) and check it is a writable folder, else :class:`UsageError`."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option}: {path} exists and is not a folder; choose another path")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option}: cannot create folder {path}: {exc.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: folder {path} is not writable; choose another path")
    return path
