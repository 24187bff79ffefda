"""Issue 11, the Python API and the controller: inputs, solvers, immutability, typed errors, runs.

* item 8: the inputs a user naturally passes (lists, tuples, float32, read-only or non-contiguous
  arrays) are converted once and served by the compiled step, with no new numba specialisation;
* item 9: nothing a QP solver does is trusted -- a solver writing into the arrays it is handed,
  or answering with arrays of the wrong shape / ``None``, gives a flagged fallback on both paths
  (never "optimal" with a violated row, never a ValueError); a Controller cannot be changed
  after construction (the compiled and reference paths would disagree);
* item 10: hostile argument types and values raise the exact GeocbfError subclass with a message
  naming the argument (table-driven);
* item 2: a run that stops at t = 0 still records the initial state (API and CLI);
* item 3: ``simulate`` refuses a run above ``max_steps`` with the estimate, overridable.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_spec_bad_inputs import R3, S2, SO3

import geocbf_spec as gc
from geocbf_spec import cli
from geocbf_spec.batch import simulate_many, step_batch
from geocbf_spec.build import build_constraints, initial_state
from geocbf_spec.compiler import daqp_backend
from geocbf_spec.compiler.qp import STATUSES
from geocbf_spec.errors import GeocbfError, StateError, UsageError
from geocbf_spec.fast import kernels as K
from geocbf_spec.spec.models import MAX_STEPS

BASES = {"R3": R3, "S2": S2, "SO3": SO3}
ORIGINAL_DAQP_SOLVE = daqp_backend.daqp.solve


def controller(base: str, **kw: Any) -> gc.Controller:
    return gc.compile_spec(gc.loads_spec(BASES[base]), **kw)


def states(ctrl: gc.Controller, n: int = 5) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """States of a short closed loop (off the points of D, where the compiled step declines)."""
    q0, v0 = initial_state(ctrl.spec)
    r = gc.simulate(ctrl, t_final=0.05, dt=1e-3, q0=q0, v0=v0)
    idx = np.linspace(1, len(r.t) - 1, n).astype(int)
    return [(float(r.t[i]), r.q[i], r.v[i]) for i in idx]


def _read_only(x: np.ndarray) -> np.ndarray:
    y = np.array(x)
    y.setflags(write=False)
    return y


def _strided(x: np.ndarray) -> np.ndarray:
    big = np.zeros((*x.shape, 2))
    big[..., 0] = x
    return big[..., 0]  # a non-contiguous view with the same values


FORMS: dict[str, Callable[[np.ndarray], Any]] = {
    "list": lambda x: x.tolist(),
    "tuple": lambda x: tuple(map(tuple, x)) if x.ndim == 2 else tuple(x.tolist()),
    "float32": lambda x: x.astype(np.float32),
    "longdouble": lambda x: x.astype(np.longdouble),
    "read-only": _read_only,
    "non-contiguous": _strided,
    "fortran": np.asfortranarray,
}

# ------------------------------------------------------------------------------ item 8: inputs


def _array_types(dispatcher: Any) -> list[Any]:
    from numba.core import types

    return [a for sig in dispatcher.signatures for a in sig if isinstance(a, types.Array)]


@pytest.mark.parametrize("base", list(BASES))
def test_layouts_never_compile_a_new_specialisation(base: str) -> None:
    """Read-only, non-contiguous, Fortran-ordered and converted inputs reuse the one signature."""
    assert K.AVAILABLE  # numba is a dependency: the compiled path must exist
    ctrl = controller(base)
    (t, q, v), *_ = states(ctrl, 1)
    ctrl.step(t, q, v)
    ctrl.acceleration(q, v, np.ones(3))
    n_step, n_accel = len(K.step_kernel.signatures), len(K.accel_kernel.signatures)
    for form in FORMS.values():
        for qq, vv in ((form(q), v), (q, form(v)), (form(q), form(v))):
            ctrl.step(t, qq, vv)
            if isinstance(qq, np.ndarray) and isinstance(vv, np.ndarray):
                ctrl.acceleration(qq, vv, _read_only(np.ones(3)))
    assert len(K.step_kernel.signatures) == n_step
    assert len(K.accel_kernel.signatures) == n_accel
    for a in _array_types(K.step_kernel) + _array_types(K.accel_kernel):
        assert a.layout == "C" and a.mutable and a.aligned, a


@pytest.mark.parametrize("base", list(BASES))
@pytest.mark.parametrize("form", list(FORMS))
def test_natural_inputs_stay_on_the_compiled_path(base: str, form: str) -> None:
    """Lists, tuples, float32 ... are served by the compiled kernel, with the same answer."""
    ctrl = controller(base)
    fs = ctrl._fast
    assert fs is not None
    real = fs._kernel
    calls = {"n": 0, "ok": 0}

    def counting(*args: Any) -> Any:
        code = real(*args)  # a TypeError (a layout the C entry does not take) ran nothing
        calls["n"] += 1
        calls["ok"] += code == K.OK
        return code

    fs._kernel = counting  # the FastStep is internal (not frozen); the Controller is
    if fs.c_path:  # issue 17: QP kinds run rows + C solve in one compiled call
        real = fs.step_entry
        fs.step_entry = counting
    for t, q, v in states(ctrl):
        qq, vv = FORMS[form](q), FORMS[form](v)
        # the same numbers as float64 arrays (float32 rounds the state: compare like with like)
        expected = ctrl.step(t, np.array(qq, dtype=float), np.array(vv, dtype=float))
        calls["n"] = calls["ok"] = 0
        got = ctrl.step(t, qq, vv)
        assert calls == {"n": 1, "ok": 1}, (form, calls)
        assert got.status == expected.status
        np.testing.assert_array_equal(got.u, expected.u)
        rows = ctrl.evaluate(t, qq, vv)
        np.testing.assert_allclose(rows.V, expected.rows.V, rtol=1e-10)


def test_integer_states_are_real_numbers() -> None:
    ctrl = controller("R3")
    a = ctrl.step(0.0, [0, 0, 0], [0, 0, 0])
    b = ctrl.step(0, np.zeros(3, dtype=np.int32), np.zeros(3, dtype=np.uint8))
    np.testing.assert_array_equal(a.u, b.u)


# ------------------------------------------------------------------------------ item 9: solvers


def _unsafe_state() -> tuple[gc.Controller, np.ndarray, np.ndarray]:
    """An R3 state inside C (h > 0) where v = 0 violates the CBF row (d < 0)."""
    ctrl = controller("R3")
    q, v = np.array([2.5, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    rows = ctrl.evaluate(0.0, q, v)
    _, d, *_ = ctrl.qp_inputs(rows, q)
    assert rows.h[0] > 0 and d[0] < 0
    return ctrl, q, v


def _cbf_ok(ctrl: gc.Controller, q: np.ndarray, v: np.ndarray, u: np.ndarray) -> bool:
    rows = ctrl.evaluate(0.0, q, v)
    lhs = rows.phi0 @ u + rows.phi1 + ctrl.constraints.mu * rows.h**3
    return bool(np.all(lhs >= -1e-7))


def _scribbler(H, f, A, bupper, blower, sense, **kw):
    """A 'solver' that writes into every array it is handed and claims x = 0 is optimal."""
    A[:] = 0.0
    bupper[:] = 1.0
    H[:] = 0.0
    f[:] = 0.0
    blower[:] = -1.0
    sense[:] = 7
    return np.zeros(len(f)), 0.0, 1, {"lam": np.zeros(len(bupper)), "iterations": 1}


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "reference"])
def test_a_solver_writing_into_its_inputs_is_not_trusted(
    compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    ctrl, q, v = _unsafe_state()
    ctrl = ctrl.replace(compiled=compiled)
    honest = ctrl.step(0.0, q, v)
    assert honest.status == "optimal" and _cbf_ok(ctrl, q, v, honest.u)
    ws = ctrl._qp.ws
    before = {k: getattr(ws, k).copy() for k in ("P", "f", "A", "b", "b_lower", "sense")}
    monkeypatch.setattr(daqp_backend.daqp, "solve", _scribbler)
    res = ctrl.step(0.0, q, v)
    assert not _cbf_ok(ctrl, q, v, res.u)  # x = 0 is unsafe here ...
    assert res.status != "optimal" and res.status in STATUSES  # ... and is not passed as optimal
    assert np.isfinite(res.u).all()
    for k, x in before.items():  # the checked arrays are not the ones the solver scribbled on
        np.testing.assert_array_equal(getattr(ws, k), x, err_msg=k)
    monkeypatch.undo()
    again = ctrl.step(0.0, q, v)  # nothing the solver wrote survives into the next step
    assert again.status == "optimal"
    np.testing.assert_array_equal(again.u, honest.u)


def _answer(kind: str):
    def solve(H, f, A, bupper, blower, sense, **kw):
        x, obj, flag, info = ORIGINAL_DAQP_SOLVE(H, f, A, bupper, blower, sense, **kw)
        info = dict(info)
        n, m = len(f), len(bupper)
        if kind == "lam None":
            info["lam"] = None
        elif kind == "x None":
            x = None
        elif kind == "x short":
            x = x[:-1]
        elif kind == "x 2-d":
            x = x[:, None]
        elif kind == "lam short":
            info["lam"] = info["lam"][:-1]
        elif kind == "lam scalar":
            info["lam"] = 0.0
        elif kind == "x strings":
            x = ["a"] * n
        elif kind == "x complex":
            x = x + 1j
        elif kind == "lam object":
            info["lam"] = np.array([object()] * m)
        elif kind == "exitflag array":
            flag = np.array([1, 1])
        elif kind == "exitflag str":
            flag = "1"
        elif kind == "iterations str":
            info["iterations"] = "many"
        elif kind == "info None":
            info = None
        elif kind == "returns None":
            return None
        elif kind == "returns 2-tuple":
            return x, flag
        else:
            raise AssertionError(kind)
        return x, obj, flag, info

    return solve


ANSWERS = [
    "lam None", "x None", "x short", "x 2-d", "lam short", "lam scalar", "x strings", "x complex",
    "lam object", "exitflag array", "exitflag str", "iterations str", "info None", "returns None",
    "returns 2-tuple",
]  # fmt: skip


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "reference"])
@pytest.mark.parametrize("fallback", ["zero", "least_violation"])
@pytest.mark.parametrize("answer", ANSWERS)
def test_unusable_solver_answers_give_a_flagged_fallback(
    answer: str, fallback: str, compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every solver call (QP, least-violation LP, relaxed QP) answers unusably: flagged, finite."""
    ctrl, q, v = _unsafe_state()
    ctrl = ctrl.replace(compiled=compiled, fallback=fallback)
    monkeypatch.setattr(daqp_backend.daqp, "solve", _answer(answer))
    res = ctrl.step(0.0, q, v)
    assert res.status == "solver_error_fallback", res.status
    assert not res.feasible and np.isfinite(res.u).all() and math.isfinite(res.delta)
    np.testing.assert_allclose(res.v, np.clip(0.0, -10 - res.rows.u_ff, 10 - res.rows.u_ff))


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "reference"])
@pytest.mark.parametrize(
    "solved",
    [
        None,
        (np.zeros(4), np.zeros(7), "optimal"),
        (np.zeros(4), np.zeros(7), "optimal!", 1, ""),
        (np.zeros(4), np.zeros(7), "optimal", "many", 5),
        [np.zeros(4), np.zeros(7), "optimal", 1, ""],
    ],
    ids=["None", "3-tuple", "unknown-outcome", "bad-iterations", "list"],
)
def test_a_backend_returning_garbage_gives_a_flagged_fallback(compiled: bool, solved: Any) -> None:
    """The backend hook itself (``_solve_qp``/``_solve_lp``) returns something malformed."""
    ctrl, q, v = _unsafe_state()
    ctrl = ctrl.replace(compiled=compiled)
    backend = ctrl._qp  # the backend object is internal and mutable; the Controller is not
    backend._solve_qp = backend._solve_lp = lambda: solved
    res = ctrl.step(0.0, q, v)
    assert res.status in STATUSES and res.status != "optimal"
    assert np.isfinite(res.u).all()


def test_controller_is_immutable() -> None:
    ctrl = controller("S2", kind="safety_filter")
    t, q, v = states(ctrl, 1)[0]
    before = ctrl.step(t, q, v).u
    for name, value in (("kp", 100.0), ("kd", 0.1), ("lam", 1.0), ("kind", "geometric_pd")):
        with pytest.raises(UsageError, match=rf"immutable.*replace\({name}=") as info:
            setattr(ctrl, name, value)
        assert type(info.value) is UsageError
    with pytest.raises(UsageError, match="immutable"):
        ctrl.anything_new = 1
    with pytest.raises(UsageError, match="immutable"):
        del ctrl.kp
    # its arrays are read-only (numpy's own ValueError); the caller's arrays are left writable
    for arr in (ctrl.H, ctrl.H_inv, ctrl.constraints.centers, ctrl.constraints.mu):
        with pytest.raises(ValueError, match="read-only"):
            arr.flat[0] = 123.0
    base = controller("S2")
    cs = build_constraints(base.spec)
    lower = np.full(3, -30.0)
    mine = gc.Controller(base.manifold, cs, base.clf, base.reference, bounds=(lower, -lower))
    assert not mine.constraints.mu.flags.writeable and not mine.bounds[0].flags.writeable
    assert lower.flags.writeable  # the controller made its own copy of the bounds
    # a ConstraintSet copies what it is given into read-only arrays at construction
    mu = np.array(cs.mu)
    cs2 = gc.ConstraintSet(cs.names, cs.centers, cs.b, cs.sign, cs.gamma, mu)
    assert mu.flags.writeable and not cs.mu.flags.writeable and not cs2.mu.flags.writeable
    # nothing changed: both paths still agree with the first answer
    np.testing.assert_array_equal(ctrl.step(t, q, v).u, before)
    np.testing.assert_allclose(ctrl.replace(compiled=False).step(t, q, v).u, before, rtol=1e-9)
    assert ctrl.kp == base.kp
    changed = ctrl.replace(kp=100.0)
    assert changed.kp == 100.0 and ctrl.kp == base.kp
    np.testing.assert_allclose(
        changed.step(t, q, v).u, changed.replace(compiled=False).step(t, q, v).u, rtol=1e-9
    )


# ------------------------------------------------------------------------------ item 10: types

S2_CTRL = controller("S2")
Q0, V0 = (np.asarray(x, dtype=float) for x in initial_state(S2_CTRL.spec))
QB, VB = np.stack([Q0, Q0]), np.stack([V0, V0])
SPEC = S2_CTRL.spec


def _started(fraction: float) -> None:
    """A progress callback: a refused run must never start (fail fast, not after hours)."""
    raise AssertionError("the run started")


def _sim(**kw: Any) -> Callable[[], Any]:
    args: dict[str, Any] = {"t_final": 0.005, "dt": 0.001, "q0": Q0, "v0": V0} | kw
    return lambda: gc.simulate(S2_CTRL, **args)


def _sim_spec(**kw: Any) -> Callable[[], Any]:
    args: dict[str, Any] = {"t_final": 0.005} | kw
    return lambda: gc.simulate_spec(SPEC, **args)


def _many(**kw: Any) -> Callable[[], Any]:
    args: dict[str, Any] = {"t_final": 0.005, "dt": 0.001, "Q0": QB, "V0": VB} | kw
    return lambda: simulate_many(S2_CTRL, **args)


def _replace(**kw: Any) -> Callable[[], Any]:
    return lambda: S2_CTRL.replace(**kw)


step, evaluate = S2_CTRL.step, S2_CTRL.evaluate
STR3 = ["0", "3", "0"]
CASES: list[tuple[str, Callable[[], Any], type[GeocbfError], str]] = [
    # states: strings, complex numbers, bools, None (step, evaluate, step_batch, simulate)
    ("step q strings", lambda: step(0.0, [str(x) for x in Q0], V0), StateError, "q"),
    ("step v strings", lambda: step(0.0, Q0, STR3), StateError, "v"),
    ("step q a string", lambda: step(0.0, "abc", V0), StateError, "q"),
    ("step q complex", lambda: step(0.0, Q0 + 0j, V0), StateError, "q"),
    ("step v complex list", lambda: step(0.0, Q0, [0, 3 + 1j, 0]), StateError, "v"),
    ("step v bool array", lambda: step(0.0, Q0, np.zeros(3, bool)), StateError, "v"),
    ("step v bool list", lambda: step(0.0, Q0, [False, True, False]), StateError, "v"),
    ("step v bool mixed", lambda: step(0.0, Q0, [0.0, True, 0.0]), StateError, "v"),
    ("step q np.bool_ in list", lambda: step(0.0, [np.True_, 0.0, 0.0], V0), StateError, "q"),
    ("step q None", lambda: step(0.0, None, V0), StateError, "q"),
    ("step v dict", lambda: step(0.0, Q0, {"x": 1}), StateError, "v"),
    ("step v ragged", lambda: step(0.0, Q0, [1.0, [2.0, 3.0]]), StateError, "v"),
    ("step v bytes", lambda: step(0.0, Q0, b"abc"), StateError, "v"),
    ("step unchecked strings", lambda: S2_CTRL.step(0.0, Q0, STR3, check=False), StateError, "v"),
    ("evaluate v strings", lambda: evaluate(0.0, Q0, STR3), StateError, "v"),
    ("evaluate q complex", lambda: evaluate(0.0, Q0 + 1j, V0), StateError, "q"),
    ("evaluate v bools", lambda: evaluate(0.0, Q0, [True] * 3), StateError, "v"),
    ("batch V strings", lambda: step_batch(S2_CTRL, 0.0, QB, VB.astype(str)), StateError, "V"),
    ("batch Q complex", lambda: step_batch(S2_CTRL, 0.0, QB + 0j, VB), StateError, "Q"),
    ("batch V bool", lambda: step_batch(S2_CTRL, 0.0, QB, VB > 0), StateError, "V"),
    ("batch checked V bool", lambda: step_batch(S2_CTRL, 0.0, QB, VB > 0, check=True),
     StateError, "V"),
    ("batch Q wrong shape", lambda: step_batch(S2_CTRL, 0.0, QB[:, :2], VB), StateError, "Q"),
    ("sim q0 strings", _sim(q0=[str(x) for x in Q0]), StateError, "q"),
    ("sim v0 complex", _sim(v0=V0 + 1j), StateError, "v"),
    ("sim v0 bools", _sim(v0=[False, True, False]), StateError, "v"),
    ("many V0 strings", _many(V0=VB.astype(str)), StateError, "V"),
    # times: a real finite number, not a bool or a string
    ("step t str", lambda: step("0", Q0, V0), StateError, "t"),
    ("step t bool", lambda: step(True, Q0, V0), StateError, "t"),
    ("step t np.bool_", lambda: step(np.True_, Q0, V0), StateError, "t"),
    ("step t None", lambda: step(None, Q0, V0), StateError, "t"),
    ("step t nan", lambda: step(math.nan, Q0, V0), StateError, "t"),
    ("step t inf", lambda: step(math.inf, Q0, V0), StateError, "t"),
    ("step t complex", lambda: step(1j, Q0, V0), StateError, "t"),
    ("step t list", lambda: step([0.0], Q0, V0), StateError, "t"),
    ("step t huge int", lambda: step(10**400, Q0, V0), StateError, "t"),
    ("evaluate t str", lambda: evaluate("0", Q0, V0), StateError, "t"),
    ("reference_at t str", lambda: S2_CTRL.reference_at("0"), StateError, "t"),
    ("batch t str", lambda: step_batch(S2_CTRL, "0", QB, VB), StateError, "t"),
    ("batch t wrong length", lambda: step_batch(S2_CTRL, np.zeros(3), QB, VB), StateError, "t"),
    ("batch t nan array", lambda: step_batch(S2_CTRL, [0.0, math.nan], QB, VB), StateError, "t"),
    # run settings
    ("sim t_final str", _sim(t_final="0.01"), UsageError, "t_final"),
    ("sim t_final bool", _sim(t_final=True), UsageError, "t_final"),
    ("sim t_final inf", _sim(t_final=math.inf), UsageError, "t_final"),
    ("sim t_final nan", _sim(t_final=math.nan), UsageError, "t_final"),
    ("sim dt str", _sim(dt="x"), UsageError, "dt"),
    ("sim dt negative", _sim(dt=-1e-3), UsageError, "dt"),
    ("sim dt > t_final", _sim(t_final=0.0005, dt=0.001), UsageError, "dt"),
    ("sim record_every -1", _sim(record_every=-1), UsageError, "record_every"),
    ("sim record_every 0", _sim(record_every=0), UsageError, "record_every"),
    ("sim record_every 1.5", _sim(record_every=1.5), UsageError, "record_every"),
    ("sim record_every 2.0", _sim(record_every=2.0), UsageError, "record_every"),
    ("sim record_every True", _sim(record_every=True), UsageError, "record_every"),
    ("sim record_every str", _sim(record_every="2"), UsageError, "record_every"),
    ("sim control_period -1", _sim(control_period=-1.0), UsageError, "control_period"),
    ("sim control_period str", _sim(control_period="0.01"), UsageError, "control_period"),
    ("sim control_period < dt", _sim(control_period=1e-4), UsageError, "control_period"),
    ("sim project str", _sim(project="no"), UsageError, "project"),
    ("sim progress not callable", _sim(progress=5), UsageError, "progress"),
    ("sim max_steps 0", _sim(max_steps=0), UsageError, "max_steps"),
    ("sim max_steps float", _sim(max_steps=1e3), UsageError, "max_steps"),
    ("sim too many steps", _sim(t_final=1e7, progress=_started), UsageError, "max_steps"),
    ("spec t_final str", _sim_spec(t_final="0.01"), UsageError, "t_final"),
    ("spec dt str", _sim_spec(dt="0.001"), UsageError, "dt"),
    ("spec record_every -1", _sim_spec(record_every=-1), UsageError, "record_every"),
    ("spec record_every 2.5", _sim_spec(record_every=2.5), UsageError, "record_every"),
    ("spec t_final 1e7", _sim_spec(t_final=1e7, progress=_started), UsageError, "max_steps"),
    ("spec kind", _sim_spec(kind="nope"), UsageError, "kind"),
    ("spec not a spec", lambda: gc.simulate_spec("specs/x.yaml"), UsageError, "spec"),
    ("compile not a spec", lambda: gc.compile_spec({"name": "x"}), UsageError, "spec"),
    ("compile backend", lambda: gc.compile_spec(SPEC, backend="gurobi"), UsageError, "backend"),
    ("many t_final str", _many(t_final="1"), UsageError, "t_final"),
    ("many control_period -1", _many(control_period=-1), UsageError, "control_period"),
    ("many project str", _many(project="yes"), UsageError, "project"),
    # replace / Controller: validated as the spec is (positive finite gains, SPD H, ...)
    ("replace kp -5", _replace(kp=-5), UsageError, "kp"),
    ("replace kp nan", _replace(kp=math.nan), UsageError, "kp"),
    ("replace kp inf", _replace(kp=math.inf), UsageError, "kp"),
    ("replace kp str", _replace(kp="1"), UsageError, "kp"),
    ("replace kp bool", _replace(kp=True), UsageError, "kp"),
    ("replace kp tiny", _replace(kp=1e-300), UsageError, "kp"),
    ("replace kd 0", _replace(kd=0), UsageError, "kd"),
    ("replace lam 0", _replace(lam=0.0), UsageError, "lam"),
    ("replace lam -1", _replace(lam=-1.0), UsageError, "lam"),
    ("replace H -I", _replace(H=-np.eye(3)), UsageError, "H"),
    ("replace H zeros", _replace(H=np.zeros((3, 3))), UsageError, "H"),
    ("replace H 2x2", _replace(H=[[1.0, 0.0], [0.0, 1.0]]), UsageError, "H"),
    ("replace H str", _replace(H="eye"), UsageError, "H"),
    ("replace H asymmetric", _replace(H=[[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]]),
     UsageError, "H"),
    ("replace kind", _replace(kind="mpc"), UsageError, "kind"),
    ("replace fallback", _replace(fallback="panic"), UsageError, "fallback"),
    ("replace backend", _replace(backend="osqp"), UsageError, "backend"),
    ("replace bounds short", _replace(bounds=(np.ones(2), np.ones(2))), UsageError, "bounds"),
    ("replace bounds crossed", _replace(bounds=(np.ones(3), np.zeros(3))), UsageError, "bounds"),
    ("replace bounds str", _replace(bounds="wide"), UsageError, "bounds"),
    ("replace bounds bools", _replace(bounds=([True] * 3, [True] * 3)), UsageError, "bounds"),
    ("replace manifold str", _replace(manifold="S2"), UsageError, "manifold"),
    ("replace constraints None", _replace(constraints=None), UsageError, "constraints"),
    ("replace clf dict", _replace(clf={"alpha": 1}), UsageError, "clf"),
    ("replace reference fn", _replace(reference=lambda t: t), UsageError, "reference"),
    ("replace tolerances", _replace(tolerances=1e-6), UsageError, "tolerances"),
    ("replace compiled str", _replace(compiled="no"), UsageError, "compiled"),
    ("replace spec str", _replace(spec="specs/x.yaml"), UsageError, "spec"),
    ("sim t_final/dt overflows", _sim(t_final=1e10, dt=1e-320, progress=_started), UsageError,
     "max_steps"),
    ("sim t_final huge int", _sim(t_final=10**400), UsageError, "t_final"),
    ("replace unknown", _replace(gain=1.0), UsageError, "gain"),
    ("replace R3 constraints on S2", _replace(constraints=controller("SO3").constraints),
     UsageError, "constraints"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("call", "error", "name"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_api_raises_the_typed_error_naming_the_argument(
    call: Callable[[], Any], error: type[GeocbfError], name: str
) -> None:
    with pytest.raises(GeocbfError) as info:
        call()
    assert type(info.value) is error, (type(info.value), info.value)
    msg = str(info.value)
    assert "\n" not in msg
    assert any(f"{name}{c}" in msg for c in ":=.[") or f"'{name}'" in msg, msg


def test_too_many_steps_gives_the_estimate_and_can_be_overridden() -> None:
    with pytest.raises(UsageError) as info:
        gc.simulate_spec(SPEC, t_final=1e7, progress=_started)
    msg = str(info.value)
    assert "1e+10 steps" in msg and f"max_steps = {MAX_STEPS:g}" in msg and "max_steps >=" in msg
    with pytest.raises(UsageError, match="about 50 steps"):
        gc.simulate(S2_CTRL, t_final=0.05, dt=1e-3, max_steps=49)
    r = gc.simulate(S2_CTRL, t_final=0.05, dt=1e-3, max_steps=50)
    assert len(r.t) == 51
    with pytest.raises(UsageError, match="max_steps"):
        simulate_many(S2_CTRL, 0.05, 1e-3, QB, VB, max_steps=10)


# ------------------------------------------------------------------------------ item 2: short runs

HUGE_SPEED = S2.replace("v: [0, 3, 0]", "v: [0, 3.0e7, 0]")


def test_a_run_stopping_at_t0_keeps_the_initial_record() -> None:
    spec = gc.loads_spec(HUGE_SPEED)
    r = gc.simulate_spec(spec, t_final=0.01)
    assert r.stop_reason.startswith("diverged: speed") and r.t.tolist() == [0.0]
    assert r.q.shape == (1, 3) and r.u.shape == (1, 3) and r.g.shape == (1, 1)
    s = r.summary()
    assert s["steps"] == 1 and s["t_final"] == 0.0 and s["final_tracking_error"] is not None
    json.dumps(s, allow_nan=False)


def test_the_shortest_runs_are_valid() -> None:
    for dt in (1e-3, 1e-9):
        r = gc.simulate(S2_CTRL, t_final=dt, dt=dt, q0=Q0, v0=V0, record_every=1000)
        assert r.t.tolist() == [0.0, dt] and r.stop_reason == "completed"
        json.dumps(r.summary(), allow_nan=False)


def test_no_finite_control_at_the_initial_state_is_a_state_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def step(self: gc.Controller, *a: Any, **kw: Any) -> Any:
        raise StateError("non-finite control [nan, nan, nan] at t=0.0")

    monkeypatch.setattr(gc.Controller, "step", step)
    with pytest.raises(StateError, match="initial state"):
        gc.simulate(S2_CTRL, t_final=0.01, dt=0.001, q0=Q0, v0=V0)


@pytest.mark.parametrize(
    ("text", "extra", "rc", "steps"),
    [
        (HUGE_SPEED, [], 0, 1),
        (S2, ["--t-final", "0.001", "--dt", "0.001"], 0, 2),
        (S2, ["--t-final", "0.0005", "--dt", "0.001"], 2, None),
    ],
    ids=["diverged-at-t0", "one-step", "dt-above-t-final"],
)
def test_short_runs_through_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture, text: str, extra: list[str], rc: int, steps: Any
) -> None:
    spec = tmp_path / "s2.yaml"
    spec.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["simulate", str(spec), "--out", str(out), "--quiet", *extra]) == rc
    err = capsys.readouterr().err
    if steps is None:
        assert err.startswith("error: --dt") and "Traceback" not in err
        return
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == steps
    with np.load(out / "trajectory.npz") as z:
        assert len(z["t"]) == steps and z["q"].shape == (steps, 3)
    assert summary["plots"] and all((out / p).is_file() for p in summary["plots"])
