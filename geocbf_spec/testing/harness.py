"""The object every property works on: a spec, its compiled controller and cached variants.

A :class:`SpecHarness` is built once per spec (compiling is the expensive part) and handed to
the properties together with one drawn :class:`Case`. It also builds the *transformed*
controllers the metamorphic properties compare against (:func:`rebuild`), preserving the
controller's class so that a test double stays a test double in every variant.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..controller import CONFIG_FIELDS, Controller

__all__ = ["Case", "PropertyFailure", "SpecHarness", "rebuild"]


def _lists(x: Any) -> Any:
    """numpy arrays (also nested in dicts/tuples) as plain lists, floats as floats."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {k: _lists(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_lists(v) for v in x]
    return x


@dataclass(frozen=True, eq=False)
class Case:
    """One drawn test case: a time, a state and the property's extra parameters.

    Attributes
    ----------
    t
        Time along the reference.
    q, v
        The state (``q`` of the manifold's point shape, ``v`` a 3-vector in velocity coordinates).
    params
        Property-specific parameters (an input ``u``, a rotation ``Q``, a scale ``c``, ...).
    label
        Which strategy branch produced the state (``"in_C"``, ``"boundary"``, ``"near_D"``, ...).
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    params: dict[str, Any] = field(default_factory=dict)
    label: str = ""

    def as_kwargs(self) -> dict[str, Any]:
        """Plain-Python form (lists), exactly what :func:`geocbf_spec.testing.replay` takes."""
        return {
            "t": float(self.t),
            "q": _lists(self.q),
            "v": _lists(self.v),
            "params": _lists(self.params),
        }

    def __repr__(self) -> str:
        kw = self.as_kwargs()
        extra = f", params={kw['params']!r}" if kw["params"] else ""
        lab = f", label={self.label!r}" if self.label else ""
        return f"Case(t={kw['t']!r}, q={kw['q']!r}, v={kw['v']!r}{extra}{lab})"

    @classmethod
    def from_kwargs(
        cls, t: float, q: Any, v: Any, params: dict[str, Any] | None = None, label: str = ""
    ) -> Case:
        """Inverse of :meth:`as_kwargs` (lists back to arrays)."""
        p = {k: (np.asarray(x, dtype=float) if isinstance(x, list) else x) for k, x in
             (params or {}).items()}  # fmt: skip
        return cls(float(t), np.asarray(q, dtype=float), np.asarray(v, dtype=float), p, label)


class PropertyFailure(AssertionError):
    """A property does not hold at a case; the message is a replayable report.

    Attributes ``prop`` (the property's name) and ``case`` (the :class:`Case`) are set by
    :meth:`SpecHarness.fail`.
    """

    prop: str = ""
    case: Case | None = None


def rebuild(ctrl: Controller, **overrides: Any) -> Controller:
    """A controller like ``ctrl`` with some constructor arguments replaced.

    Every other argument of :data:`~geocbf_spec.controller.CONFIG_FIELDS` is carried over
    (:meth:`Controller.config <geocbf_spec.Controller.config>`), and the class of ``ctrl`` is
    kept (a test double stays a double in every variant).
    """
    kw = ctrl.config()
    kw.update(overrides)
    pos = [kw.pop(k) for k in CONFIG_FIELDS[:4]]  # manifold, constraints, clf, reference
    return type(ctrl)(*pos, **kw)


class SpecHarness:
    """A spec with its compiled controller, strategies and cached controller variants.

    Parameters
    ----------
    spec
        A loaded spec (may be None when ``ctrl`` is given without one).
    ctrl
        The controller under test; compiled from ``spec`` when omitted. Pass a test double here.
    source
        Where the spec came from (a file path), for replay messages.
    """

    def __init__(self, spec: Any = None, ctrl: Controller | None = None, source: Any = None):
        from .. import api

        if ctrl is None:
            if spec is None:
                raise ValueError("SpecHarness: give a spec or a controller")
            ctrl = api.compile_spec(spec)
        self.spec = spec if spec is not None else ctrl.spec
        self.ctrl = ctrl
        self.source = None if source is None else str(source)
        self._variants: dict[tuple[Any, ...], Controller] = {}
        self._strategies: Any = None

    @classmethod
    def from_path(cls, path: str | Path, ctrl_factory: Any = None) -> SpecHarness:
        """Load and compile a spec file (``ctrl_factory(spec)`` may build a test double); a
        product spec gives a :class:`~geocbf_spec.testing.product.ProductHarness`."""
        from .. import api
        from ..spec.product import ProductSpec

        spec = api.load_any_spec(path)
        ctrl = ctrl_factory(spec) if ctrl_factory is not None else None
        if isinstance(spec, ProductSpec):  # the spec layer told the forms apart
            from .product import ProductHarness

            return ProductHarness(spec, ctrl, source=path)
        return cls(spec, ctrl, source=path)

    @property
    def name(self) -> str:
        """The spec's name (or the controller's kind when there is no spec)."""
        return str(getattr(self.spec, "name", None) or f"<{self.ctrl.kind} controller>")

    @property
    def properties(self) -> dict[str, Any]:
        """The properties that apply to this harness' spec, by name (single-body specs:
        :data:`~geocbf_spec.testing.properties.PROPERTIES`)."""
        from .properties import PROPERTIES

        return PROPERTIES

    @property
    def strategies(self) -> Any:
        """The :class:`~geocbf_spec.testing.strategies.SpecStrategies` of this spec (cached)."""
        if self._strategies is None:
            from .strategies import SpecStrategies

            self._strategies = SpecStrategies(self.ctrl, self.spec)
        return self._strategies

    def variant(self, kind: str | None = None, backend: str | None = None) -> Controller:
        """The controller with another kind and/or backend (cached)."""
        key = (kind or self.ctrl.kind, backend or self.ctrl.backend_name)
        if key == (self.ctrl.kind, self.ctrl.backend_name):
            return self.ctrl
        if key not in self._variants:
            self._variants[key] = rebuild(self.ctrl, kind=key[0], backend=key[1])
        return self._variants[key]

    def cbf_kind(self) -> str:
        """The controller kind CBF properties run on: the spec's if it has CBF rows."""
        return self.ctrl.kind if self.ctrl.kind in ("clf_cbf_qp", "safety_filter") else "clf_cbf_qp"

    def fail(self, prop: str, case: Case, reason: str) -> PropertyFailure:
        """A :class:`PropertyFailure` with the replayable report of ``case``."""
        kw = case.as_kwargs()
        src = self.source or "<spec>"
        call = (
            f"from geocbf_spec.testing import replay; replay({src!r}, {prop!r}, "
            f"t={kw['t']!r}, q={kw['q']!r}, v={kw['v']!r}"
            + (f", params={kw['params']!r}" if kw["params"] else "")
            + ")"
        )
        msg = (
            f"geocbf property {prop!r} failed for spec {self.name!r} ({src})\n"
            f"  reason: {reason}\n"
            f"  state ({case.label or 'drawn'}): t={kw['t']!r}, q={kw['q']!r}, v={kw['v']!r}\n"
            + (f"  params: {kw['params']!r}\n" if kw["params"] else "")
            + f"  replay: python -c {shlex.quote(call)}"  # safe to paste: the path is user text
        )
        exc = PropertyFailure(msg)
        exc.prop, exc.case = prop, case
        return exc
