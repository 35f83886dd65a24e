"""Frozen dataclass instances made without their checks (the ``prechecked`` constructors)."""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")


def unchecked(cls: type[T], **values: Any) -> T:
    """An instance of the frozen dataclass ``cls`` holding ``values`` (every field, given by the
    caller), without ``__init__`` or ``__post_init__``: only for values that have just passed
    the same checks."""
    obj = object.__new__(cls)
    for name, value in values.items():
        object.__setattr__(obj, name, value)
    return obj
