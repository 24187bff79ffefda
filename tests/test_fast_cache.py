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
