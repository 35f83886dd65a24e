"""A faster ``__init__`` for frozen slotted dataclasses: the per-message types of the replay.

A frozen dataclass's generated ``__init__`` sets each field through ``object.__setattr__``,
which looks the slot up on the type again for every field: about twice the cost of calling
the slot's member descriptor directly (what ``object.__setattr__`` ends in). For types made
thousands of times a second (wheel samples, odometry events, the logged messages) that is a
measurable share of a replay. :func:`fast_init` replaces the generated ``__init__`` of such a
class with one that calls the descriptors: the same parameters, defaults, default factories
and ``__post_init__`` call, the same instances (the class is otherwise untouched: equality,
hash, repr, immutability). :data:`DATACLASS_INIT` keeps each replaced ``__init__`` (the
reference of the tests).
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

#: class -> the ``__init__`` dataclasses generated for it (replaced by :func:`fast_init`)
DATACLASS_INIT: dict[type, Callable[..., None]] = {}


class _Factory:
    """The default of a parameter whose field has a ``default_factory`` (as dataclasses)."""

    def __repr__(self) -> str:
        return "<factory>"


_FACTORY = _Factory()


def _slot(cls: type, name: str) -> types.MemberDescriptorType:
    """The member descriptor of slot ``name`` (the class's own or a base's)."""
    for klass in cls.__mro__:
        if name in klass.__dict__:
            slot = klass.__dict__[name]
            if isinstance(slot, types.MemberDescriptorType):
                return slot
            break
    raise TypeError(f"fast_init: {cls.__name__}.{name} is not a slot")


def fast_init(cls: type[T]) -> type[T]:
    """Give the frozen slotted dataclass ``cls`` an ``__init__`` that sets its slots through
    their member descriptors (module docstring). Refuses (TypeError) a class it cannot match
    exactly: not a frozen dataclass with ``slots=True``, or with ``InitVar``, ``init=False`` or
    keyword-only fields."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"fast_init: {cls.__name__} is not a frozen dataclass with slots=True")
    initvar = getattr(dataclasses, "_FIELD_INITVAR", None)  # (dataclasses has no public test)
    if any(getattr(f, "_field_type", None) is initvar
           for f in cls.__dataclass_fields__.values()):  # type: ignore[attr-defined]
        raise TypeError(f"fast_init: {cls.__name__} has InitVar fields")
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    if any(not f.init or f.kw_only for f in fields):
        raise TypeError(f"fast_init: {cls.__name__} has init=False or keyword-only fields")
    env: dict[str, Any] = {"_FACTORY": _FACTORY}
    me = "__dataclass_self__" if any(f.name == "self" for f in fields) else "self"  # as theirs
    args, body = [me], []
    for i, f in enumerate(fields):
        env[f"_set{i}"] = _slot(cls, f.name).__set__
        if f.default_factory is not dataclasses.MISSING:
            env[f"_factory{i}"] = f.default_factory
            env[f"_default{i}"] = _FACTORY
            args.append(f"{f.name}=_default{i}")
            body.append(f"_set{i}({me}, _factory{i}() if {f.name} is _FACTORY "
                        f"else {f.name})")
            continue
        if f.default is not dataclasses.MISSING:
            env[f"_default{i}"] = f.default
            args.append(f"{f.name}=_default{i}")
        else:
            args.append(f.name)
        body.append(f"_set{i}({me}, {f.name})")
    if hasattr(cls, "__post_init__"):
        body.append(f"{me}.__post_init__()")
    src = f"def __init__({', '.join(args)}):\n" + "".join(
        f"    {line}\n" for line in body or ["pass"])
    exec(src, env)  # field names and numbered names only: nothing from outside the class
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__  # type: ignore[misc]
    DATACLASS_INIT[cls] = cls.__init__  # type: ignore[misc]
    cls.__init__ = init  # type: ignore[method-assign,misc]
    return cls
