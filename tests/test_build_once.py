"""Issue 12, item 5 ("Build once"): load validates, compile builds each object once; one list of
the controller's configuration; no number read out of a message; no module reads another's
private names.
"""

from __future__ import annotations

import ast
import dataclasses
import gc
import inspect
import weakref
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_spec_bad_inputs import R3, SO3

import geocbf_spec as gc_
from geocbf_spec import build
from geocbf_spec.compiler import feasibility, qp
from geocbf_spec.controller import CONFIG_FIELDS, Controller
from geocbf_spec.testing import rebuild
from geocbf_spec.tolerances import DEFAULT

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "specs").glob("*.yaml"))
BUILDERS = (
    "build_manifold",
    "build_constraints",
    "build_clf",
    "make_reference",
    "input_bounds",
    "evaluate_rows",
)
INCOMPATIBLE = (
    R3.replace(
        "input_bounds: {lower: [-10, -10, -10], upper: [10, 10, 10]}",
        "input_bounds: {max_abs: 0.1}",
    )
    .replace("q: [0.5, 0, 0]", "q: [2.9, 0, 0]")
    .replace("v: [0, 0, 0]", "v: [0.2, 0, 0]")
)


def _count_builds(monkeypatch: pytest.MonkeyPatch) -> dict[str, list[Any]]:
    made: dict[str, list[Any]] = {name: [] for name in BUILDERS}
    for name in BUILDERS:
        real = getattr(build, name)

        def counted(*a: Any, _real: Any = real, _name: str = name, **kw: Any) -> Any:
            out = _real(*a, **kw)
            made[_name].append(out)
            return out

        monkeypatch.setattr(build, name, counted)
    return made


# ------------------------------------------------------------------------------ (a) build once
@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_load_and_compile_build_each_object_once(monkeypatch, path):
    made = _count_builds(monkeypatch)
    spec = gc_.load_spec(path)
    ctrl = gc_.compile_spec(spec)
    # one trajectory for the reference and one per moving centre or direction
    moving = sum(bool(getattr(c, "moving", False)) for c in spec.constraints)
    assert {k: len(v) for k, v in made.items()} == {
        **dict.fromkeys(BUILDERS, 1),
        "make_reference": 1 + moving,
    }
    # the controller runs on the very objects the load-time checks were made with
    assert ctrl.manifold is made["build_manifold"][0]
    assert any(ctrl.reference is r for r in made["make_reference"])
    assert ctrl.clf is made["build_clf"][0]


def test_each_compiled_controller_owns_its_objects_and_agrees():
    spec = gc_.loads_spec(R3)
    first, second = gc_.compile_spec(spec), gc_.compile_spec(spec)
    assert first.manifold is not second.manifold and first.reference is not second.reference
    fresh = gc_.compile_spec(spec.model_copy())  # another Spec object: built from scratch
    q, v = np.array([0.5, 0.1, 0.0]), np.array([0.0, 0.2, 0.1])
    steps = [c.step(0.3, q, v) for c in (first, second, fresh)]
    for s in steps[1:]:
        assert np.array_equal(s.u, steps[0].u) and s.status == steps[0].status


def test_the_build_record_goes_with_the_spec():
    spec = gc_.loads_spec(R3)
    record = weakref.ref(build.build_spec(spec))
    assert build.build_spec(spec) is record()  # built once per spec object
    del spec
    gc.collect()
    assert record() is None  # no leak: dropped with the spec


def test_the_manifold_is_built_with_the_integrator_once():
    spec = gc_.loads_spec(SO3 + "simulation: {integrator: rkmk4}\n")
    assert spec.simulation.integrator == "rkmk4"
    assert gc_.compile_spec(spec).manifold.lie_group_flow is True
    assert gc_.compile_spec(gc_.loads_spec(SO3)).manifold.lie_group_flow is False


def test_built_arrays_are_read_only():
    built = build.build_spec(gc_.loads_spec(R3))
    for a in (built.constraints.centers, built.constraints.mu, built.q0, *built.bounds):
        with pytest.raises(ValueError):
            a[...] = 0.0


# --------------------------------------------------------------- (b) no number from a message
def test_feasibility_detail_takes_the_lp_value_not_the_message(monkeypatch):
    real = qp.QPBackendBase.solve

    def worded(self: Any, data: Any) -> Any:
        return dataclasses.replace(real(self, data), message="no number in these words")

    monkeypatch.setattr(qp.QPBackendBase, "solve", worded)
    phi0, r = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]), np.array([-1.0, -1.0])
    ok, detail = feasibility.hard_rows_feasibility(phi0, r)
    assert ok is False
    assert detail == "the least violation of the rows is t* = 1", detail


def test_the_least_violation_is_a_field_of_the_result():
    backend = gc_.compile_spec(gc_.loads_spec(R3), kind="clf_cbf_qp").qp_backend
    assert backend is not None
    phi0, box = np.array([[1.0, 0.0, 0.0]]), np.ones(3)
    data = qp.QPData(np.zeros(3), -1.0, phi0, np.array([-50.0]), lower=-box, upper=box)
    res = backend.solve(data)
    assert res.status == "infeasible_fallback"
    assert res.least_violation is not None and res.least_violation > 0
    assert f"t* = {res.least_violation:.3g}" in res.message
    ok = backend.solve(dataclasses.replace(data, d=np.array([1.0])))
    assert ok.status == "optimal" and ok.least_violation is None


def test_the_incompatible_spec_message_is_unchanged():
    with pytest.raises(gc_.SpecError) as e:
        gc_.loads_spec(INCOMPATIBLE)
    assert "(the least violation of the rows is t* = " in str(e.value)
    assert "so the QP is infeasible at t = 0" in str(e.value)


# ------------------------------------------------------------------- (c) one configuration
def test_the_configuration_is_the_constructor_signature():
    params = list(inspect.signature(Controller.__init__).parameters)[1:]
    assert CONFIG_FIELDS == tuple(params)


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and np.array_equal(a, b)
    if isinstance(a, tuple) and a and isinstance(a[0], np.ndarray):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            _same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
        )
    return a is b or a == b


class Double(Controller):
    """A test double: rebuild must keep the class."""


def _unusual() -> Controller:
    spec = gc_.loads_spec(R3)
    base = gc_.compile_spec(spec)
    # every field away from its default, so that a dropped one shows
    return Double(
        base.manifold,
        base.constraints,
        base.clf,
        base.reference,
        kind="safety_filter",
        kp=5.5,
        kd=2.5,
        H=np.diag([1.0, 2.0, 3.0]),
        lam=321.0,
        bounds=(np.full(3, -7.0), np.full(3, 8.0)),
        fallback="least_violation",
        backend="cvxpy",
        tolerances=dataclasses.replace(DEFAULT, qp_residual=2e-7),
        spec=spec,
        compiled=False,
    )


def test_every_configuration_field_survives_replace_and_rebuild():
    ctrl = _unusual()
    defaults = {
        k: p.default
        for k, p in inspect.signature(Controller.__init__).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    before = ctrl.config()
    assert set(before) == set(CONFIG_FIELDS)
    assert all(not _same(before[k], d) for k, d in defaults.items() if k != "H"), before
    for copy in (ctrl.replace(), ctrl.with_kind(ctrl.kind), rebuild(ctrl)):
        after = copy.config()
        for k in CONFIG_FIELDS:
            assert _same(before[k], after[k]), k
    assert type(rebuild(ctrl)) is Double and rebuild(ctrl).qp_backend.name == "cvxpy"
    # and a change is a change of that field only
    other = rebuild(ctrl, kp=1.5)
    assert other.kp == 1.5 and other.compiled is False and other.fallback == "least_violation"


def test_the_qp_backend_is_public_and_read_only():
    ctrl = gc_.compile_spec(gc_.loads_spec(R3))
    assert ctrl.qp_backend is not None and ctrl.qp_backend.structure.kind == ctrl.kind
    with pytest.raises(gc_.UsageError, match="immutable"):
        ctrl.qp_backend = None  # type: ignore[misc]
    assert gc_.compile_spec(gc_.loads_spec(R3), kind="geometric_pd").qp_backend is None


# -------------------------------------------------------------- (d) no foreign private names
ALLOWED = {("os", "_exit")}  # the standard library's documented os._exit


def _foreign_private_uses(path: Path) -> list[str]:
    found = []
    for n in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(n, ast.ImportFrom):
            found += [f"import {a.name}" for a in n.names if a.name.startswith("_") and
                      not a.name.startswith("__")]  # fmt: skip
        elif isinstance(n, ast.Attribute) and n.attr.startswith("_"):
            base = ast.unparse(n.value)
            if n.attr.startswith("__") or base in ("self", "cls", "super()"):
                continue
            if (base, n.attr) not in ALLOWED:
                found.append(f"{base}.{n.attr}")
        elif (
            isinstance(n, ast.Call)
            and isinstance(n.func, ast.Name)
            and n.func.id in ("getattr", "setattr", "hasattr")
            and len(n.args) > 1
            and isinstance(n.args[1], ast.Constant)
            and str(n.args[1].value).startswith("_")
            and not str(n.args[1].value).startswith("__")
        ):
            found.append(ast.unparse(n))
    return [f"{path.relative_to(ROOT)}: {x}" for x in found]


# Round 4 left animate.py reading plots.py's private helpers; round 5 made them public, so the
# list is empty. Nothing may read another module's private names.
PENDING_PUBLIC: set[str] = set()
# argparse has no public accessor for a parser's actions; the completion script is generated
# from them so that it never drifts from the parser
STDLIB_PRIVATE = {
    "geocbf_spec/completion.py: p._actions",
    "geocbf_spec/completion.py: argparse._SubParsersAction",
}
THIRD_PARTY_PRIVATE = {
    # numba's cache locator for NUMBA_CACHE_DIR is private in 0.61.2 (the lowest pin), public in
    # 0.68.1 (the tested pin): the public name is used where it exists
    "geocbf_spec/fast/kernels.py: getattr(caching, '_UserProvidedCacheLocator', None)",
}


def test_no_module_reads_another_modules_private_names():
    found = [x for p in sorted((ROOT / "geocbf_spec").rglob("*.py")) for x in
             _foreign_private_uses(p)]  # fmt: skip
    allowed = PENDING_PUBLIC | STDLIB_PRIVATE | THIRD_PARTY_PRIVATE
    assert [x for x in found if x not in allowed] == []
