"""hil_base.frozen.fast_init: the same instances, signature and errors as dataclasses' own
``__init__`` (kept in DATACLASS_INIT), for every class of the project that uses it."""

from __future__ import annotations

import importlib
import inspect
import math
from dataclasses import InitVar, dataclass, field, fields
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil_base.frozen import DATACLASS_INIT, fast_init

#: the modules whose classes use fast_init (imported: their classes register)
MODULES = ("drivers.encoders.codec", "drivers.encoders.odometry", "drivers.framing",
           "drivers.ptz.driver", "drivers.ptz.history", "drivers.ptz.session",
           "drivers.ptz.visca", "hil.pipeline.stages", "hil_mocks._source", "logs.schemas")
for _name in MODULES:
    importlib.import_module(_name)

CLASSES = sorted(DATACLASS_INIT, key=lambda c: f"{c.__module__}.{c.__qualname__}")

values = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**40), 2**40), st.floats(allow_nan=False),
    st.text(max_size=4), st.binary(max_size=70),
    st.lists(st.floats(-10, 10), min_size=0, max_size=10).map(tuple),
    st.sampled_from(["rx", "tx", "ticks", "speed"]),
)


def _outcome(make: Any) -> tuple[str, Any]:
    try:
        obj = make()
    except Exception as exc:  # the checks of __post_init__ (or a type error in them)
        return "raised", (type(exc), str(exc))
    return "made", tuple(getattr(obj, f.name) for f in fields(obj))


def test_the_project_uses_it_on_the_hot_types() -> None:
    names = {c.__name__ for c in CLASSES}
    assert {"CanFrame", "SerialChunk", "WheelOdometry", "PtzState", "WheelSample",
            "OdometryEvent", "TimedFrame", "Decoded", "PtzSample"} <= names


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_signature_is_the_dataclass_one(cls: type) -> None:
    fast = inspect.signature(cls.__init__)
    ref = inspect.signature(DATACLASS_INIT[cls])
    assert [(p.name, p.kind, repr(p.default)) for p in fast.parameters.values()] == [
        (p.name, p.kind, repr(p.default)) for p in ref.parameters.values()]


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_instances_and_errors_equal_the_dataclass_init(data: st.DataObject) -> None:
    cls = data.draw(st.sampled_from(CLASSES))
    fs = fields(cls)
    required = sum(1 for p in inspect.signature(DATACLASS_INIT[cls]).parameters.values()
                   if p.default is inspect.Parameter.empty) - 1  # self
    n = data.draw(st.integers(required, len(fs)))
    args = data.draw(st.lists(values, min_size=n, max_size=n))
    by_name = data.draw(st.booleans())
    kwargs = {f.name: a for f, a in zip(fs, args)} if by_name else {}
    pos = [] if by_name else args

    def reference() -> Any:
        obj = object.__new__(cls)
        DATACLASS_INIT[cls](obj, *pos, **kwargs)
        return obj

    fast, ref = _outcome(lambda: cls(*pos, **kwargs)), _outcome(reference)
    assert fast == ref or (fast[0] == ref[0] == "made" and all(
        a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))
        for a, b in zip(fast[1], ref[1])))


_FACTORY_CALLS: list[int] = []


def _factory() -> tuple[int, ...]:
    _FACTORY_CALLS.append(1)
    return (1, 2)


@dataclass(frozen=True, slots=True)
class _Base:
    x: int
    y: tuple[int, ...] = field(default_factory=_factory)


@fast_init
@dataclass(frozen=True, slots=True)
class _Derived(_Base):
    z: str = "z"

    def __post_init__(self) -> None:
        if self.x < 0:
            raise ValueError(f"x {self.x} < 0")


def test_inherited_fields_factories_and_post_init() -> None:
    _FACTORY_CALLS.clear()
    a = _Derived(1)
    assert (a.x, a.y, a.z) == (1, (1, 2), "z") and a == _Derived(1)
    assert len(_FACTORY_CALLS) == 2  # once per instance that leaves y out
    assert _Derived(1, (3,)).y == (3,) and len(_FACTORY_CALLS) == 2
    assert _Derived(x=3, z="q") == _Derived(3, (1, 2), "q")
    with pytest.raises(ValueError, match="x -1 < 0"):
        _Derived(-1)
    with pytest.raises(TypeError):
        _Derived()  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        _Derived(1, 2, 3, 4)  # type: ignore[call-arg]
    with pytest.raises(AttributeError):
        a.x = 5  # type: ignore[misc]
    assert repr(a) == "_Derived(x=1, y=(1, 2), z='z')" and hash(a) == hash(_Derived(1))


def test_refuses_what_it_cannot_match() -> None:
    @dataclass(slots=True)
    class NotFrozen:
        x: int

    @dataclass(frozen=True)
    class NoSlots:
        x: int

    @dataclass(frozen=True, slots=True)
    class WithInitVar:
        x: int
        scale: InitVar[int] = 1

    @dataclass(frozen=True, slots=True)
    class KwOnly:
        x: int = field(kw_only=True)

    @dataclass(frozen=True, slots=True)
    class NoInit:
        x: int = field(init=False, default=0)

    for cls in (NotFrozen, NoSlots, WithInitVar, KwOnly, NoInit, int):
        with pytest.raises(TypeError, match="fast_init"):
            fast_init(cls)
