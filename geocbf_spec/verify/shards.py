"""Shards of the feasibility sampling: deterministic work units, a resumable store, executors.

A *shard* is a run of consecutive fixed-size index chunks (:mod:`.feasibility`). Whatever
executes it -- this process, a process pool (``--workers K``) or a Dask cluster
(``--scheduler ADDRESS``) -- it returns the same per-chunk summaries, and the driver merges every
chunk summary in index order, so the report does not depend on the executor, on the number of
workers, on the shard size or on which shards came from a previous run.

Resume: with a shard folder each finished shard's chunk summaries are written atomically to
``<spec name>-<run key>-s<seed>-<n0>-<n1>.npz``. The run key is a SHA-256 of the validated spec
(its canonical JSON), the seed, the chunk size, every setting a chunk summary depends on, the
covering probe states and the package version; a file is reused only when the key stored inside
it matches too, so shards of another spec, seed or settings are never reused.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
import struct
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UsageError
from ..textsafe import shown_value as _shown
from .feasibility import ChunkSummary, init_worker, run_chunk, run_chunks, run_ranges

__all__ = [
    "SHARD_FORMAT",
    "ShardStore",
    "execute_shards",
    "iter_shards",
    "make_shards",
    "run_key",
    "shard_total",
]

SHARD_FORMAT = 1
"""Version of the stored shard layout (part of the run key)."""

Range = tuple[int, int]
Shard = list[Range]
ShardHook = Callable[[int, int, Range], None]
"""``on_shard(done, total, (n0, n1))``, called in the driver after each shard is stored."""


def iter_shards(samples: int, chunk: int, shard_chunks: int) -> Iterator[Shard]:
    """The fixed chunks ``[n0, n0 + chunk)`` of ``range(samples)``, grouped ``shard_chunks`` per
    shard, generated lazily (a run of 1e12 samples never holds its shard list in memory)."""
    step = chunk * shard_chunks
    for s0 in range(0, samples, step):
        yield [(n0, min(n0 + chunk, samples)) for n0 in range(s0, min(s0 + step, samples), chunk)]


def make_shards(samples: int, chunk: int, shard_chunks: int) -> list[Shard]:
    """:func:`iter_shards` as a list."""
    return list(iter_shards(samples, chunk, shard_chunks))


def shard_total(samples: int, chunk: int, shard_chunks: int) -> int:
    """Number of shards of a run."""
    step = chunk * shard_chunks
    return -(-samples // step)


def _canon(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _canon(v) for k, v in sorted(x.items())}
    if isinstance(x, list | tuple):
        return [_canon(v) for v in x]
    if isinstance(x, float):
        return repr(x)
    return x


def run_key(spec: Any, seed: int, chunk: int, kw: dict[str, Any], probes: Any) -> str:
    """SHA-256 of everything a chunk summary depends on (see the module doc)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("geocbf")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        ver = "unknown"
    h = hashlib.sha256()
    head = {
        "format": SHARD_FORMAT,
        "version": ver,
        "spec": json.loads(spec.model_dump_json()),
        "seed": int(seed),
        "chunk": int(chunk),
        "kw": kw,
    }
    h.update(json.dumps(_canon(head), sort_keys=True).encode())
    if probes is not None:
        for a in probes:
            arr = np.ascontiguousarray(a, dtype=np.float64)
            h.update(str(arr.shape).encode())
            h.update(arr.tobytes())
    return h.hexdigest()


_FIELDS = [f.name for f in fields(ChunkSummary)]


def _to_arrays(parts: list[ChunkSummary]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {"n_parts": np.asarray(len(parts))}
    for j, p in enumerate(parts):
        for name in _FIELDS:
            val = getattr(p, name)
            if val is None:
                continue
            out[f"p{j}__{name}"] = np.asarray(val)
    return out


def _from_arrays(z: Any) -> list[ChunkSummary]:
    parts = []
    for j in range(int(z["n_parts"])):
        kw: dict[str, Any] = {}
        for name in _FIELDS:
            k = f"p{j}__{name}"
            if k not in z:
                continue
            a = z[k]
            kw[name] = a.item() if a.ndim == 0 else a.copy()
        for name in ("drawn", "accepted", "infeasible", "marginal"):
            kw[name] = int(kw[name])
        for name in ("min_margin_away", "dist_d_min", "dist_d_max"):
            kw[name] = float(kw[name])
        parts.append(ChunkSummary(**kw))
    return parts


class ShardStore:
    """Finished shards of one run (one spec, seed and settings) in a folder.

    Parameters
    ----------
    folder
        Where the shard files live (created if missing).
    key
        The run key (:func:`run_key`).
    name
        Spec name (readable file names only; the key decides reuse).
    seed
        Seed (in the file name).
    """

    def __init__(self, folder: str | Path, key: str, name: str, seed: int) -> None:
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--out: cannot create folder {self.folder}: {exc}") from None
        if not os.access(self.folder, os.W_OK):
            raise UsageError(f"--out: folder {self.folder} is not writable")
        self.key = key
        # no leading "." or "-": never a hidden file, nor read as an option through a shell glob
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name))[:40].lstrip(".-") or "spec"
        self.prefix = f"{slug}-{key[:16]}-s{int(seed)}"

    def path(self, shard: Shard) -> Path:
        """File of a shard."""
        n0, n1 = shard[0][0], shard[-1][1]
        return self.folder / f"{self.prefix}-{n0:012d}-{n1:012d}.npz"

    def load(self, shard: Shard) -> list[ChunkSummary] | None:
        """The stored chunk summaries of ``shard``, or None (missing, other key, unreadable)."""
        p = self.path(shard)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                if str(z["key"]) != self.key:
                    return None
                ranges = [tuple(r) for r in z["ranges"].tolist()]
                if ranges != [tuple(r) for r in shard]:
                    return None
                return _from_arrays(z)
        except Exception:  # a torn or foreign file: recompute the shard
            return None

    def save(self, shard: Shard, parts: list[ChunkSummary]) -> None:
        """Store a finished shard atomically (temp file in the folder, then rename).

        A full disk is an :class:`~geocbf_spec.errors.OutputError` naming the file; the shards
        already stored stay, so a rerun resumes from them.
        """
        from ..io import atomic_write

        arrays = _to_arrays(parts)
        arrays["key"] = np.asarray(self.key)
        arrays["ranges"] = np.asarray(shard, dtype=np.int64)
        atomic_write(
            self.path(shard),
            lambda fh: np.savez(fh, **arrays),  # type: ignore[arg-type]
            "wb",
            regular_only=True,
        )


_ADDRESS = re.compile(
    r"tcp://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9._-]*[A-Za-z0-9])?)"
    r":(?P<port>[0-9]{1,5})"
)
_ADDRESS_FORM = "tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786"


_INPROC = re.compile(r"inproc://[^/\s]+/(?P<pid>[0-9]+)/[0-9]+")


def check_scheduler_address(address: Any, what: str = "--scheduler") -> tuple[str, int] | None:
    """``(host, port)`` of a Dask scheduler address ``tcp://HOST:PORT``, else UsageError.

    Only ``tcp://`` addresses are accepted as text, and the ``inproc://`` address of a
    ``LocalCluster(processes=False)`` of this very process (then None is returned). A TLS or
    other cluster: pass a configured ``dask.distributed.Client`` to
    :func:`~geocbf_spec.verify.verify_spec` instead.
    """
    if not isinstance(address, str):
        raise UsageError(
            f"{what}: expected an address {_ADDRESS_FORM} (or, from Python, a "
            f"dask.distributed.Client), got {type(address).__name__} {_shown(address)}"
        )
    inproc = _INPROC.fullmatch(address)
    if inproc is not None and int(inproc["pid"]) == os.getpid():
        return None
    m = _ADDRESS.fullmatch(address)
    port = int(m["port"]) if m else 0
    if m is None or not 1 <= port <= 65535:
        hint = ""
        if inproc is not None:
            hint = " (an inproc:// address only works inside the process that made the cluster)"
        elif "://" in address and not address.startswith("tcp://"):
            hint = f" (the scheme {address.split('://', 1)[0]!r} is not supported here)"
        elif m is None and address.startswith("tcp://") and ":" not in address[6:].strip("[]"):
            hint = " (the port is missing)"
        elif m is not None:
            hint = " (the port must be 1..65535)"
        raise UsageError(
            f"{what}: expected a Dask scheduler address {_ADDRESS_FORM}{hint}, got "
            f"{_shown(address)}; start one with `dask scheduler` (it prints its address)"
        )
    return m["host"].strip("[]"), port


def _probe(address: str, host: str, port: int, timeout: float) -> None:
    """Connect to the scheduler and read its handshake message (a Dask scheduler sends it at
    once: a size of 8 bytes, then that many bytes) within ``timeout`` s: an address that accepts
    and never answers, or answers junk, fails here (dask's own handshake read has no timeout and
    allocates whatever size junk announces)."""
    import socket
    import time

    how = f"(--scheduler-timeout {timeout:g} s; raise it with --scheduler-timeout SECONDS)"
    deadline = time.monotonic() + timeout
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except TimeoutError:
        raise UsageError(
            f"--scheduler: no connection to {address} within {timeout:g} s {how}; is a Dask "
            "scheduler running there (`dask scheduler`)?"
        ) from None
    except OSError as exc:
        raise UsageError(
            f"--scheduler: cannot connect to the Dask scheduler at {address} "
            f"({exc.strerror or exc}); start one with `dask scheduler` and workers with "
            f"`dask worker {address}`"
        ) from None

    def fail_read(why: str) -> UsageError:
        return UsageError(f"--scheduler: {address} {why}; is it a Dask scheduler?")

    def read(n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            left = deadline - time.monotonic()
            try:
                if left <= 0:
                    raise TimeoutError
                sock.settimeout(left)
                chunk = sock.recv(min(n - len(buf), 65536))
            except TimeoutError:
                raise fail_read(
                    f"accepted the connection but sent no Dask handshake within {timeout:g} s {how}"
                ) from None
            except OSError as exc:
                raise fail_read(f"broke the connection ({exc.strerror or exc})") from None
            if not chunk:
                raise fail_read("closed the connection without a Dask handshake")
            buf += chunk
        return buf

    with sock:
        # the handshake message: its size (8 bytes, as dask writes it), then that many bytes
        (size,) = struct.unpack("Q", read(8))
        if not 0 < size <= _MAX_HANDSHAKE:
            raise fail_read(f"answered with something that is not a Dask handshake (size {size})")
        read(size)


_MAX_HANDSHAKE = 1 << 20
"""Largest accepted handshake message of a scheduler (bytes; a real one is a few hundred)."""


def _connect(scheduler: Any, timeout: float | None = None) -> tuple[Any, bool]:
    """A dask.distributed Client (and whether we own it) for an address or a Client."""
    from .limits import SCHEDULER_TIMEOUT

    timeout = SCHEDULER_TIMEOUT if timeout is None else float(timeout)
    try:
        from dask.distributed import Client
    except ImportError:
        raise UsageError(
            "--scheduler needs dask.distributed, which is not installed; install the extra: "
            "pip install 'geocbf[dask]'"
        ) from None
    if isinstance(scheduler, Client):
        return scheduler, False
    where = check_scheduler_address(scheduler)
    if where is not None:  # tcp (an in-process inproc:// cluster cannot hang on a socket)
        _probe(scheduler, *where, timeout)
    try:
        return Client(scheduler, timeout=f"{timeout}s"), True
    except Exception as exc:  # dask raises OSError, ValueError, even MemoryError on junk
        raise UsageError(
            f"--scheduler: cannot connect to the Dask scheduler at {scheduler!r} "
            f"({type(exc).__name__}: {str(exc)[:200]}) within "
            f"{timeout:g} s (--scheduler-timeout); start one with `dask scheduler` and workers "
            f"with `dask worker {scheduler}`"
        ) from None


def execute_shards(
    shards: Iterable[Shard],
    *,
    ctx: Any,
    probes: Any,
    kw: dict[str, Any],
    workers: int,
    scheduler: Any,
    key: str,
    done_cb: Callable[[int, Shard, list[ChunkSummary], bool], None],
    store: ShardStore | None = None,
    window: int | None = None,
    scheduler_timeout: float | None = None,
) -> None:
    """Run every shard; call ``done_cb(i, shard, parts, resumed)`` in the driver as each ends.

    Shards are consumed lazily with at most ``window`` in flight (default: 4 per worker), so
    memory does not grow with the number of shards. A shard found in ``store`` is not run
    (``resumed=True``). ``scheduler`` (an address or a ``dask.distributed.Client``) runs
    self-contained tasks on a Dask cluster with retries (a worker that dies only re-runs its
    shard); ``workers > 1`` uses a process pool whose workers build the context once
    (initializer) and which is restarted, with only the unfinished shards resubmitted, if a
    worker process dies; otherwise the shards run here. ``scheduler_timeout`` (seconds, default
    ``limits.SCHEDULER_TIMEOUT``) bounds the connection to the scheduler. The pool's workers die
    with this process (:func:`_init_pool_worker`).
    """
    todo = _pending(enumerate(shards), store, done_cb)
    if scheduler is not None:
        _run_dask(todo, scheduler, ctx, probes, kw, key, done_cb, window, scheduler_timeout)
    elif workers <= 1:
        for i, shard in todo:
            done_cb(i, shard, [run_chunk(ctx, n0, n1, probes, **kw) for n0, n1 in shard], False)
    else:
        _run_pool(todo, workers, ctx, probes, kw, done_cb, window or 4 * workers)


def _pending(
    items: Iterator[tuple[int, Shard]],
    store: ShardStore | None,
    done_cb: Callable[[int, Shard, list[ChunkSummary], bool], None],
) -> Iterator[tuple[int, Shard]]:
    """The shards still to run; stored ones are handed to ``done_cb`` on the way."""
    for i, shard in items:
        got = store.load(shard) if store is not None else None
        if got is not None:
            done_cb(i, shard, got, True)
        else:
            yield i, shard


def _run_dask(
    todo: Iterator[tuple[int, Shard]],
    scheduler: Any,
    ctx: Any,
    probes: Any,
    kw: dict[str, Any],
    key: str,
    done_cb: Callable[[int, Shard, list[ChunkSummary], bool], None],
    window: int | None,
    timeout: float | None = None,
) -> None:
    client, own = _connect(scheduler, timeout)
    from dask.distributed import as_completed

    try:
        if window is None:
            try:
                window = max(8, 4 * sum(client.nthreads().values()))
            except Exception:  # pragma: no cover - an exotic client
                window = 64
        live: dict[Any, tuple[int, Shard]] = {}

        def submit(item: tuple[int, Shard]) -> Any:
            shard = item[1]
            fut = client.submit(
                run_chunks,
                (ctx.spec, ctx.seed, shard, probes, kw),
                key=f"geocbf-verify-{key[:16]}-{shard[0][0]}-{shard[-1][1]}",
                retries=3,
                pure=False,
            )
            live[fut] = item
            return fut

        ac = as_completed([submit(it) for it in itertools.islice(todo, window)])
        for fut in ac:
            i, shard = live.pop(fut)
            done_cb(i, shard, fut.result(), False)
            nxt = next(todo, None)
            if nxt is not None:
                ac.add(submit(nxt))
    finally:
        if own:
            client.close()


_PR_SET_PDEATHSIG = 1
"""``prctl`` option of Linux: the signal a process gets when its parent dies."""


def die_with_parent(parent: int) -> None:
    """Make this worker process end when the driver ``parent`` dies, even by SIGKILL.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``. Everywhere: a daemon thread polling
    ``os.getppid()`` (an orphan is re-parented) every 0.5 s.
    """
    import signal
    import sys
    import threading
    import time

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the thread remains
            pass

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    if os.getppid() != parent:  # the driver died before the death signal was armed
        os._exit(1)
    threading.Thread(target=watch, name="geocbf-parent-watch", daemon=True).start()


def _init_pool_worker(parent: int, *args: Any) -> None:
    """Initializer of the pool's workers: die with the driver, then build the context."""
    die_with_parent(parent)
    init_worker(*args)


def _run_pool(
    todo: Iterator[tuple[int, Shard]],
    workers: int,
    ctx: Any,
    probes: Any,
    kw: dict[str, Any],
    done_cb: Callable[[int, Shard, list[ChunkSummary], bool], None],
    window: int,
) -> None:
    import multiprocessing as mp

    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    retry: list[tuple[int, Shard]] = []  # in flight when a pool died: resubmitted first
    for _attempt in range(3):
        ex = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=mp.get_context(method),
            initializer=_init_pool_worker,
            initargs=(os.getpid(), ctx.spec, ctx.seed, probes, kw),
        )
        source = itertools.chain(retry, todo)
        retry = []
        live: dict[Any, tuple[int, Shard]] = {}
        try:
            for item in itertools.islice(source, window):
                live[ex.submit(run_ranges, item[1])] = item
            while live:
                done, _ = wait(list(live), return_when=FIRST_COMPLETED)
                for fut in done:
                    parts = fut.result()  # raises BrokenProcessPool before the shard is dropped
                    i, shard = live.pop(fut)
                    done_cb(i, shard, parts, False)
                    nxt = next(source, None)
                    if nxt is not None:
                        live[ex.submit(run_ranges, nxt[1])] = nxt
            ex.shutdown()
            return
        except BrokenProcessPool:
            ex.shutdown(wait=False, cancel_futures=True)
            retry = sorted(live.values())
            todo = source  # type: ignore[assignment]
        except BaseException:
            ex.shutdown(wait=False, cancel_futures=True)
            raise
    raise RuntimeError(  # pragma: no cover - three pool deaths in a row
        "verify: the worker pool died three times; rerun with --out DIR to resume"
    )
