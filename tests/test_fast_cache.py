"""The numba cache of geocbf_spec/fast is dropped when any of its modules changes.

numba's own invalidation looks at the defining file only, while the compiled simulation loop
inlines the step kernels of another file: an edit of kernels.py alone used to leave
``simloop.run_chunk`` running stale machine code (found when merging two branches).
"""

from __future__ import annotations

from pathlib import Path

from geocbf_spec.fast import kernels as K


def _tree(tmp_path: Path) -> tuple[Path, Path]:
    src = tmp_path / "fast"
    cache = src / "__pycache__"
    cache.mkdir(parents=True)
    (src / "kernels.py").write_text("x = 1\n")
    (src / "simloop.py").write_text("y = 2\n")
    return src, cache


def _entries(cache: Path) -> list[Path]:
    files = [
        cache / "simloop.run_chunk-40.py311.nbi",
        cache / "simloop.run_chunk-40.py311.1.nbc",
        cache / "kernels.step_kernel-9.py311.nbi",
    ]
    for f in files:
        f.write_bytes(b"cached")
    return files


def test_a_change_in_one_module_drops_every_module_s_cache(tmp_path):
    src, cache = _tree(tmp_path)
    other = cache / "elsewhere.f-1.py311.nbi"  # not one of these modules: kept
    other.write_bytes(b"cached")
    assert K.purge_stale_cache(src, cache)  # no stamp yet: an older tree's cache goes
    files = _entries(cache)
    assert not K.purge_stale_cache(src, cache)  # unchanged sources: the cache stays
    assert all(f.exists() for f in files)
    (src / "kernels.py").write_text("x = 3\n")  # only kernels.py changes ...
    assert K.purge_stale_cache(src, cache)
    assert not any(f.exists() for f in files)  # ... and simloop's entries go too
    assert other.exists()
    assert not K.purge_stale_cache(src, cache)


def test_another_numba_version_drops_the_cache(tmp_path):
    src, cache = _tree(tmp_path)
    assert K.purge_stale_cache(src, cache, "numba 0.68.0 llvmlite 0.46.0")
    files = _entries(cache)
    assert not K.purge_stale_cache(src, cache, "numba 0.68.0 llvmlite 0.46.0")
    assert K.purge_stale_cache(src, cache, "numba 0.61.2 llvmlite 0.44.0")  # same sources
    assert not any(f.exists() for f in files)


def test_an_unwritable_cache_is_left_alone(tmp_path):
    src, cache = _tree(tmp_path)
    cache.rmdir()
    cache.write_text("not a directory")  # mkdir/unlink fail: no error, nothing purged
    assert not K.purge_stale_cache(src, cache)


def test_the_package_cache_carries_the_stamp_of_its_sources():
    here = Path(K.__file__).resolve().parent
    stamp = K.numba_cache_dir(here) / "geocbf_fast_sources.sha256"
    if stamp.parent.is_dir() and stamp.exists():  # written at import where writable
        import llvmlite
        import numba

        salt = f"numba {numba.__version__} llvmlite {llvmlite.__version__}"
        assert not K.purge_stale_cache(here, K.numba_cache_dir(here), salt)


def test_numba_cache_dir_is_purged_where_numba_caches(tmp_path):
    """With NUMBA_CACHE_DIR set, numba caches below it, and the stamp and the purge go there
    too (they used to go to fast/__pycache__, so that cache was never purged)."""
    import os
    import subprocess
    import sys

    code = (
        "from pathlib import Path; import geocbf_spec.fast.kernels as K; "
        "d = K.numba_cache_dir(Path(K.__file__).resolve().parent); "
        "print(d); print((d / 'geocbf_fast_sources.sha256').exists())"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300, check=True).stdout.split()  # fmt: skip
    assert Path(out[0]).parent == tmp_path and out[0].split("/")[-1].startswith("fast_")
    assert out[1] == "True"


_LAZY_LAYOUTS = r"""
import json
import numpy as np
import geocbf_spec as gc
from geocbf_spec.errors import StateError
from geocbf_spec.fast import fused
spec = gc.load_spec("specs/paper_fig3_spherical_pendulum.yaml")
ctrl = gc.compile_spec(spec)
n = [len(fused.step_entry.signatures)]
rng = np.random.default_rng(3)
states = []
for _ in range(4):
    q = rng.normal(size=3)
    q /= np.linalg.norm(q)
    v = rng.normal(size=3)
    states.append((float(rng.uniform(0, 5)), q, v - (v @ q) * q))  # a state of TS2
want = [ctrl.step(t, q, v) for t, q, v in states]
n.append(len(fused.step_entry.signatures))  # C-contiguous inputs: the eager signatures
ro = [(t, q.copy(), v.copy()) for t, q, v in states]
for _, q, v in ro:
    q.setflags(write=False)
    v.setflags(write=False)
got = [ctrl.step(t, q, v) for t, q, v in ro]  # the first compiles the other layouts, once
one_call = [r._out is not None for r in got]
n.append(len(fused.step_entry.signatures))
out = ctrl.step_output()
into = []
for t, q, v in states:
    qs, vs = np.repeat(q, 2)[::2], np.repeat(v, 2)[::2]  # strided
    ctrl.step_into(out, t, qs, vs)
    into.append(out.u.tolist())
for t, q, v in states:
    ctrl.step(t, q.astype(np.float32), v.astype(np.float32))  # converted: no compilation
try:
    ctrl.step(0.0, np.zeros((1, 1, 3)), np.zeros(3))  # another ndim: a TypeError, declined
    err = ""
except StateError as exc:
    err = "StateError"
n.append(len(fused.step_entry.signatures))
def same(a, b):
    return (a.u.tolist() == b.u.tolist() and a.v.tolist() == b.v.tolist()
            and a.delta == b.delta and a.status == b.status and a.feasible == b.feasible
            and a.active.tolist() == b.active.tolist())
print(json.dumps({
    "n": n, "one_call": one_call, "err": err,
    "same": [same(a, b) for a, b in zip(want, got)],
    "into": [u == w.u.tolist() for u, w in zip(into, want)],
}))
"""


def test_the_entry_compiles_other_layouts_on_first_use_and_nothing_else():
    """A fresh interpreter compiles the one-call step for C-contiguous float64 points only
    (1 and 2 dimensions); the first read-only (or strided) input adds the any-layout pair,
    once, and is answered through it bit for bit like its C-contiguous copy; float32 inputs
    (converted first) and another ndim (a TypeError, declined) compile nothing more."""
    import json
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    p = subprocess.run([sys.executable, "-c", _LAZY_LAYOUTS], cwd=root, env=env,
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["n"] == [2, 2, 4, 4], res
    # the first through FastStep.run (the direct call declined it), the rest in the one call
    assert res["one_call"] == [False, True, True, True], res
    assert res["same"] == [True] * 4 and res["into"] == [True] * 4, res
    assert res["err"] == "StateError", res
