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


def test_a_cache_folder_that_does_not_exist_yet_gets_its_stamp(tmp_path):
    """``NUMBA_CACHE_DIR=/some/new/dir``: numba makes the folders when it first writes; the
    stamp must be written then too, or the next process finds no stamp and purges (and
    recompiles) everything once more."""
    src, _ = _tree(tmp_path)
    cache = tmp_path / "new" / "deeper" / "cache"
    assert K.purge_stale_cache(src, cache)  # no stamp: purged (nothing there)
    assert (cache / "geocbf_fast_sources.sha256").exists()
    assert not K.purge_stale_cache(src, cache)  # the next process keeps the cache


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


def _fresh_json(code: str) -> dict:
    """Run ``code`` in a fresh interpreter from the repository root (this tree's package, the
    shared numba cache) and return the JSON object its last line prints."""
    import json
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    p = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True,
                       text=True, timeout=900)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def test_the_entry_compiles_other_layouts_on_first_use_and_nothing_else():
    """A fresh interpreter compiles the one-call step on the first step, for C-contiguous
    float64 points only (1 and 2 dimensions); the first read-only (or strided) input adds
    the any-layout pair, once, and is answered through it bit for bit like its C-contiguous
    copy; float32 inputs (converted first) and another ndim (a TypeError, declined) compile
    nothing more."""
    res = _fresh_json(_LAZY_LAYOUTS)
    assert res["n"] == [0, 2, 4, 4], res  # built: nothing; stepped: the C layouts
    # the first through FastStep.run (the direct call declined it), the rest in the one call
    assert res["one_call"] == [False, True, True, True], res
    assert res["same"] == [True] * 4 and res["into"] == [True] * 4, res
    assert res["err"] == "StateError", res


_LAZY_RARE = r"""
import json
import numpy as np
import geocbf_spec as gc
from geocbf_spec.fast import fused
from geocbf_spec.rows import ConstraintSet
seen = {"import": [len(fused.step_entry.signatures), len(fused._PREPARED),
                   len(fused._INFEASIBLE)]}
base = gc.compile_spec(gc.load_spec("specs/paper_fig3_spherical_pendulum.yaml"))
seen["build"] = [len(fused.step_entry.signatures), len(fused._PREPARED)]
cs = base.constraints  # the Fig. 3 cones and two keep-out cones (tests/test_fast_cdaqp.py)
ang = np.array([0.0, np.pi])
c = np.stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), np.full(2, 0.75)], axis=-1)
c /= np.linalg.norm(c, axis=-1, keepdims=True)
four = ConstraintSet(
    (*cs.names, "k0", "k1"), np.concatenate([cs.centers, c]),
    np.concatenate([cs.b, np.full(2, 1 - np.cos(np.radians(10)))]),
    np.concatenate([cs.sign, -np.ones(2)]), np.concatenate([cs.gamma, np.full(2, 3.0)]),
    np.concatenate([cs.mu, np.full(2, 10.0)]),
)
rng = np.random.default_rng(5)
Q = base.manifold.random_point(rng, 120)
V = base.manifold.random_tangent(rng, Q, 4.0)
T = rng.uniform(0.0, 5.0, 120)
res = {}
for fallback in ("zero", "least_violation"):
    def make(compiled):
        return gc.Controller(base.manifold, four, base.clf, base.reference, H=base.H,
                             lam=base.lam, bounds=(np.full(3, -40.0), np.full(3, 40.0)),
                             fallback=fallback, compiled=compiled)
    fast, slow = make(True), make(False)
    concluded = []
    real = fast.qp_backend.conclude
    fast.qp_backend.conclude = lambda s, t0: concluded.append(s[2]) or real(s, t0)
    runs = []
    for _ in range(2):  # the first infeasible QP compiles the conclusion: the same answers
        runs.append([fast.step(float(t), q, v) for t, q, v in zip(T, Q, V)])
    ref = [slow.step(float(t), q, v) for t, q, v in zip(T, Q, V)]
    worst = max(float(np.abs(a.u - b.u).max()) for a, b in zip(runs[0], ref))
    res[fallback] = {
        "statuses": sorted({r.status for r in runs[0]}),
        "same_status": [a.status for a in runs[0]] == [b.status for b in ref],
        "bitwise": all(a.u.tolist() == b.u.tolist() and a.delta == b.delta
                       and a.active.tolist() == b.active.tolist()
                       for a, b in zip(*runs)),
        "worst": worst, "concluded": len(concluded),
    }
seen["after"] = [len(fused.step_entry.signatures), len(fused._PREPARED),
                 len(fused._INFEASIBLE)]
print(json.dumps({"seen": seen, "res": res}))
"""


def test_the_step_compiles_on_first_use_and_the_infeasible_conclusion_when_needed():
    """A fresh interpreter: importing the compiled step and building a controller compiles
    nothing (``fused.prepare`` runs on the first step); the first infeasible QP compiles its
    conclusion, which concludes that step as it concludes every later one (the same numbers
    on a second pass, the reference path's to 1e-12) and the backend concludes none."""
    out = _fresh_json(_LAZY_RARE)
    seen, res = out["seen"], out["res"]
    assert seen["import"] == [0, 0, 0] and seen["build"] == [0, 0], seen
    assert seen["after"] == [2, 1, 1], seen
    for fallback, r in res.items():
        assert r["statuses"] == ["infeasible_fallback", "optimal"], (fallback, r)
        assert r["same_status"] and r["bitwise"], (fallback, r)
        assert r["worst"] <= 1e-9, (fallback, r)
        assert r["concluded"] == 0, (fallback, r)
