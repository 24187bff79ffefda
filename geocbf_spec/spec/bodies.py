"""The spec models of composite bodies (SE3 and the like), registered by body kind.

A composite body (a :class:`~geocbf_spec.manifolds.registry.BodyEntry`: parts that are
registered manifolds) needs four spec models, which pydantic needs as classes with a literal
``manifold`` tag: the standalone system (``system: {manifold: SE3, ...}``), the same as a body of
a product (with a ``name``), its reference (one reference family per part, a field per part
name) and its initial state. A spec module defines them and registers them here with
:func:`register_body_models`; :mod:`geocbf_spec.spec.product_models` builds its unions from the
registered ones when it is imported: it imports the ``spec_module`` of every registered
:class:`~geocbf_spec.manifolds.registry.BodyEntry` first. A new composite body is one manifold
module (``manifolds/``, with its entry) and one spec module with its registration.

This module imports no spec model (so a body's spec module can import it first).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from ..manifolds.registry import RegistrationError, body_entry, body_names

__all__ = [
    "BodyModels",
    "body_models",
    "composite_body_names",
    "register_body_models",
]


@dataclass(frozen=True)
class BodyModels:
    """The spec models of one composite body kind.

    Attributes
    ----------
    name
        The body kind (its :class:`~geocbf_spec.manifolds.registry.BodyEntry` name).
    system
        The standalone system model (``manifold: Literal[name]``).
    body
        The model of the body in a product (the system's fields and ``name``).
    reference
        The reference model: one reference family per part, under the part's name.
    initial
        The initial-state model (the entry's ``initial_parts`` reads it).
    """

    name: str
    system: type[Any]
    body: type[Any]
    reference: type[Any]
    initial: type[Any]

    def __post_init__(self) -> None:
        parts = body_entry(self.name).part_names
        fields = tuple(getattr(self.reference, "model_fields", {}))
        if set(fields) != set(parts):
            raise RegistrationError(
                f"body models {self.name!r}: the reference model's fields {list(fields)} must "
                f"be the parts {list(parts)}"
            )
        for what, cls in (("system", self.system), ("body", self.body)):
            tag = getattr(cls, "model_fields", {}).get("manifold")
            args = getattr(getattr(tag, "annotation", None), "__args__", ())
            if tuple(args) != (self.name,):
                raise RegistrationError(
                    f"body models {self.name!r}: the {what} model's manifold tag must be "
                    f"Literal[{self.name!r}]"
                )

    @property
    def part_names(self) -> tuple[str, ...]:
        """The body's parts (from its registry entry)."""
        return body_entry(self.name).part_names


_MODELS: dict[str, BodyModels] = {}


def register_body_models(m: BodyModels) -> BodyModels:
    """Add the spec models of a composite body (a kind registers once)."""
    if m.name in _MODELS and _MODELS[m.name] is not m:
        raise RegistrationError(f"the spec models of body {m.name!r} are already registered")
    _MODELS[m.name] = m
    return m


def body_models() -> tuple[BodyModels, ...]:
    """The spec models of every registered composite body (each body entry's ``spec_module`` is
    imported first), in the bodies' registration order; a :class:`RegistrationError` names a
    body whose module registers no models."""
    out = []
    for name in body_names():
        importlib.import_module(body_entry(name).spec_module)
        if name not in _MODELS:
            raise RegistrationError(
                f"body {name!r}: its spec module {body_entry(name).spec_module!r} registers no "
                "BodyModels (call register_body_models there)"
            )
        out.append(_MODELS[name])
    return tuple(out)


def composite_body_names() -> tuple[str, ...]:
    """The composite body kinds that have spec models."""
    return tuple(m.name for m in body_models())
