"""Issue 7: faults at run time -- typed errors, flagged fallbacks, divergence, nothing lost.

One test (or one parametrised family) per fault of issue 7 items 3 and 4:

* NaN / inf / off-manifold / wrong-shape states passed to ``step`` and ``evaluate`` -> StateError
  (and never a NaN control, even with the state check switched off);
* a QP backend (daqp and cvxpy) whose solve call raises, returns NaN marked solved, or reports
  its iteration limit / an inaccurate answer -> the spec's ``qp.fallback`` (zero or
  least_violation), a status saying so, u finite and within the input bounds;
* a diverging simulation (a huge gain; dynamics patched to produce inf) -> stopped with a
  "diverged" status, the data so far kept (and written by the CLI);
* interrupted or failing writes -> the previous ``summary.json`` / ``trajectory.npz`` intact and
  no temporary files; ``simulate`` refuses to overwrite results without ``--force``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_spec_bad_inputs import R3, S2, SO3

import geocbf_spec as gc
from geocbf_spec import cli, io
from geocbf_spec.build import initial_state
from geocbf_spec.compiler import daqp_backend
from geocbf_spec.compiler.qp import STATUSES
from geocbf_spec.errors import OutputError, StateError

BASES = {"R3": R3, "S2": S2, "SO3": SO3}
FAST = R3.replace("t_final: 5.0", "t_final: 0.02")


def controller(base: str = "R3", **replace: str) -> gc.Controller:
    text = BASES[base]
    for old, new in replace.items():
        text = text.replace(old, new)
    return gc.compile_spec(gc.loads_spec(text))


def x0(ctrl: gc.Controller) -> tuple[np.ndarray, np.ndarray]:
    return initial_state(ctrl.spec)


# ------------------------------------------------------------------------------ bad states


def _bad_states(name: str, q: np.ndarray, v: np.ndarray) -> dict[str, tuple[Any, Any]]:
    nan_q, inf_v = q.copy(), v.copy()
    nan_q.flat[0] = math.nan
    inf_v[1] = math.inf
    out = {
        "nan-q": (nan_q, v),
        "inf-v": (q, inf_v),
        "nan-v": (q, np.full(3, math.nan)),
        "wrong-shape-v": (q, np.zeros(4)),
        "wrong-shape-q": (np.zeros((2, 2)), v),
        "strings": (q, ["a", "b", "c"]),
    }
    if name == "S2":
        out["s2-not-unit"] = (1.01 * q, v)
        out["s2-not-tangent"] = (q, v + 0.5 * q)
    if name == "SO3":
        R = q.copy()
        R[0, 0] += 1e-3
        out["so3-not-orthogonal"] = (R, v)
        out["so3-reflection"] = (np.diag([1.0, 1.0, -1.0]), v)
    if name == "R3":
        out["r3-vector-as-matrix"] = (np.eye(3), v)
    return out


CASES = [
    (m, k)
    for m in BASES
    for k in _bad_states(m, np.zeros((3, 3)) if m == "SO3" else np.zeros(3), np.zeros(3))
]


@pytest.mark.parametrize(("manifold", "case"), CASES, ids=[f"{m}-{k}" for m, k in CASES])
@pytest.mark.parametrize("call", ["step", "evaluate"])
def test_bad_state_is_a_state_error(manifold: str, case: str, call: str) -> None:
    ctrl = controller(manifold)
    q, v = x0(ctrl)
    bq, bv = _bad_states(manifold, q, v)[case]
    with pytest.raises(StateError) as info:
        getattr(ctrl, call)(0.0, bq, bv)
    assert type(info.value) is StateError
    assert str(info.value).startswith("state: ")
    # the controller still works afterwards (no poisoned state)
    assert np.isfinite(ctrl.step(0.0, q, v).u).all()


@pytest.mark.parametrize("manifold", list(BASES))
def test_unchecked_nan_state_never_gives_a_nan_control(manifold: str) -> None:
    """``check=False`` (the RK4 stages) skips validation; a NaN control is still refused."""
    ctrl = controller(manifold)
    q, _ = x0(ctrl)
    with np.errstate(all="ignore"):
        try:
            res = ctrl.step(0.0, q, np.full(3, math.nan), check=False)
        except StateError as exc:
            assert "non-finite control" in str(exc)
        else:  # e.g. R3: u_ff does not depend on v, and the QP data are NaN -> v = 0, flagged
            assert np.isfinite(res.u).all() and np.isfinite(res.v).all()
            assert res.status == "solver_error_fallback"


def test_simulate_refuses_a_bad_initial_state() -> None:
    ctrl = controller("S2")
    q, v = x0(ctrl)
    with pytest.raises(StateError):
        gc.simulate(ctrl, t_final=0.01, dt=0.001, q0=2 * q, v0=v)


# ------------------------------------------------------------------------------ solver faults

ORIGINAL_DAQP_SOLVE = daqp_backend.daqp.solve


def _daqp_fault(kind: str, state: dict[str, Any]):
    def solve(H, f, A, bupper, blower, sense, **kw):
        if not state["armed"]:
            return ORIGINAL_DAQP_SOLVE(H, f, A, bupper, blower, sense, **kw)
        state["faults"] += 1
        n, m = np.shape(f)[0], np.shape(A)[0]
        if kind == "raises":
            raise RuntimeError("injected: daqp crashed")
        if kind == "nan_solved":  # exitflag 1 = optimal, with NaN everywhere
            return np.full(n, math.nan), math.nan, 1, {"lam": np.full(m, math.nan), "iterations": 1}
        if kind == "iteration_limit":  # exitflag -4, a plausible but unconverged point
            return np.ones(n), 0.0, -4, {"lam": np.zeros(m), "iterations": 1000}
        raise AssertionError(kind)

    return solve


def _cvxpy_fault(kind: str, state: dict[str, Any], original):
    def solve(self, *args, **kw):
        if not state["armed"]:
            return original(self, *args, **kw)
        state["faults"] += 1
        if kind == "raises":
            raise RuntimeError("injected: Clarabel crashed")
        if kind == "nan_solved":  # status "optimal" with NaN primal values
            for var in self.variables():
                var.save_value(np.full(var.shape, math.nan))
            self._status = "optimal"
            return math.nan
        if kind == "iteration_limit":  # Clarabel's MaxIterations surfaces as user_limit
            self._status = "user_limit"
            return None
        raise AssertionError(kind)

    return solve


def inject(
    monkeypatch: pytest.MonkeyPatch, ctrl: gc.Controller, backend: str, fault: str, *, always: bool
) -> dict[str, Any]:
    """Patch the backend's solver call (daqp.solve / cvxpy's Problem.solve) with a fault.

    ``always=False``: only the solver calls made by the step's *first* QP solve fail (a backend
    may retry inside it); the recovery (least-violation LP, relaxed second stage) runs for real.
    ``always=True``: every solver call fails.
    """
    state: dict[str, Any] = {"armed": always, "faults": 0}
    if backend == "daqp":
        monkeypatch.setattr(daqp_backend.daqp, "solve", _daqp_fault(fault, state))
    else:
        import cvxpy as cp

        monkeypatch.setattr(cp.Problem, "solve", _cvxpy_fault(fault, state, cp.Problem.solve))
    if not always:
        qp = ctrl._qp  # the compiled backend object
        first_solve = qp._solve_qp
        done = {"first": False}

        def solve_qp() -> Any:
            state["armed"] = not done["first"]
            done["first"] = True
            try:
                return first_solve()
            finally:
                state["armed"] = False

        monkeypatch.setattr(qp, "_solve_qp", solve_qp)
    return state


EXPECTED_STATUS = {
    "raises": "solver_error_fallback",
    "nan_solved": "inaccurate_fallback",
    "iteration_limit": "inaccurate_fallback",
}


@pytest.mark.parametrize("backend", ["daqp", "cvxpy"])
@pytest.mark.parametrize("fallback", ["zero", "least_violation"])
@pytest.mark.parametrize("fault", list(EXPECTED_STATUS))
@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter"])
def test_solver_fault_gives_the_flagged_fallback(
    backend: str, fallback: str, fault: str, kind: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The first solve call fails; the recovery solves (LP, relaxed QP) run for real."""
    text = R3.replace("H: identity", f"H: identity\n  backend: {backend}\n  fallback: {fallback}")
    spec = gc.loads_spec(text)
    lower, upper = (np.asarray(b) for b in (spec.qp.input_bounds.lower, spec.qp.input_bounds.upper))
    q, v = initial_state(spec)
    v = np.array([0.3, -0.2, 0.1])
    reference = gc.compile_spec(spec, kind=kind).step(0.0, q, v)
    assert reference.status == "optimal"
    ctrl = gc.compile_spec(spec, kind=kind)
    state = inject(monkeypatch, ctrl, backend, fault, always=False)
    res = ctrl.step(0.0, q, v)
    assert state["faults"] >= 1
    assert res.status == EXPECTED_STATUS[fault], res.status
    assert res.status in STATUSES
    assert np.isfinite(res.u).all() and np.isfinite(res.v).all() and math.isfinite(res.delta)
    assert np.all(res.u >= lower - 1e-9) and np.all(res.u <= upper + 1e-9), res.u
    if fallback == "zero":  # v = 0 (the paper), clipped into the box
        np.testing.assert_allclose(
            res.v, np.clip(0.0, lower - res.rows.u_ff, upper - res.rows.u_ff)
        )
    else:  # the state is feasible: least violation = the QP optimum (rows relaxed by ~1e-9)
        np.testing.assert_allclose(res.v, reference.v, atol=1e-5)
        assert res.feasible
    monkeypatch.undo()
    assert ctrl.step(0.0, q, v).status == "optimal"  # recovers once the solver works again


@pytest.mark.parametrize("backend", ["daqp", "cvxpy"])
@pytest.mark.parametrize("fallback", ["zero", "least_violation"])
@pytest.mark.parametrize("fault", list(EXPECTED_STATUS))
def test_solver_always_failing_falls_back_to_zero(
    backend: str, fallback: str, fault: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every solve fails (QP, least-violation LP, second stage): v = 0, flagged, finite."""
    text = S2.replace("H: identity", f"H: identity\n  backend: {backend}\n  fallback: {fallback}")
    text = text.replace("input_bounds: null", "input_bounds: {max_abs: 30}")
    ctrl = gc.compile_spec(gc.loads_spec(text))
    q, v = x0(ctrl)
    state = inject(monkeypatch, ctrl, backend, fault, always=True)
    res = ctrl.step(0.0, q, v)
    assert state["faults"] >= 2  # the QP and the least-violation LP were both tried
    assert res.status == EXPECTED_STATUS[fault]
    assert not res.feasible  # could not be established
    assert np.isfinite(res.u).all()
    np.testing.assert_allclose(res.v, np.clip(0.0, -30 - res.rows.u_ff, 30 - res.rows.u_ff))
    assert np.all(np.abs(res.u) <= 30 + 1e-9)


def test_solver_fault_in_a_simulation_is_counted(monkeypatch: pytest.MonkeyPatch) -> None:
    """A solver that fails every 10th call: the run completes, the fallbacks are flagged."""
    spec = gc.loads_spec(FAST)
    calls = {"n": 0}

    def flaky(*a: Any, **kw: Any) -> Any:
        calls["n"] += 1
        if calls["n"] % 10 == 0:
            raise RuntimeError("injected")
        return ORIGINAL_DAQP_SOLVE(*a, **kw)

    monkeypatch.setattr(daqp_backend.daqp, "solve", flaky)
    r = gc.simulate_spec(spec)
    assert r.stop_reason == "completed"
    s = r.summary()
    assert s["infeasible_steps"] > 0
    assert set(s["status_counts"]) <= {"optimal", "solver_error_fallback"}
    assert np.isfinite(r.u).all()


# ------------------------------------------------------------------------------ divergence

HUGE_GAIN = (
    R3.replace(
        "input_bounds: {lower: [-10, -10, -10], upper: [10, 10, 10]}", "input_bounds: null"
    ).replace("t_final: 5.0", "t_final: 0.5")
    + "controller: {kind: geometric_pd, kp: 1.0e+9, kd: 1.0e+5}\n"
)


def _assert_kept(r: gc.SimResult) -> None:
    assert r.stop_reason.startswith("diverged: "), r.stop_reason
    n = len(r.t)
    assert n >= 1
    for a in (r.q, r.v, r.u, r.V, r.g, r.h, r.status, r.tracking_error, r.manifold_error):
        assert len(a) == n
    for a in (r.t, r.q, r.v, r.u, r.V, r.g, r.h):
        assert np.isfinite(a).all()
    assert r.events and r.events[-1]["kind"] == "stop"
    json.dumps(r.summary(), allow_nan=False)  # summary.json can be written


def test_huge_gain_diverges_and_keeps_the_data() -> None:
    r = gc.simulate_spec(gc.loads_spec(HUGE_GAIN))
    _assert_kept(r)
    assert r.t[-1] < 0.5


@pytest.mark.parametrize("manifold", list(BASES))
def test_dynamics_producing_inf_stop_the_run(
    manifold: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The dynamics return inf after a while (mid Runge-Kutta step): stopped, data kept.

    The fault is planted in ``Controller.acceleration`` (a0 + B u), the one place the
    simulator evaluates the dynamics (compiled or not)."""
    ctrl = controller(manifold)
    original = gc.Controller.acceleration
    calls = {"n": 0}

    def acceleration(
        self: gc.Controller, q: np.ndarray, v: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        a = original(self, q, v, u)
        if self is not ctrl:
            return a
        calls["n"] += 1
        return a if calls["n"] < 42 else np.full_like(a, math.inf)

    # on the class: a Controller is immutable (its instance attributes cannot be replaced)
    monkeypatch.setattr(gc.Controller, "acceleration", acceleration)
    q, v = x0(ctrl)
    with np.errstate(all="ignore"):
        r = gc.simulate(ctrl, t_final=0.1, dt=0.001, q0=q, v0=v)
    _assert_kept(r)
    assert 5 <= len(r.t) < 101


def test_diverging_simulation_through_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(HUGE_GAIN)
    out = tmp_path / "out"
    rc = cli.main(["simulate", str(spec), "--out", str(out), "--quiet", "--no-plots"])
    captured = capsys.readouterr()
    assert rc == 0 and "Traceback" not in captured.err
    assert "diverged" in captured.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop_reason"].startswith("diverged")
    data = np.load(out / "trajectory.npz")
    assert len(data["t"]) == summary["steps"] >= 1


# ------------------------------------------------------------------------------ nothing lost


def _run(out: Path, spec: Path, *extra: str) -> int:
    return cli.main(["simulate", str(spec), "--out", str(out), "--quiet", "--no-plots", *extra])


def _snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def _no_temp_files(d: Path) -> None:
    left = [p.name for p in d.rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".")]
    assert not left, left


@pytest.fixture
def previous(tmp_path: Path, capsys: pytest.CaptureFixture) -> tuple[Path, Path, dict[str, bytes]]:
    """A spec and an output folder holding a previous run's results."""
    spec = tmp_path / "spec.yaml"
    spec.write_text(FAST)
    out = tmp_path / "out"
    assert _run(out, spec) == 0
    capsys.readouterr()
    snap = _snapshot(out)
    assert {"summary.json", "trajectory.npz"} <= set(snap)
    return spec, out, snap


def test_refuses_to_overwrite_without_force(previous, capsys: pytest.CaptureFixture) -> None:
    spec, out, snap = previous
    assert _run(out, spec) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "--force" in err
    assert _snapshot(out) == snap


def test_overwrites_with_force(previous, capsys: pytest.CaptureFixture) -> None:
    spec, out, _ = previous
    (out / "summary.json").write_text('{"controller": "an older run"}\n')
    assert _run(out, spec, "--force") == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "clf_cbf_qp" and summary["stop_reason"] == "completed"
    _no_temp_files(out)


def test_refuses_to_overwrite_one_of_several_controllers(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(FAST)
    out = tmp_path / "out"
    (out / "clf_qp").mkdir(parents=True)
    (out / "clf_qp" / "summary.json").write_text("{}\n")
    rc = _run(out, spec, "--controller", "geometric_pd,clf_qp")
    err = capsys.readouterr().err
    assert rc == 2 and "clf_qp" in err and "--force" in err
    assert not (out / "geometric_pd").exists()  # refused before anything ran
    assert _run(out, spec, "--controller", "geometric_pd,clf_qp", "--force") == 0
    assert json.loads((out / "clf_qp" / "summary.json").read_text())["controller"] == "clf_qp"


def test_interrupt_during_write_keeps_previous_results(
    previous, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """Ctrl-C while a file is being written (after its bytes, before the rename)."""
    spec, out, snap = previous

    def interrupted(fd: int) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(io.os, "fsync", interrupted)
    assert _run(out, spec, "--force") == 130
    assert "interrupted" in capsys.readouterr().err
    assert _snapshot(out) == snap
    _no_temp_files(out)


@pytest.mark.parametrize("target", ["trajectory.npz", "summary.json"])
def test_disk_full_mid_write_keeps_previous_results(
    previous, target: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """The writer writes half its bytes, then the disk is full: a clean error, old files kept."""
    spec, out, snap = previous
    real = io.atomic_write

    def failing(path: Path, writer: Any, mode: str = "w") -> None:
        if Path(path).name != target:
            return real(path, writer, mode)

        def half(fh: Any) -> None:
            fh.write(
                snap[target][: len(snap[target]) // 2].decode("latin-1")
                if "b" not in mode
                else snap[target][: len(snap[target]) // 2]
            )
            raise OSError(28, "No space left on device")

        return real(path, half, mode)

    monkeypatch.setattr(io, "atomic_write", failing)
    rc = _run(out, spec, "--force")
    err = capsys.readouterr().err
    assert rc == 2, err
    # issue 11: the message says what happened and names the output (not the staging) path
    assert err.count("\n") == 1
    assert err.startswith(f"error: no space left on device while writing {out / target};")
    assert "Traceback" not in err
    assert _snapshot(out) == snap  # the whole previous run, not only the file that failed
    _no_temp_files(out.parent)


def test_atomic_write_failure_leaves_old_file_and_no_temp(tmp_path: Path) -> None:
    p = tmp_path / "summary.json"
    io.write_json(p, {"a": 1})
    before = p.read_bytes()

    def boom(fh: Any) -> None:
        fh.write('{"a": 2, "b": ')
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        io.atomic_write(p, boom)
    assert p.read_bytes() == before
    with pytest.raises(ValueError):  # NaN is refused before anything is written
        io.write_json(p, {"a": math.nan})
    assert p.read_bytes() == before
    with pytest.raises(OutputError):
        io.write_text(tmp_path / "missing" / "x.txt", "x")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["summary.json"]


def test_outputs_get_ordinary_permissions(tmp_path: Path) -> None:
    """The temporary file is 0600; the output gets 0666 less the umask (or the old file's mode)."""
    p = tmp_path / "report.json"
    io.write_json(p, {"a": 1})
    assert (p.stat().st_mode & 0o777) == 0o666 & ~io._UMASK
    p.chmod(0o640)
    io.write_json(p, {"a": 2})
    assert (p.stat().st_mode & 0o777) == 0o640


def test_interrupted_verify_keeps_the_previous_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(FAST.replace("samples: 100", "samples: 50"))
    report = tmp_path / "report.json"
    argv = ["verify", str(spec), "--json", str(report), "--quiet"]
    assert cli.main(argv) in (0, 1, 3)
    before = report.read_bytes()
    assert json.loads(before)["verdict"] in ("pass", "fail", "inconclusive")

    def interrupted(fd: int) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(io.os, "fsync", interrupted)
    assert cli.main(argv) == 130
    assert report.read_bytes() == before
    _no_temp_files(tmp_path)
