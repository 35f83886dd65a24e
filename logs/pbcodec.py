"""Generic frozen-dataclass <-> protobuf conversion, with descriptors built at runtime.

No ``.proto`` files and no protoc: :func:`build_file` walks the dataclasses' type hints and
builds one ``FileDescriptorProto`` (proto3) with ``google.protobuf.descriptor_pb2``. Field numbers
follow the dataclass field order (1, 2, ...), so new fields must be appended at the end.

Type mapping (the only types a schema dataclass may use):

=======================  ==========================================
Python                   protobuf
=======================  ==========================================
``int``                  ``int64``
``float``                ``double``
``bool``                 ``bool``
``str``                  ``string``
``bytes``                ``bytes``
``X | None``             ``optional X`` (proto3 explicit presence)
``tuple[X, ...]``        ``repeated X`` (X scalar or dataclass)
a dataclass              a message field (the nested type)
=======================  ==========================================
"""

from __future__ import annotations

import dataclasses
import operator
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message

from logs.errors import SchemaError

_FDP = descriptor_pb2.FieldDescriptorProto
_SCALARS: dict[type, int] = {
    int: _FDP.TYPE_INT64,
    float: _FDP.TYPE_DOUBLE,
    bool: _FDP.TYPE_BOOL,
    str: _FDP.TYPE_STRING,
    bytes: _FDP.TYPE_BYTES,
}


@dataclasses.dataclass(frozen=True, slots=True)
class _FieldPlan:
    name: str
    kind: str  # "scalar" | "optional" | "repeated" | "message" | "repeated_message"
    base: type


def _plan(cls: type) -> list[_FieldPlan]:
    hints = typing.get_type_hints(cls)
    plans: list[_FieldPlan] = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        origin = typing.get_origin(tp)
        args = typing.get_args(tp)
        if tp in _SCALARS:
            plans.append(_FieldPlan(f.name, "scalar", tp))
        elif isinstance(tp, type) and dataclasses.is_dataclass(tp):
            plans.append(_FieldPlan(f.name, "message", tp))
        elif origin in (types.UnionType, typing.Union) and len(args) == 2 and type(None) in args:
            (inner,) = (a for a in args if a is not type(None))
            if inner not in _SCALARS:
                raise SchemaError(f"{cls.__name__}.{f.name}: optional only for scalars")
            plans.append(_FieldPlan(f.name, "optional", inner))
        elif origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            inner = args[0]
            if inner in _SCALARS:
                plans.append(_FieldPlan(f.name, "repeated", inner))
            elif isinstance(inner, type) and dataclasses.is_dataclass(inner):
                plans.append(_FieldPlan(f.name, "repeated_message", inner))
            else:
                raise SchemaError(f"{cls.__name__}.{f.name}: unsupported element {inner!r}")
        else:
            raise SchemaError(f"{cls.__name__}.{f.name}: unsupported type {tp!r}")
    return plans


def _message_proto(cls: type, package: str) -> descriptor_pb2.DescriptorProto:
    msg = descriptor_pb2.DescriptorProto(name=cls.__name__)
    for number, plan in enumerate(_plan(cls), start=1):
        field = msg.field.add(name=plan.name, number=number, json_name=_camel(plan.name))
        if plan.kind in ("repeated", "repeated_message"):
            field.label = _FDP.LABEL_REPEATED
        else:
            field.label = _FDP.LABEL_OPTIONAL
        if plan.kind in ("message", "repeated_message"):
            field.type = _FDP.TYPE_MESSAGE
            field.type_name = f".{package}.{plan.base.__name__}"
        else:
            field.type = _SCALARS[plan.base]  # type: ignore[assignment]
        if plan.kind == "optional":
            # proto3 explicit presence: a synthetic oneof named "_<field>" (protobuf's rule)
            field.proto3_optional = True
            field.oneof_index = len(msg.oneof_decl)
            msg.oneof_decl.add(name=f"_{plan.name}")
    return msg


def _camel(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(p[:1].upper() + p[1:] for p in rest)


def _nested_types(classes: Iterable[type]) -> list[type]:
    """All dataclasses reachable from ``classes``, dependencies first, each once."""
    seen: dict[type, None] = {}

    def visit(cls: type) -> None:
        if cls in seen:
            return
        for plan in _plan(cls):
            if plan.kind in ("message", "repeated_message"):
                visit(plan.base)
        seen[cls] = None

    for c in classes:
        visit(c)
    return list(seen)


def _kwargs_function(cls: type, plans: list[_FieldPlan],
                     subs: dict[type, Callable[[Any], dict[str, Any]]]
                     ) -> Callable[[Any], dict[str, Any]]:
    """``obj -> keyword arguments of cls's message class`` (nested messages as dictionaries,
    which protobuf builds in place), written out for ``cls``'s fields once: one dictionary
    display with the fields, then the optionals that are set. Field names are identifiers
    (dataclass fields), the only text put in the code; nested types resolve through ``subs``
    when called (their functions are made first)."""
    env: dict[str, Any] = {"_subs": subs}
    items, lines = [], []
    for i, p in enumerate(plans):
        if p.kind in ("scalar", "repeated"):
            items.append(f"{p.name!r}: obj.{p.name}")
        elif p.kind == "optional":
            lines += [f"v = obj.{p.name}", "if v is not None:", f"    kw[{p.name!r}] = v"]
        else:
            env[f"_base{i}"] = p.base
            lines.append(f"sub = _subs[_base{i}]")
            if p.kind == "message":
                lines.append(f"kw[{p.name!r}] = sub(obj.{p.name})")
            else:
                lines.append(f"kw[{p.name!r}] = [sub(v) for v in obj.{p.name}]")
    body = [f"kw = {{{', '.join(items)}}}", *lines, "return kw"]
    src = "def to_kwargs(obj):\n" + "".join(f"    {line}\n" for line in body)
    exec(src, env)
    fn: Callable[[Any], dict[str, Any]] = env["to_kwargs"]
    fn.__qualname__ = f"{cls.__name__}.to_kwargs"
    return fn


class DataclassCodec:
    """Protobuf schema and converters for a family of frozen dataclasses in one proto package."""

    def __init__(self, classes: Iterable[type], *, package: str, file_name: str) -> None:
        self.package = package
        all_classes = _nested_types(classes)
        proto = descriptor_pb2.FileDescriptorProto(
            name=file_name, package=package, syntax="proto3"
        )
        for cls in all_classes:
            proto.message_type.append(_message_proto(cls, package))
        self.file_proto = proto
        self._pool = descriptor_pool.DescriptorPool()
        self._pool.Add(proto)
        self._classes: dict[type, type[Message]] = {}
        self._by_name: dict[str, type] = {}
        for cls in all_classes:
            full = f"{package}.{cls.__name__}"
            self._classes[cls] = message_factory.GetMessageClass(
                self._pool.FindMessageTypeByName(full)
            )
            self._by_name[full] = cls
        fds = descriptor_pb2.FileDescriptorSet()
        fds.file.append(proto)
        #: the schema data of every type: a serialized FileDescriptorSet (as mcap-protobuf writes)
        self.file_descriptor_set: bytes = fds.SerializeToString()
        self._to_pb: dict[type, Callable[[Any], Message]] = {}
        #: the message-by-message conversion of every type (what the one from keyword
        #: dictionaries must equal, byte for byte: tests; and what reports its errors)
        self._to_pb_general: dict[type, Callable[[Any], Message]] = {}
        #: an instance as the keyword arguments of its message class (nested messages as
        #: dictionaries, which protobuf builds in place: no message made and copied per level)
        self._to_kwargs: dict[type, Callable[[Any], dict[str, Any]]] = {}
        self._from_pb: dict[type, Callable[[Any], Any]] = {}
        #: the field-by-field conversion of every type (what the flat one must equal: tests)
        self._from_pb_general: dict[type, Callable[[Any], Any]] = {}
        for cls in all_classes:
            self._compile(cls)

    # -- names ---------------------------------------------------------------------------
    def schema_name(self, cls: type) -> str:
        if cls not in self._classes:
            raise SchemaError(f"{cls.__name__} is not a {self.package} schema type")
        return f"{self.package}.{cls.__name__}"

    def dataclass_for(self, schema_name: str) -> type | None:
        return self._by_name.get(schema_name)

    def message_class(self, cls: type) -> type[Message]:
        return self._classes[cls]

    # -- conversion ----------------------------------------------------------------------
    def to_protobuf(self, obj: Any) -> Message:
        conv = self._to_pb.get(type(obj))
        if conv is None:
            raise SchemaError(f"{type(obj).__name__} is not a {self.package} schema type")
        return conv(obj)

    def from_protobuf(self, msg: Message, cls: type) -> Any:
        return self._from_pb[cls](msg)

    def encode(self, obj: Any) -> bytes:
        return self.to_protobuf(obj).SerializeToString()

    def decode(self, schema_name: str, data: bytes) -> Any:
        cls = self._by_name.get(schema_name)
        if cls is None:
            raise SchemaError(f"unknown schema {schema_name!r}")
        msg = self._classes[cls]()
        try:
            msg.ParseFromString(data)
            return self._from_pb[cls](msg)
        except SchemaError:
            raise
        except Exception as exc:  # protobuf DecodeError, or __post_init__ validation
            raise SchemaError(f"cannot decode {schema_name}: {exc}") from exc

    def _compile(self, cls: type) -> None:
        plans = _plan(cls)
        pb_cls = self._classes[cls]
        to_sub = self._to_pb
        from_sub = self._from_pb

        # the hot path (CanFrame, SerialChunk, ...): no nesting, no optionals, >= 2 fields so
        # that attrgetter returns a tuple
        flat = len(plans) > 1 and all(p.kind in ("scalar", "repeated") for p in plans)
        names = tuple(p.name for p in plans)
        getter = operator.attrgetter(*names) if flat else None

        def flat_to_pb(obj: Any) -> Message:
            try:
                return pb_cls(**dict(zip(names, getter(obj))))  # type: ignore[misc]
            except (TypeError, ValueError) as exc:
                raise SchemaError(f"{cls.__name__}: {exc}") from exc

        to_kwargs = _kwargs_function(cls, plans, self._to_kwargs)

        def kwargs_to_pb(obj: Any) -> Message:
            try:
                return pb_cls(**to_kwargs(obj))  # type: ignore[misc]
            except (TypeError, ValueError, AttributeError):
                # the field-by-field conversion raises what it always raised
                return (flat_to_pb if flat else to_pb)(obj)

        def to_pb(obj: Any) -> Message:
            kwargs: dict[str, Any] = {}
            for p in plans:
                value = getattr(obj, p.name)
                if p.kind == "scalar":
                    kwargs[p.name] = value
                elif p.kind == "optional":
                    if value is not None:
                        kwargs[p.name] = value
                elif p.kind == "repeated":
                    kwargs[p.name] = value
                elif p.kind == "message":
                    kwargs[p.name] = to_sub[p.base](value)
                else:
                    sub = to_sub[p.base]
                    kwargs[p.name] = [sub(v) for v in value]
            try:
                return pb_cls(**kwargs)
            except (TypeError, ValueError) as exc:
                raise SchemaError(f"{cls.__name__}: {exc}") from exc

        def from_pb(msg: Any) -> Any:
            kwargs: dict[str, Any] = {}
            for p in plans:
                if p.kind == "scalar":
                    kwargs[p.name] = getattr(msg, p.name)
                elif p.kind == "optional":
                    kwargs[p.name] = getattr(msg, p.name) if msg.HasField(p.name) else None
                elif p.kind == "repeated":
                    kwargs[p.name] = tuple(getattr(msg, p.name))
                elif p.kind == "message":
                    kwargs[p.name] = from_sub[p.base](getattr(msg, p.name))
                else:
                    sub = from_sub[p.base]
                    kwargs[p.name] = tuple(sub(v) for v in getattr(msg, p.name))
            return cls(**kwargs)

        # the hot path of reading (CanFrame, SerialChunk, PtzState, ...): every field a scalar
        # taken as it is and passed in field order, one attrgetter for all of them
        scalars = len(plans) > 1 and all(p.kind == "scalar" for p in plans) and all(
            f.init and not f.kw_only for f in dataclasses.fields(cls))

        take = operator.attrgetter(*names) if scalars else None

        def flat_from_pb(msg: Any) -> Any:
            assert take is not None
            return cls(*take(msg))

        self._to_kwargs[cls] = to_kwargs
        self._to_pb[cls] = kwargs_to_pb
        self._to_pb_general[cls] = flat_to_pb if flat else to_pb
        self._from_pb[cls] = flat_from_pb if scalars else from_pb
        self._from_pb_general[cls] = from_pb
