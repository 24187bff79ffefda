"""Output writing: atomic files, special targets, and run folders written as one unit.

Files (:func:`atomic_write`). A regular file (or a new name) is written to a temporary file
beside it and renamed over it: readers see the old file or the new one, never a torn one, and a
failed write (disk full, Ctrl-C) leaves the old file and no temporary file. Only regular files are
ever replaced. Character devices (``/dev/null``), FIFOs, ``-`` (stdout) and links through
``/proc/*/fd`` (``/dev/stdout``) are written straight into, never replaced (a FIFO without a
reader is an error, not a hang). A symlink is followed: a regular target is replaced atomically at
its resolved path and the link itself stays. Folders, sockets, block devices, dangling links,
link loops and kernel files under ``/proc`` and ``/sys`` are refused with a message.

Run folders (:class:`RunFolder`, ``simulate --out`` and ``verify --out``). A run is written into
a temporary sibling folder and swapped in whole at the end, so an output folder holds one run,
never a mix of two, and a failed or interrupted run leaves the folder as it was. The folder is
locked while a run uses it (a second run fails at once, naming the first one's pid) and carries a
manifest, ``geocbf-run.json`` (command, spec path and SHA-256, argv, version, files), which is
checked before anything is written:

* an absent or empty folder is used;
* ``verify`` reuses a folder of a verify run of the same spec (same SHA-256 or same resolved
  path) or holding only ``shards/``: its finished shards stay in place, so a rerun resumes;
* anything else -- a previous ``simulate`` run even of the same spec, another spec's run, the
  results of an older geocbf -- needs ``--force``, which replaces the whole run;
* a folder holding files that are not geocbf outputs is refused even with ``--force`` (so that
  ``--out ~ --force`` can never delete a home folder).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
import stat
import sys
import tempfile
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from .errors import OutputError, UsageError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "RUN_MANIFEST",
    "RunFolder",
    "atomic_write",
    "check_output_file",
    "check_path",
    "check_path_args",
    "display_path",
    "ensure_writable_dir",
    "json_text",
    "write_json",
    "write_npz",
    "write_text",
]

_UMASK = os.umask(0o022)
os.umask(_UMASK)

RUN_MANIFEST = "geocbf-run.json"
"""Name of the manifest of a run folder."""
MANIFEST_FORMAT = 1
"""Version of the manifest layout."""
MAX_SNIFF_BYTES = 64 * 1024 * 1024
"""Largest manifest or existing ``--json`` file read to recognise it as geocbf's own output."""

PATH_OPTIONS = {"spec": "SPEC", "target": "SPEC_OR_CAMPAIGN", "out": "--out", "json_path": "--json"}
"""argparse destinations holding a path, and the option name used in messages."""

_STAGE = ".geocbf-stage-"
_NAME = 64
"""Characters of a name kept in the names of temporary files (a 255-byte name still works)."""
_OLD = ".geocbf-old-"
_DISPLAY: dict[str, str] = {}
"""Staging folder -> the output folder it becomes (messages name the final path)."""


# ------------------------------------------------------------------------------------ paths
def check_path(value: str, option: str) -> str:
    """Refuse an empty path or one with a NUL byte (:class:`UsageError`); return ``value``."""
    if value == "":
        raise UsageError(
            f"{option}: expected a path, got an empty string; give a name (. is the current folder)"
        )
    if "\x00" in value:
        raise UsageError(
            f"{option}: expected a path, got {value!r}, which contains a NUL byte (no file name "
            "can hold one)"
        )
    return value


def check_path_args(args: Any) -> None:
    """:func:`check_path` on every path option of parsed CLI arguments (:data:`PATH_OPTIONS`)."""
    for dest, option in PATH_OPTIONS.items():
        value = getattr(args, dest, None)
        if isinstance(value, str):
            check_path(value, option)


def display_path(path: str | Path) -> str:
    """``path`` as the user will see it: a staging folder is named by the folder it becomes."""
    s = str(path)
    for tmp, final in _DISPLAY.items():
        if s == tmp or s.startswith(tmp + os.sep):
            return final + s[len(tmp) :]
    return s


def _why(exc: OSError, shown: str) -> str:
    """The one-line cause of a failed write."""
    if exc.errno == errno.ENOSPC:
        return f"no space left on device while writing {shown}"
    if exc.errno == errno.EDQUOT:
        return f"disk quota exceeded while writing {shown}"
    if exc.errno == errno.EPIPE:
        return f"cannot write {shown}: its reader closed it before the output was written"
    return f"cannot write {shown}: {exc.strerror or exc}"


# ----------------------------------------------------------------------------- file targets
def _via_proc(path: str) -> bool:
    """Whether ``path`` or a link on its way is a ``/proc/<pid>/fd`` entry (an open stream)."""
    p = os.path.abspath(path)
    for _ in range(40):
        parent = os.path.realpath(os.path.dirname(p))
        if parent == "/proc" or parent.startswith("/proc/"):
            return True
        if not os.path.islink(p):
            return False
        p = os.path.join(parent, os.readlink(p))
    return False


def _target(path: str, shown: str) -> tuple[str, str]:
    """``(kind, where)``: ``new``/``regular`` (atomic at ``where``), ``device``/``fifo``/
    ``stream`` (written into); anything else raises :class:`OutputError`."""
    try:
        lst = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return "new", path
    except OSError as exc:
        raise OutputError(f"{_why(exc, shown)}; choose another path") from None
    st = lst
    if stat.S_ISLNK(lst.st_mode):
        try:
            st = os.stat(path)
        except FileNotFoundError:
            raise OutputError(
                f"cannot write {shown}: it is a symlink to {os.readlink(path)!r}, which does not "
                "exist; create the target or remove the link"
            ) from None
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise OutputError(
                    f"cannot write {shown}: it is a symlink loop; remove the link or choose "
                    "another path"
                ) from None
            raise OutputError(f"{_why(exc, shown)}; choose another path") from None
    mode = st.st_mode
    if stat.S_ISCHR(mode):
        return "device", path
    if stat.S_ISFIFO(mode):
        return "fifo", path
    if stat.S_ISDIR(mode):
        raise OutputError(f"cannot write {shown}: it is a folder; choose a file name")
    if stat.S_ISSOCK(mode):
        raise OutputError(f"cannot write {shown}: it is a socket; choose a regular file")
    if stat.S_ISBLK(mode):
        raise OutputError(
            f"cannot write {shown}: it is a block device (a disk); choose a regular file"
        )
    if not stat.S_ISREG(mode):  # pragma: no cover - doors, whiteouts
        raise OutputError(f"cannot write {shown}: not a regular file; choose another path")
    if stat.S_ISLNK(lst.st_mode) and _via_proc(path):
        return "stream", path  # /dev/stdout redirected to a file: append, never replace
    real = os.path.realpath(path)
    if re.match(r"/(proc|sys)(/|$)", real):
        raise OutputError(f"cannot write {shown}: it is a kernel file ({real}); choose a file")
    try:
        same = os.path.samestat(os.stat(real), st)
    except OSError:
        same = False
    if not same:
        raise OutputError(f"cannot write {shown}: cannot resolve its link; give the target path")
    return "regular", real


def _write_into(path: str, writer: Callable[[Any], None], mode: str, kind: str, shown: str) -> None:
    """Write into a device, FIFO or stream without creating, truncating or replacing it."""
    flags = os.O_WRONLY | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    if kind == "fifo":
        flags |= os.O_NONBLOCK  # no reader: ENXIO at once instead of blocking forever
    if kind == "stream":
        flags |= os.O_APPEND
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if exc.errno == errno.ENXIO and kind == "fifo":
            raise OutputError(
                f"cannot write {shown}: it is a FIFO with no reader; start the reader first or "
                "choose a regular file"
            ) from None
        raise OutputError(f"{_why(exc, shown)}; choose another path") from None
    if fcntl is not None and kind == "fifo":
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
    if stat.S_ISREG(os.fstat(fd).st_mode) and kind != "stream":
        os.close(fd)  # replaced by a regular file since we looked: never write over its start
        raise OutputError(f"cannot write {shown}: it changed while being opened; retry")
    fh = os.fdopen(fd, mode)
    try:
        writer(fh)
        fh.flush()
    except OSError as exc:
        raise OutputError(_why(exc, shown)) from exc
    finally:
        with contextlib.suppress(OSError):
            fh.close()


def _write_stdout(writer: Callable[[Any], None], mode: str) -> None:
    stream = sys.stdout.buffer if "b" in mode else sys.stdout
    try:
        writer(stream)
        stream.flush()
    except BrokenPipeError:
        raise  # the CLI exits quietly (like a program killed by SIGPIPE)
    except OSError as exc:
        raise OutputError(_why(exc, "stdout")) from exc


def atomic_write(
    path: Path, writer: Callable[[Any], None], mode: str = "w", *, regular_only: bool = False
) -> None:
    """Call ``writer(fileobj)`` to write ``path`` (see the module doc for the kinds of target).

    A regular file or a new name gets a temp file beside it renamed over it. With
    ``regular_only`` a special file is refused instead of written into (folders geocbf owns).
    Every failure is an :class:`OutputError` (the previous file, if any, is unchanged).
    """
    path_s = os.fspath(path)
    shown = display_path(path_s)
    check_path(path_s, shown or "path")
    if path_s == "-" and not regular_only:
        return _write_stdout(writer, mode)
    kind, where = _target(path_s, shown)
    if kind not in ("new", "regular"):
        if regular_only:
            raise OutputError(f"cannot write {shown}: not a regular file; remove it")
        return _write_into(path_s, writer, mode, kind, shown)
    real = Path(where)
    try:
        fd, tmp = tempfile.mkstemp(dir=real.parent, prefix=f".{real.name[:_NAME]}.", suffix=".tmp")
    except OSError as exc:
        raise OutputError(
            f"{_why(exc, shown)} (in folder {display_path(real.parent)}); choose another path"
        ) from None
    try:
        # mkstemp makes the file 0600; give the output the mode an ordinary write would (the
        # mode of the file it replaces, else 0666 less the umask).
        try:
            bits = stat.S_IMODE(os.stat(real).st_mode)
        except OSError:
            bits = 0o666 & ~_UMASK
        with os.fdopen(fd, mode) as fh:
            os.fchmod(fh.fileno(), bits)
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, real)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):  # disk full, quota, permissions: the old file is intact
            raise OutputError(
                f"{_why(exc, shown)}; the previous file (if any) is unchanged: free some space "
                "or choose another folder"
            ) from exc
        raise


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def json_text(data: Any, *, allow_nan: bool = False) -> str:
    """``data`` as the indented JSON text :func:`write_json` writes (numpy arrays become lists)."""
    return json.dumps(data, indent=2, default=_default, allow_nan=allow_nan)


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON atomically (numpy arrays become lists; NaN is refused)."""
    text = json_text(data)
    atomic_write(path, lambda fh: fh.write(text + "\n"))


def write_text(path: Path, text: str) -> None:
    """Write text atomically."""
    atomic_write(path, lambda fh: fh.write(text))


def write_npz(path: Path, **arrays: Any) -> None:
    """``np.savez_compressed`` atomically."""
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays), mode="wb")


def _read_json(path: Path) -> Any:
    """The JSON in a regular file of at most :data:`MAX_SNIFF_BYTES`, else None."""
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_SNIFF_BYTES:
            return None
        with open(path, "rb") as fh:
            return json.loads(fh.read(MAX_SNIFF_BYTES + 1))
    except (OSError, ValueError, RecursionError):
        return None


def check_output_file(
    path: str, option: str, *, force: bool, ours: Callable[[Any], bool], what: str
) -> None:
    """Refuse, before a run, an output file that cannot be written or would lose data.

    An existing regular file is replaced only when ``ours(its JSON)`` is true (a previous output
    of the same command) or with ``force``; devices, FIFOs and ``-`` are written into.
    """
    check_path(path, option)
    if path == "-":
        return
    try:
        kind, where = _target(path, path)
    except OutputError as exc:
        raise UsageError(f"{option}: {exc}") from None
    if kind == "regular" and not force and not ours(_read_json(Path(where))):
        raise UsageError(
            f"{option}: {path} exists and is not {what}; pass --force to replace it or choose "
            "another path"
        )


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


# ------------------------------------------------------------------------------ run folders
_TOP_FILES = {
    RUN_MANIFEST,
    "summary.json",
    "trajectory.npz",
    "comparison.json",
    "timeseries.png",
    "motion3d.png",
    "report.json",
    "sweep.csv",
    "sweep.json",
    "sweep.png",
    "index.html",
    "animation.mp4",
    "animation.gif",
}
_RUN_FILES = {"summary.json", "trajectory.npz", "timeseries.png", "motion3d.png"}


def _is_leftover(name: str) -> bool:
    """A temporary file or folder of an interrupted geocbf write."""
    return (name.startswith(".") and (name.endswith((".tmp", ".png")) or _STAGE in name)) or (
        name.endswith(".tmp.png")
    )


def _foreign(folder: Path, listed: set[str], limit: int = 3) -> list[str]:
    """Up to ``limit`` entries of ``folder`` that are not geocbf outputs (never descends into
    a foreign folder, so ``--out ~`` answers at once)."""
    from .controller import CONTROLLER_KINDS

    found: list[str] = []

    def child_ok(top: str, name: str) -> bool:
        if f"{top}/{name}" in listed:
            return True
        if top == "shards":
            return name.endswith(".npz")
        if top == "variants":
            return re.fullmatch(r"variant_\d+\.json", name) is not None
        return name in _RUN_FILES or name.endswith(".png")

    with os.scandir(folder) as it:
        for e in sorted(it, key=lambda e: e.name):
            name = e.name
            is_dir = e.is_dir(follow_symlinks=False)
            if name in listed or _is_leftover(name):
                continue
            if not is_dir:
                if name not in _TOP_FILES and not (
                    e.is_symlink() and name in ("shards", "variants")
                ):
                    found.append(name)
            elif (
                name in ("shards", "variants")
                or name in CONTROLLER_KINDS
                or any(f.startswith(name + "/") for f in listed)
            ):
                with os.scandir(e.path) as sub:
                    for c in sorted(sub, key=lambda c: c.name):
                        rel = f"{name}/{c.name}"
                        if _is_leftover(c.name):
                            continue
                        if c.is_dir(follow_symlinks=False) or not child_ok(name, c.name):
                            found.append(rel)
                            if len(found) >= limit:
                                return found
            else:
                found.append(name + "/")
            if len(found) >= limit:
                return found
    return found


def _files(folder: Path) -> list[str]:
    """Every file below ``folder``, as sorted relative POSIX paths."""
    out = []
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        for n in names:
            out.append(Path(root, n).relative_to(folder).as_posix())
    return sorted(out)


def _lock_holder(st: os.stat_result) -> int | None:
    """The pid holding a flock on the inode of ``st`` (Linux /proc/locks), else None."""
    want = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open("/proc/locks") as fh:
            for line in fh:
                parts = line.split()
                if "->" in parts or len(parts) < 6 or parts[1] != "FLOCK":
                    continue
                if parts[5] == want:
                    return int(parts[4])
    except (OSError, ValueError):
        pass
    return None


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False if unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _rmtree(p: Path) -> None:
    if p.is_symlink() or not p.is_dir():
        with contextlib.suppress(OSError):
            p.unlink()
    else:
        shutil.rmtree(p, ignore_errors=True)


def package_version() -> str:
    """The installed distribution's version, else the package's ``__version__``."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("geocbf")
    except PackageNotFoundError:  # a source tree that was never installed
        from . import __version__

        return __version__


def _sha256(path: str) -> str | None:
    try:
        with open(path, "rb") as fh:
            return hashlib.sha256(fh.read()).hexdigest()
    except OSError:
        return None


class RunFolder:
    """An output folder written as one run: locked, checked, staged, then swapped in whole.

    Use as a context manager; write everything under :attr:`staging`, put shards in
    :attr:`shards`, then call :meth:`commit`. Leaving the block without a commit (an error,
    Ctrl-C) removes the staging folder and leaves the output folder as it was (for ``verify``,
    the finished shards of a resumable run stay in ``DIR/shards``).

    Parameters
    ----------
    path
        The output folder (created if missing).
    command
        ``"simulate"`` or ``"verify"`` (recorded in the manifest).
    spec_path
        The spec (or campaign) file of the run (its SHA-256 identifies the run).
    force
        Replace a folder that holds another run (never one holding non-geocbf files).
    argv
        The command line (recorded).
    resumable
        ``verify``: reuse the folder of a run of the same spec and keep its shards in place.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        command: str,
        spec_path: str | Path,
        force: bool = False,
        argv: list[str] | None = None,
        resumable: bool = False,
        option: str = "--out",
    ) -> None:
        # the real folder: a link to a folder stays a link, '..' and '.' are named by the folder
        self.final = Path(os.path.realpath(check_path(os.fspath(path), option)))
        if os.fspath(path) == "-":
            raise UsageError(f"{option}: expected a folder, got '-' (stdout holds one file)")
        self.command = command
        self.spec_path = os.fspath(spec_path)
        self.force = force
        self.argv = list(argv) if argv is not None else list(sys.argv[1:])
        self.resumable = resumable
        self.option = option
        self.resume = False
        self.committed = False
        self._fd: int | None = None
        self._created: list[Path] = []
        self._inplace = False
        self.staging = self.final
        self.shards = self.final / "shards"

    # ------------------------------------------------------------------------------- enter
    def __enter__(self) -> RunFolder:
        for p in self.final.parents:  # out/clf_qp of a run would mix two runs in one folder
            if os.path.isfile(p / RUN_MANIFEST):
                raise UsageError(
                    f"{self.option}: {self.final} is inside the geocbf run folder {p}; choose a "
                    "folder outside it"
                )
        for p in [self.final, *self.final.parents]:
            if os.path.lexists(p):
                break
            self._created.append(p)
        ensure_writable_dir(self.final, self.option)
        try:
            self._lock()
            self._check()
            self._stage()
        except BaseException:
            self._cleanup()
            raise
        return self

    def _lock(self) -> None:
        if fcntl is None:  # pragma: no cover
            return
        for _ in range(5):
            try:
                fd = os.open(self.final, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
            except OSError as exc:
                raise UsageError(
                    f"{self.option}: cannot open {self.final}: {exc.strerror}"
                ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = _lock_holder(os.fstat(fd))
                os.close(fd)
                raise UsageError(
                    f"{self.option}: {self.final} is in use by another geocbf run (pid "
                    f"{pid if pid is not None else 'unknown'}); wait for it to end or choose "
                    "another folder"
                ) from None
            except OSError:  # a file system without flock (some NFS): run unlocked
                os.close(fd)
                return
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.final))
            except OSError:
                same = False
            if same:
                self._fd = fd
                return
            os.close(fd)  # the folder was swapped while we locked it: lock the new one
            ensure_writable_dir(self.final, self.option)
        raise UsageError(  # pragma: no cover - swapped five times in a row
            f"{self.option}: {self.final} is in use by another geocbf run; retry"
        )

    def _check(self) -> None:
        manifest = _read_json(self.final / RUN_MANIFEST)
        if not (isinstance(manifest, dict) and isinstance(manifest.get("geocbf_run"), int)):
            manifest = None
        listed = set()
        if manifest is not None and isinstance(manifest.get("files"), list):
            listed = {str(f).rstrip("/") for f in manifest["files"]}
        names = [n for n in os.listdir(self.final) if not _is_leftover(n)]
        foreign = _foreign(self.final, listed)
        if foreign:
            more = "" if len(foreign) < 3 else ", ..."
            raise UsageError(
                f"{self.option}: {self.final} holds files that are not geocbf outputs "
                f"({', '.join(foreign)}{more}); choose an empty or new folder (--force only "
                "replaces a geocbf run)"
            )
        if not names:
            self.resume = self.resumable
            return
        same = False
        if manifest is not None and manifest.get("command") == self.command:
            sha = _sha256(self.spec_path)
            same = (sha is not None and manifest.get("spec_sha256") == sha) or manifest.get(
                "spec_resolved"
            ) == os.path.realpath(self.spec_path)
        if self.resumable and (same or set(names) <= {"shards"}):
            self.resume = True
            return
        if self.force:
            return
        if manifest is None:
            what = f"the results of another run ({', '.join(sorted(names)[:3])})"
        elif same:
            what = f"a previous {self.command} run of this spec"
        else:
            what = (
                f"the results of another run ({manifest.get('command')} of "
                f"{manifest.get('spec')!r})"
            )
        raise UsageError(
            f"{self.option}: {self.final} holds {what}; pass --force to replace that run or "
            "choose another folder"
        )

    def _stage(self) -> None:
        final = self.final
        parent = final.absolute().parent
        try:
            cwd = os.path.realpath(os.getcwd())
        except OSError:  # pragma: no cover - cwd deleted
            cwd = "/"
        real = os.path.realpath(final)
        self._inplace = (
            not os.access(parent, os.W_OK | os.X_OK)
            or os.stat(parent).st_dev != os.stat(final).st_dev
            or cwd == real
            or cwd.startswith(real.rstrip(os.sep) + os.sep)
        )
        # stale staging of killed runs: safe to remove, we hold the lock of this folder
        for d in (parent, final):
            prefix = f".{final.name[:_NAME]}" if d == parent else ""
            with contextlib.suppress(OSError):
                for n in os.listdir(d):
                    if n.startswith((prefix + _STAGE, prefix + _OLD)):
                        _rmtree(d / n)
        where = final if self._inplace else parent
        prefix = _STAGE if self._inplace else f".{final.name[:_NAME]}{_STAGE}"
        try:
            self.staging = Path(tempfile.mkdtemp(dir=where, prefix=prefix))
            os.chmod(self.staging, stat.S_IMODE(os.stat(final).st_mode))
        except OSError as exc:
            raise OutputError(f"{self.option}: {_why(exc, str(final))}") from None
        _DISPLAY[str(self.staging)] = str(final)
        self.shards = final / "shards" if self.resume else self.staging / "shards"

    # ------------------------------------------------------------------------------ commit
    def commit(self, extra: dict[str, Any] | None = None) -> None:
        """Write the manifest and swap the staged run in (the previous run goes away whole)."""
        files = _files(self.staging)
        kept = self.resume and os.path.lexists(self.final / "shards")
        manifest = {
            "geocbf_run": MANIFEST_FORMAT,
            "command": self.command,
            "version": package_version(),
            "argv": ["geocbf", *self.argv],
            "spec": self.spec_path,
            "spec_resolved": os.path.realpath(self.spec_path),
            "spec_sha256": _sha256(self.spec_path),
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            **(extra or {}),
            "files": sorted([*files, RUN_MANIFEST, *(["shards/"] if kept else [])]),
        }
        write_json(self.staging / RUN_MANIFEST, manifest)
        if self._inplace:
            self._commit_in_place(kept)
        else:
            self._commit_swap(kept)
        self.committed = True

    def _commit_swap(self, kept: bool) -> None:
        final, staging = self.final, self.staging
        if kept:
            os.rename(final / "shards", staging / "shards")
        try:
            try:
                os.rename(staging, final)  # final is empty: replaced atomically
                return
            except OSError as exc:
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
            if _exchange(staging, final):
                old = staging  # now holds the previous run
            else:  # no atomic exchange here: two renames (a reader may briefly see no folder)
                old = Path(
                    tempfile.mkdtemp(dir=staging.parent, prefix=f".{final.name[:_NAME]}{_OLD}")
                )
                os.rename(final, old / "run")
                os.rename(staging, final)
        except BaseException:
            if kept and os.path.lexists(staging / "shards"):
                with contextlib.suppress(OSError):
                    os.rename(staging / "shards", final / "shards")
            raise
        _rmtree(old)

    def _commit_in_place(self, kept: bool) -> None:
        final, staging = self.final, self.staging
        for n in os.listdir(final):
            if final / n == staging or (kept and n == "shards"):
                continue
            _rmtree(final / n)
        for n in os.listdir(staging):
            os.rename(staging / n, final / n)
        os.rmdir(staging)

    # -------------------------------------------------------------------------------- exit
    def _cleanup(self) -> None:
        _DISPLAY.pop(str(self.staging), None)
        if not self.committed and self.staging != self.final:
            _rmtree(self.staging)
        if not self.committed:
            for p in self._created:  # folders this run created, if still empty
                with contextlib.suppress(OSError):
                    p.rmdir()
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __exit__(self, typ: Any, exc: BaseException | None, tb: Any) -> None:
        name = None
        if isinstance(exc, OSError) and exc.filename:
            name = display_path(os.fsdecode(exc.filename))
        self._cleanup()
        if isinstance(exc, OSError) and not isinstance(exc, BrokenPipeError):
            if exc.errno in (errno.ENOSPC, errno.EDQUOT) or (
                name is not None and name.startswith(str(self.final))
            ):
                raise OutputError(
                    f"{_why(exc, name or str(self.final))}; the previous contents of "
                    f"{self.final} are unchanged: free some space or choose another folder"
                ) from exc
