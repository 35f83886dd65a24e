"""Data associators behind one interface, created by name.

``make_associator("nn", seed=0, fov=SensorFov())``. The modules are imported lazily, so a
method whose module is missing fails with one clear :class:`~slam.errors.SlamError`.
"""

from __future__ import annotations

import importlib
from typing import Any

from slam.association.apply import apply_association
from slam.association.base import AssociationResult, Associator, Scan, ScanDiagnostics
from slam.errors import SlamError

#: method name -> (module, class)
ASSOCIATORS: dict[str, tuple[str, str]] = {
    "known": ("slam.association.known", "KnownAssociator"),
    "nn": ("slam.association.nn", "NearestNeighbourAssociator"),
    "jcbb": ("slam.association.jcbb", "JcbbAssociator"),
    "lsda": ("slam.association.lsda", "LsdaAssociator"),
    "lsda-literal": ("slam.association.lsda_literal", "LsdaLiteralAssociator"),
}


class UnknownAssociatorError(SlamError, KeyError):
    """No associator of that name, or its module is not available."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown associator"


def associator_class(name: str) -> type[Any]:
    """The class of the associator ``name`` (imports its module)."""
    if name not in ASSOCIATORS:
        raise UnknownAssociatorError(
            f"unknown association method {name!r} (known: {', '.join(ASSOCIATORS)})"
        )
    module_name, class_name = ASSOCIATORS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        raise UnknownAssociatorError(
            f"association method {name!r} is not available: module {module_name} does not exist"
        ) from None
    try:
        return getattr(module, class_name)  # type: ignore[no-any-return]
    except AttributeError:
        raise UnknownAssociatorError(
            f"association method {name!r} is not available: {module_name} has no {class_name}"
        ) from None


def make_associator(name: str, **options: Any) -> Associator:
    """A new associator ``name`` with keyword ``options`` (each has a default)."""
    return associator_class(name)(**options)  # type: ignore[no-any-return]


def available_associators() -> list[str]:
    """The names whose modules import."""
    out = []
    for name in ASSOCIATORS:
        try:
            associator_class(name)
        except UnknownAssociatorError:
            continue
        out.append(name)
    return out


__all__ = [
    "ASSOCIATORS",
    "AssociationResult",
    "Associator",
    "Scan",
    "ScanDiagnostics",
    "UnknownAssociatorError",
    "apply_association",
    "associator_class",
    "available_associators",
    "make_associator",
]
