"""Issue 17: the whole step in one compiled call, DAQP's C solver called from numba.

* the C call (geocbf_spec.fast.cdaqp): pinned version, layout check against the wrapper, and
  every way it can be refused (hidden symbol, another version, a settings layout that does not
  match) -- each gives a one-line note, and the controllers keep today's path with the same
  answers;
* the fused step (geocbf_spec.fast.fused) equals the reference numpy path on random states of a
  4-constraint S2 spec with input bounds (~10% infeasible QPs), for both fallbacks, and the
  infeasible steps are concluded in compiled code (no hand-over to the backend);
* what the compiled code does not conclude still goes to ``backend.conclude``;
* ``step_into`` writes the same result as ``step`` into preallocated arrays.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc
import geocbf_spec.fast as fast_mod
from geocbf_spec.errors import StateError, UsageError
from geocbf_spec.fast import cdaqp
from geocbf_spec.fast import kernels as K
from geocbf_spec.rows import ConstraintSet

ROOT = Path(__file__).resolve().parents[1]
FIG3 = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
RTOL = 1e-12


def _close(a, b, rtol=RTOL):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    assert np.abs(a - b).max(initial=0.0) <= rtol * (1.0 + np.abs(b).max(initial=0.0)), (a, b)


def _same(a, b):
    _close(a.u, b.u)
    _close(a.v, b.v)
    _close(a.delta, b.delta)
    assert a.status == b.status
    assert a.feasible == b.feasible
    assert np.array_equal(a.active, b.active)


def _four_cones(base: ConstraintSet) -> ConstraintSet:
    """The Fig. 3 spec's two cones and two keep-out cones (the benchmark's l = 4 set)."""
    ang = np.array([0.0, np.pi])
    c = np.stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), np.full(2, 0.75)], axis=-1)
    c /= np.linalg.norm(c, axis=-1, keepdims=True)
    return ConstraintSet(
        (*base.names, "keep_out_0", "keep_out_1"),
        np.concatenate([base.centers, c]),
        np.concatenate([base.b, np.full(2, 1 - np.cos(np.radians(10)))]),
        np.concatenate([base.sign, -np.ones(2)]),
        np.concatenate([base.gamma, np.full(2, 3.0)]),
        np.concatenate([base.mu, np.full(2, 10.0)]),
    )


@pytest.fixture(scope="module")
def fig3():
    return gc.compile_spec(gc.load_spec(FIG3))


def _controller(base, fallback="zero", kind="clf_cbf_qp", compiled=True, bound=40.0):
    return gc.Controller(
        base.manifold,
        _four_cones(base.constraints),
        base.clf,
        base.reference,
        kind=kind,
        H=base.H,
        lam=base.lam,
        bounds=(np.full(3, -bound), np.full(3, bound)),
        fallback=fallback,
        compiled=compiled,
    )


def _random_states(man, n, seed):
    rng = np.random.default_rng(seed)
    Q = man.random_point(rng, n)
    V = man.random_tangent(rng, Q, 4.0)
    t = rng.uniform(0.0, 5.0, n)
    return [(float(t[i]), Q[i], V[i]) for i in range(n)]


def _count_conclude(ctrl, monkeypatch):
    calls = []
    real = ctrl.qp_backend.conclude

    def counting(solved, t0):
        calls.append(solved[2])
        return real(solved, t0)

    monkeypatch.setattr(ctrl.qp_backend, "conclude", counting)
    return calls


# ------------------------------------------------------------------------------- the C call
def test_the_pinned_daqp_passes_the_layout_check():
    fns, note = cdaqp.state()
    assert fns is not None and note == ""
    assert set(fns) == set(cdaqp.SYMBOLS) | set(cdaqp.WS_SYMBOLS)  # a workspace is kept
    assert cdaqp.check()[1] == ""
    assert "C solver" in cdaqp.status_line()


def test_version_output_names_the_solve_path():
    out = subprocess.run(
        [sys.executable, "-m", "geocbf_spec.cli", "--version"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        check=True,
    ).stdout
    assert out.startswith("geocbf ") and "(compiled step:" in out and len(out.splitlines()) == 1


def test_a_hidden_symbol_turns_the_c_path_off_with_a_note():
    def hiding():
        raise KeyError("daqp_quadprog")

    fns, note = cdaqp.check(symbols=hiding)
    assert fns is None and "does not export" in note and "daqp_quadprog" in note


def test_another_daqp_version_is_refused(monkeypatch):
    monkeypatch.setattr(cdaqp, "SUPPORTED_DAQP", ("0.0.1",))
    fns, note = cdaqp.check()
    assert fns is None and "not a pinned version" in note


def test_a_settings_layout_mismatch_is_refused(monkeypatch):
    # a field read at the wrong offset (what a changed struct would look like)
    fields = list(cdaqp.SETTINGS)
    fields[1], fields[2] = ("dual_tol", 16, "d"), ("zero_tol", 8, "d")
    monkeypatch.setattr(cdaqp, "SETTINGS", tuple(fields))
    fns, note = cdaqp.check()
    assert fns is None and "DAQPSettings.dual_tol" in note


def test_a_wrong_answer_of_the_c_call_is_refused(monkeypatch):
    # the known-QP comparison: a struct read at the wrong place gives other answers
    monkeypatch.setattr(cdaqp, "RES_ITER", cdaqp.RES_EXIT)
    fns, note = cdaqp.check()
    assert fns is None and "known QP" in note


@pytest.mark.parametrize("fallback", ["zero", "least_violation"])
def test_with_the_c_path_off_the_answers_are_the_same(fig3, fallback, monkeypatch):
    """Symbol hidden / layout refused: the compiled step keeps today's path, same results."""
    with_c = _controller(fig3, fallback)
    monkeypatch.setattr(cdaqp, "_STATE", [(None, "daqp's shared library does not export x")])
    without = _controller(fig3, fallback)
    assert with_c._fast.c_path and not without._fast.c_path
    statuses = set()
    for t, q, v in _random_states(fig3.manifold, 150, seed=5):
        a, b = with_c.step(t, q, v), without.step(t, q, v)
        _same(a, b)
        statuses.add(a.status)
    assert {"optimal", "infeasible_fallback"} <= statuses


# ------------------------------------------------------------------------------- the fused step
@pytest.mark.parametrize("fallback", ["zero", "least_violation"])
@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter"])
def test_fused_step_equals_reference_on_random_states(fig3, fallback, kind, monkeypatch):
    fast = _controller(fig3, fallback, kind)
    slow = _controller(fig3, fallback, kind, compiled=False)
    handed = _count_conclude(fast, monkeypatch)
    n_inf = 0
    for t, q, v in _random_states(fig3.manifold, 300, seed=17):
        a, b = fast.step(t, q, v), slow.step(t, q, v)
        _same(a, b)
        n_inf += a.status == "infeasible_fallback"
        # RK4 stage points: unchecked, off the manifold
        a, b = fast.step(t, 1.001 * q, v, check=False), slow.step(t, 1.001 * q, v, check=False)
        _same(a, b)
    assert n_inf >= 10  # the infeasible steps are exercised ...
    assert handed == []  # ... and concluded in compiled code, like the optima


def test_what_compiled_code_does_not_conclude_goes_to_the_backend(fig3, monkeypatch):
    """A failed acceptance test (here: forced by a negative tolerance) is a HANDOFF; the backend
    concludes it on its own checks, exactly as the reference path does."""
    fast = _controller(fig3)
    slow = _controller(fig3, compiled=False)
    handed = _count_conclude(fast, monkeypatch)
    fs = fast._fast
    fs._fb[fs._ib_check[fast_mod.fused.I_AP] + K.AP_RES_TOL] = -1.0
    for t, q, v in _random_states(fig3.manifold, 60, seed=2):
        _same(fast.step(t, q, v), slow.step(t, q, v))
    assert "optimal" in handed and "infeasible" in handed


def test_the_solver_gets_a_copy_and_the_check_reads_the_original(fig3):
    fast = _controller(fig3)
    ws = fast.qp_backend.ws
    (qb, qc, _), _ = ws.solver_buffers()
    t, q, v = _random_states(fig3.manifold, 1, seed=3)[0]
    fast.step(t, q, v)
    assert not np.shares_memory(qb, qc)
    assert np.array_equal(qb, qc)  # the copy handed to daqp was the data checked


def test_closed_loop_is_unchanged(fig3, monkeypatch):
    q0, v0 = gc.build.initial_state(fig3.spec)
    a = gc.simulate(fig3, t_final=1.0, dt=2e-3, q0=q0, v0=v0)
    monkeypatch.setattr(fast_mod, "C_PATH", [False])
    ctrl = fig3.replace()
    assert not ctrl._fast.c_path
    b = gc.simulate(ctrl, t_final=1.0, dt=2e-3, q0=q0, v0=v0)
    for x, y in ((a.q, b.q), (a.v, b.v), (a.u, b.u)):
        assert np.abs(x - y).max() <= 1e-9


# ------------------------------------------------------------------------------- step_into
@pytest.mark.parametrize("kind", gc.CONTROLLER_KINDS)
def test_step_into_writes_what_step_returns(fig3, kind):
    ctrl = _controller(fig3, "least_violation", kind)
    out = ctrl.step_output()
    u, v_, active, buf = out.u, out.v, out.active, out.buffer
    for t, q, v in _random_states(fig3.manifold, 80, seed=9):
        r = ctrl.step(t, q, v)
        status = ctrl.step_into(out, t, q, v)
        assert status == out.status == r.status
        _same(out, r)
        assert out.u is u and out.v is v_ and out.active is active and out.buffer is buf
    # inputs the compiled step declines (lists) and bounds-free controllers: the same
    t, q, v = _random_states(fig3.manifold, 1, seed=1)[0]
    ctrl.step_into(out, t, q.tolist(), tuple(v))
    _same(out, ctrl.step(t, q, v))


def test_step_into_raises_what_step_raises(fig3):
    ctrl = _controller(fig3)
    out = ctrl.step_output()
    t, q, v = _random_states(fig3.manifold, 1, seed=4)[0]
    for args in ((t, 1.01 * q, v), (t, q, np.array([np.nan, 0.0, 0.0])), ("x", q, v)):
        with pytest.raises(StateError) as e1:
            ctrl.step(*args)
        with pytest.raises(StateError) as e2:
            ctrl.step_into(out, *args)
        assert str(e1.value).split(":", 1)[1] == str(e2.value).split(":", 1)[1]
    other = fig3.step_output()  # two constraints, not four
    with pytest.raises(UsageError, match="step_into: out"):
        ctrl.step_into(other, t, q, v)
    with pytest.raises(UsageError, match="step_into: out"):
        ctrl.step_into(None, t, q, v)  # type: ignore[arg-type]


def test_step_output_arrays_cannot_be_swapped(fig3):
    out = _controller(fig3).step_output()
    for name in ("u", "v", "active", "buffer"):
        with pytest.raises(AttributeError):
            setattr(out, name, np.zeros(3))


def test_a_deep_copy_is_a_rebuilt_controller(fig3):
    """copy.deepcopy used to copy the workspace's views apart from their buffer (the solver then
    saw stale data); with the C path it would share raw addresses. It now rebuilds."""
    import copy

    ctrl = _controller(fig3, "least_violation")
    ref = _controller(fig3, "least_violation", compiled=False)
    twin = copy.deepcopy(ctrl)
    assert twin is not ctrl and twin._fast is not ctrl._fast
    assert not np.shares_memory(twin._fast._fb, ctrl._fast._fb)
    del ctrl
    for t, q, v in _random_states(fig3.manifold, 60, seed=8):
        _same(twin.step(t, q, v), ref.step(t, q, v))


def test_a_deep_copy_keeps_the_class(fig3):
    import copy

    class Mine(gc.Controller):
        pass

    mine = Mine(**fig3.config())
    twin = copy.deepcopy(mine)
    assert type(twin) is Mine and twin.config().keys() == mine.config().keys()


# ------------------------------------------------------------- the one-call step (step17)
def _eager_twin(r):
    """The same fields in a frozen dataclass (what StepResult was): repr and == to compare."""
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class StepResult:
        u: np.ndarray
        v: np.ndarray
        delta: float
        status: str
        active: np.ndarray
        solve_time: float
        feasible: bool
        rows: object = dataclasses.field(repr=False)

    return StepResult(r.u, r.v, r.delta, r.status, r.active, r.solve_time, r.feasible, r.rows)


def test_the_one_call_step_serves_optimal_and_infeasible_steps(fig3, monkeypatch):
    """Both conclusions of the compiled call come back through ``ctrl._lean`` (FastStep.c_step),
    none through the general path, and they equal the reference path."""
    for fallback in ("zero", "least_violation"):
        ctrl, ref = _controller(fig3, fallback), _controller(fig3, fallback, compiled=False)
        assert ctrl._lean is not None
        general = []
        real_run = ctrl._fast.run
        monkeypatch.setattr(
            ctrl._fast, "run", lambda *a, g=general, r=real_run: g.append(a) or r(*a)
        )
        codes: list[int] = []
        lean = ctrl._lean

        def counting(*args, lean=lean, codes=codes):
            codes.append(lean(*args))
            return codes[-1]

        object.__setattr__(ctrl, "_lean", counting)  # white box: the Controller is frozen
        object.__setattr__(ctrl, "_direct", None)  # the inlined c_step: through ``_lean``
        for t, q, v in _random_states(fig3.manifold, 150, seed=21):
            _same(ctrl.step(t, q, v), ref.step(t, q, v))
        assert {K.OK, fast_mod.fused.OK_INFEASIBLE} <= set(codes), set(codes)
        assert len(general) == sum(c not in (0, 4, 6) for c in codes)  # only declined ones


def test_a_lean_step_result_behaves_as_the_dataclass_did(fig3):
    import copy
    import dataclasses
    import pickle

    ctrl = _controller(fig3)
    ref = _controller(fig3, compiled=False)
    t, q, v = _random_states(fig3.manifold, 1, seed=3)[0]
    r, e = ctrl.step(t, q, v), ref.step(t, q, v)
    assert r._out is not None and e._out is None  # lazy (one buffer) and eager results
    for x in (r, e):
        twin = _eager_twin(x)
        assert repr(x) == repr(twin).replace("_eager_twin.<locals>.", "")  # the dataclass repr
        assert repr(x).startswith("StepResult(u=array(") and "rows" not in repr(x)
        assert x == x and not (x != x) and x != twin  # == is the dataclass's (same class only)
        with pytest.raises(TypeError):
            hash(x)  # like the frozen dataclass: its arrays are unhashable
        for name in (*x.__match_args__, "other"):
            with pytest.raises(AttributeError):
                setattr(x, name, 1.0)
        with pytest.raises(dataclasses.FrozenInstanceError):
            x.u = x.u
        with pytest.raises(dataclasses.FrozenInstanceError):
            del x.status
        for y in (pickle.loads(pickle.dumps(x)), copy.copy(x), copy.deepcopy(x)):
            _same(y, x)
            assert y.rows.V == x.rows.V and y.solve_time == x.solve_time
        assert type(x.delta) is float and type(x.feasible) is bool and type(x.status) is str
        assert x.active.dtype == bool and x.active.shape == (4,)
        assert x.rows.phi0.shape == (4, 3)
        # the dataclass protocol still applies (fields, asdict, astuple, replace)
        assert dataclasses.is_dataclass(x)
        assert [f.name for f in dataclasses.fields(x)] == list(x.__match_args__)
        d = dataclasses.asdict(x)
        assert d.keys() == set(x.__match_args__) and np.array_equal(d["u"], x.u)
        assert dataclasses.astuple(x)[3] == x.status
        y = dataclasses.replace(x, status="inaccurate_fallback")
        assert type(y) is type(x) and y.status == "inaccurate_fallback"
        assert y.u is x.u and y.rows is x.rows and x.status != y.status
    _same(r, e)
    assert r.u is r.u and r.rows is r.rows  # built once
    r2 = ctrl.step(t, q, -v)
    assert not np.shares_memory(r.u, r2.u) and not np.shares_memory(r.rows.g, r2.rows.g)
    assert r.u.base is r.v.base is r.rows.g.base is r.rows.phi0.base is r._out  # one buffer


def test_a_replaced_solver_turns_the_one_call_step_aside(fig3, monkeypatch):
    """Every replacement ``DaqpBackend.solves_through_daqp`` names (``daqp.solve``, a hook on the
    instance, on the class, on the base class): the one-call step stands aside (-1, nothing
    solved), the step runs on the general path, and the replacement is what solves."""
    from geocbf_spec.compiler import daqp_backend as db

    t, q, v = _random_states(fig3.manifold, 1, seed=5)[0]
    hooks = ("_call", "_solve_qp", "_solve_lp", "solve_loaded")
    cases = [("module", db.daqp, "solve")]
    cases += [("instance", None, name) for name in hooks]
    cases += [("class", db.DaqpBackend, name) for name in hooks]
    cases += [("base", db.QPBackendBase, "solve_loaded")]
    for where, owner, name in cases:
        ctrl = _controller(fig3)
        b = ctrl.qp_backend
        assert b.solves_through_daqp()
        calls: list[int] = []
        with monkeypatch.context() as m:
            target = b if owner is None else owner
            if isinstance(target, type):
                fn = vars(target).get(name, getattr(target, name))

                def spy(*a, fn=fn, calls=calls, **k):  # a plain function, bound as the original
                    calls.append(1)
                    return fn(*a, **k)

            else:
                real = getattr(target, name)

                def spy(*a, real=real, calls=calls, **k):
                    calls.append(1)
                    return real(*a, **k)

            m.setattr(target, name, spy)
            assert not b.solves_through_daqp(), (where, name)
            out = np.empty(ctrl._n_res)
            assert ctrl._lean(t, q, v, out, True) == -1  # the C path stands aside
            assert ctrl.step_into(ctrl.step_output(), t, q, v) == ctrl.step(t, q, v).status
            r = ctrl.step(t, q, v)
            assert r._out is None  # concluded on the general path
            if name in ("solve", "_call", "_solve_qp", "solve_loaded"):
                assert calls, (where, name)  # the replacement was called
        assert b.solves_through_daqp()  # restored
        assert ctrl.step(t, q, v)._out is not None


def test_layouts_the_entry_does_not_take_are_copied_never_compiled(fig3):
    """Read-only, strided, Fortran-ordered, float32 inputs and lists: the same answers, and the
    entry points keep their four signatures each once a C-contiguous and a read-only input have
    been stepped (C-contiguous writable points of 1 or 2 dimensions, and any layout, copied
    inside; never a new compilation)."""
    F = fast_mod.fused
    ctrl = _controller(fig3)
    t0, q0, v0 = _random_states(fig3.manifold, 1, seed=6)[0]
    ctrl.step(t0, q0.copy(), v0.copy())  # C-contiguous: compiles the entry's two layouts
    q1, v1 = q0.copy(), v0.copy()
    q1.setflags(write=False)
    ctrl.step(t0, q1, v1)  # read-only: adds the any-layout pair (fused.any_layouts), once
    n_step, n_into = len(F.step_entry.signatures), len(F.into_entry.signatures)
    assert n_step == n_into == 4
    out = ctrl.step_output()

    def ro(x):
        y = np.array(x)
        y.setflags(write=False)
        return y

    forms = (ro, lambda x: np.repeat(x, 2)[::2], np.asfortranarray, lambda x: x.astype(np.float32),
             lambda x: x.tolist())  # fmt: skip
    for t, q, v in _random_states(fig3.manifold, 10, seed=6):
        want = ctrl.step(t, q, v)
        for form in forms:
            qq, vv = form(q), form(v)
            exact = np.array(qq, dtype=float), np.array(vv, dtype=float)
            _same(ctrl.step(t, qq, vv), ctrl.step(t, *exact))
            ctrl.step_into(out, t, qq, vv)
            _same(out, ctrl.step(t, *exact))
        _same(ctrl.step(t, ro(q), ro(v)), want)
    with pytest.raises(StateError, match="shapes"):
        ctrl.step(0.0, np.zeros((1, 3)), np.zeros(3))  # another ndim: declined, then the error
    with pytest.raises(StateError, match="shapes"):
        ctrl.step(0.0, np.array([0.0, 0.0, 1.0]), np.zeros(4))
    assert len(F.step_entry.signatures) == n_step and len(F.into_entry.signatures) == n_into


_CACHED = r"""
import json
import numpy as np
from geocbf_spec.fast import cdaqp, fused
fns, note = cdaqp.state()  # solves the known QPs through ws_solve (i32_at, i64_at, f64_at)
src, dst = np.arange(20, dtype=np.uint8), np.zeros(20, dtype=np.uint8)
fused.copy_bytes(dst, src)  # i64_at through numba.carray
fns = (cdaqp.ws_solve, fused.copy_bytes)
print(json.dumps({
    "note": note, "copied": bool((dst == src).all()),
    "hits": [sum(f.stats.cache_hits.values()) for f in fns],
    "misses": [sum(f.stats.cache_misses.values()) for f in fns],
}))
"""


_CACHED_FUNCTIONS = ("cdaqp.ws_solve-", "fused.copy_bytes-")
"""The cache files (name prefixes) of the two functions :data:`_CACHED` checks."""


def _seed_cache(root: Path) -> int:
    """Copy this process's cached compilations of ``geocbf_spec.fast`` into the folder a process
    with ``NUMBA_CACHE_DIR=root`` caches them in, all but those of :data:`_CACHED_FUNCTIONS`;
    returns the number of files copied (0 when this process has none yet).

    Importing ``fused`` compiles the one-call step's entries (about 25 s cold), which the cache
    test does not look at: seeded, the first process compiles only the two functions checked
    (fresh in the copy: their misses are counted), the rest loads."""
    import shutil

    from numba.core import caching

    here = ROOT / "geocbf_spec" / "fast"
    # numba's locator for NUMBA_CACHE_DIR: public from numba 0.68, private in 0.61 (lowest pin)
    loc = getattr(caching, "UserProvidedCacheLocator", None)
    loc = loc or getattr(caching, "_UserProvidedCacheLocator", None)
    if loc is None:  # another numba layout: no seed, the first process compiles everything
        return 0
    dst = root / loc.get_suitable_cache_subpath(str(here / "kernels.py"))
    dst.mkdir(parents=True, exist_ok=True)
    n = 0
    for f in sorted(K.numba_cache_dir(here).glob("*")):
        if f.suffix in (".nbi", ".nbc", ".sha256") and not f.name.startswith(_CACHED_FUNCTIONS):
            shutil.copy2(f, dst / f.name)
            n += 1
    return n


def test_the_pointer_casts_made_by_one_factory_load_from_numba_s_cache(tmp_path):
    """The pointer-cast intrinsics come from one factory (closures): the functions that use
    them are cached on disk all the same -- a second process loads them, compiling nothing."""
    import json
    import os

    _seed_cache(tmp_path)  # the rest of the package's kernels: the two checked start fresh
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "PYTHONPATH": str(ROOT)}
    runs = []
    for _ in range(2):
        p = subprocess.run(
            [sys.executable, "-c", _CACHED], cwd=ROOT, env=env, capture_output=True, text=True,
            timeout=600,
        )  # fmt: skip
        assert p.returncode == 0, p.stderr[-2000:]
        runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
    first, second = runs
    assert first["note"] == second["note"] == "" and first["copied"] and second["copied"]
    assert all(m >= 1 for m in first["misses"]), first  # compiled (a fresh cache)
    assert second["misses"] == [0, 0] and all(h >= 1 for h in second["hits"]), second


def test_the_replacement_check_s_short_form_defers_to_the_full_one(fig3):
    """``solves_through_daqp`` answers the common case in one expression and hands anything
    else to the full check: the shipped method bound to this instance in its dict (what some
    monkeypatch versions leave behind) is not a replacement; the shipped function bound to
    another instance, or a plain function, is; and the one-call step follows the answer."""
    t, q, v = _random_states(fig3.manifold, 1, seed=7)[0]
    ctrl = _controller(fig3)
    b = ctrl.qp_backend
    assert b.solves_through_daqp() and ctrl.step(t, q, v)._out is not None
    other = _controller(fig3).qp_backend
    for name in ("_call", "_solve_qp", "_solve_lp", "solve_loaded"):
        setattr(b, name, getattr(b, name))  # the shipped method, bound to b: not a replacement
        assert name in vars(b) and b.solves_through_daqp(), name
        assert ctrl.step(t, q, v)._out is not None, name  # the one call
        setattr(b, name, getattr(other, name))  # bound to another backend: a replacement
        assert not b.solves_through_daqp(), name
        assert ctrl.step(t, q, v)._out is None, name  # the general path
        delattr(b, name)
        assert b.solves_through_daqp(), name


_SINGLE_BODY = r"""
import sys
import numpy as np
import geocbf_spec as gc
from geocbf_spec.build import initial_state
from geocbf_spec.fast import fused
spec = gc.load_spec("specs/paper_fig3_spherical_pendulum.yaml")
ctrl = gc.compile_spec(spec)
res = ctrl.step(0.0, *initial_state(spec))
assert ctrl.fast_reason is None and np.isfinite(res.u).all()
print("product" if "geocbf_spec.fast.product" in sys.modules else "no product")
print("alias" if fused.into_entry is fused.step_entry else "two entries")
"""


def test_a_single_body_controller_never_imports_the_product_step():
    """The product module's entry point compiles when the module is imported (13 s of a cold
    first step): a single body's build and step must not import it, and ``step_into`` shares
    ``step``'s compiled entry (one compile, not two)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", _SINGLE_BODY], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[:2] == ["no product", "alias"], out.stdout
