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
import json
import os
import re
import tempfile
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UsageError
from .feasibility import ChunkSummary, init_worker, run_chunk, run_chunks, run_ranges

__all__ = [
    "SHARD_FORMAT",
    "ShardStore",
    "execute_shards",
    "make_shards",
    "run_key",
]

SHARD_FORMAT = 1
"""Version of the stored shard layout (part of the run key)."""

Range = tuple[int, int]
Shard = list[Range]
ShardHook = Callable[[int, int, Range], None]
"""``on_shard(done, total, (n0, n1))``, called in the driver after each shard is stored."""


def make_shards(samples: int, chunk: int, shard_chunks: int) -> list[Shard]:
    """The fixed chunks ``[n0, n0 + chunk)`` of ``range(samples)``, grouped ``shard_chunks``."""
    ranges = [(n0, min(n0 + chunk, samples)) for n0 in range(0, samples, chunk)]
    return [ranges[i : i + shard_chunks] for i in range(0, len(ranges), shard_chunks)]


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
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name))[:40] or "spec"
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
        """Store a finished shard atomically (temp file in the folder, then rename)."""
        p = self.path(shard)
        fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=self.folder)
        try:
            with os.fdopen(fd, "wb") as fh:
                arrays = _to_arrays(parts)
                arrays["key"] = np.asarray(self.key)
                arrays["ranges"] = np.asarray(shard, dtype=np.int64)
                np.savez(fh, **arrays)  # type: ignore[arg-type]
            os.replace(tmp, p)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def _connect(scheduler: Any) -> tuple[Any, bool]:
    """A dask.distributed Client (and whether we own it) for an address or a Client."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise UsageError(
            "--scheduler needs dask.distributed, which is not installed; install the extra: "
            "pip install 'geocbf[dask]'"
        ) from None
    if isinstance(scheduler, Client):
        return scheduler, False
    try:
        return Client(str(scheduler), timeout="10s"), True
    except (OSError, TimeoutError) as exc:
        raise UsageError(
            f"--scheduler: cannot connect to the Dask scheduler at {scheduler!r} ({exc}); start "
            "one with `dask scheduler` and workers with `dask worker tcp://HOST:8786`"
        ) from None


def execute_shards(
    todo: list[Shard],
    *,
    ctx: Any,
    probes: Any,
    kw: dict[str, Any],
    workers: int,
    scheduler: Any,
    key: str,
    done_cb: Callable[[Shard, list[ChunkSummary]], None],
) -> None:
    """Run the shards in ``todo``; call ``done_cb(shard, parts)`` (in the driver) as each ends.

    ``scheduler`` (an address or a ``dask.distributed.Client``) runs self-contained tasks on a
    Dask cluster with retries (a worker that dies only re-runs its shard); ``workers > 1`` uses
    a process pool whose workers build the context once (initializer) and which is restarted,
    with only the unfinished shards resubmitted, if a worker process dies; otherwise the shards
    run here.
    """
    if not todo:
        return
    if scheduler is not None:
        client, own = _connect(scheduler)
        from dask.distributed import as_completed

        try:
            dfuts: dict[Any, Shard] = {}
            for shard in todo:
                fut = client.submit(
                    run_chunks,
                    (ctx.spec, ctx.seed, shard, probes, kw),
                    key=f"geocbf-verify-{key[:16]}-{shard[0][0]}-{shard[-1][1]}",
                    retries=3,
                    pure=False,
                )
                dfuts[fut] = shard
            for fut in as_completed(list(dfuts)):
                done_cb(dfuts[fut], fut.result())
        finally:
            if own:
                client.close()
        return
    if workers <= 1 or len(todo) == 1:
        for shard in todo:
            done_cb(shard, [run_chunk(ctx, n0, n1, probes, **kw) for n0, n1 in shard])
        return
    import multiprocessing as mp

    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    pending = list(todo)
    for _attempt in range(3):
        ex = ProcessPoolExecutor(
            max_workers=min(workers, len(pending)),
            mp_context=mp.get_context(method),
            initializer=init_worker,
            initargs=(ctx.spec, ctx.seed, probes, kw),
        )
        futs = {ex.submit(run_ranges, shard): i for i, shard in enumerate(pending)}
        finished: set[int] = set()
        try:
            live = set(futs)
            while live:
                done, live = wait(live, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = futs[fut]
                    done_cb(pending[i], fut.result())
                    finished.add(i)
            ex.shutdown()
            return
        except BrokenProcessPool:
            ex.shutdown(wait=False, cancel_futures=True)
            pending = [s for i, s in enumerate(pending) if i not in finished]
        except BaseException:
            ex.shutdown(wait=False, cancel_futures=True)
            raise
    raise RuntimeError(  # pragma: no cover - three pool deaths in a row
        "verify: the worker pool died three times; rerun with --out DIR to resume"
    )
