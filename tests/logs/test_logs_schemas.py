"""Schemas: every project type round-trips through protobuf and through an MCAP file; the
descriptors are what Foxglove expects; the topic table is consistent."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.schema import build_file_descriptor_set

from logs import TOPICS, Recorder, read_messages
from logs import schemas as s
from logs.errors import SchemaError

I64 = st.integers(min_value=-(2**63), max_value=2**63 - 1)
U63 = st.integers(min_value=0, max_value=2**63 - 1)
F = st.floats(allow_nan=False)
TXT = st.text(max_size=20)


def _cov(n: int) -> st.SearchStrategy[tuple[float, ...]]:
    return st.tuples(*([F] * n))


STRATEGIES: dict[type, st.SearchStrategy[object]] = {
    s.CanFrame: st.builds(
        s.CanFrame,
        arbitration_id=st.integers(0, 0x1FFFFFFF),
        data=st.binary(max_size=64),
        is_extended_id=st.booleans(),
        is_remote_frame=st.booleans(),
        is_error_frame=st.booleans(),
        is_fd=st.booleans(),
        bitrate_switch=st.booleans(),
        error_state_indicator=st.booleans(),
        dlc=st.integers(0, 64),
        channel=TXT,
        direction=st.sampled_from(["rx", "tx"]),
        stamp_ns=U63,
    ),
    s.SerialChunk: st.builds(s.SerialChunk, data=st.binary(max_size=300),
                             direction=st.sampled_from(["rx", "tx"]), port=TXT),
    s.WheelOdometry: st.builds(
        s.WheelOdometry, stamp_ns=U63, left_ticks=I64, right_ticks=I64, left_speed_mps=F,
        right_speed_mps=F, v_mps=F, omega_radps=F, dx_m=F, dy_m=F, dtheta_rad=F,
        covariance=_cov(9), status_flags=I64, frame_counter=I64, error_count=I64,
    ),
    s.UltrasoundRange: st.builds(s.UltrasoundRange, stamp_ns=U63, range_m=F, status=I64),
    s.PtzState: st.builds(s.PtzState, stamp_ns=U63, pan_rad=F, tilt_rad=F, zoom=F),
    s.LandmarkObservations: st.builds(
        s.LandmarkObservations,
        stamp_ns=U63,
        observations=st.lists(
            st.builds(s.LandmarkObservation, range_m=F, bearing_rad=F, covariance=_cov(4),
                      label=st.none() | TXT, true_id=st.none() | I64),
            max_size=4,
        ).map(tuple),
    ),
    s.SlamAssociations: st.builds(
        s.SlamAssociations,
        stamp_ns=U63,
        method=st.sampled_from(["known", "nn", "jcbb", "lsda", "lsda-literal"]),
        pairs=st.lists(st.builds(s.AssociationPair, observation_index=I64, landmark_id=I64),
                       max_size=5).map(tuple),
        new=st.lists(I64, max_size=5).map(tuple),
        discarded=st.lists(I64, max_size=5).map(tuple),
        time_s=F,
        joint_nis=st.none() | F,
        fallback=TXT,
    ),
    s.PoseCovariance: st.builds(s.PoseCovariance, stamp_ns=U63, frame_id=TXT,
                                covariance=_cov(9)),
    s.SlamNis: st.builds(
        s.SlamNis, stamp_ns=U63, nis=st.none() | F, dof=I64, lower=st.none() | F,
        upper=st.none() | F, pair_nis=st.lists(F, max_size=5).map(tuple),
        pair_landmark_ids=st.lists(I64, max_size=5).map(tuple), window_s=F,
        window_nis_per_dof=st.none() | F, window_lower=st.none() | F,
        window_upper=st.none() | F, gated=st.booleans(), jacobians=TXT,
    ),
}


SAMPLES: dict[type, object] = {
    s.CanFrame: s.CanFrame(0x1D0, bytes(range(8)), is_extended_id=False, dlc=8, channel="can0",
                           direction="rx", stamp_ns=1_700_000_000_000_123_000),
    s.SerialChunk: s.SerialChunk(b"\xff\x01\x00\x4b\x20\x00\x6c", "tx", "/dev/ttyUSB0"),
    s.WheelOdometry: s.WheelOdometry(5, 120, -118, 0.31, -0.30, 0.005, -2.03, 0.0001, 0.0,
                                     -0.0203, (1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-4), 0x3, 7, 1),
    s.UltrasoundRange: s.UltrasoundRange(6, 1.234, 0),
    s.PtzState: s.PtzState(7, 0.5, -0.25, 3.0),
    s.LandmarkObservations: s.LandmarkObservations(
        8, (s.LandmarkObservation(2.5, -0.3, (0.01, 0, 0, 0.001), "post", 11),
            s.LandmarkObservation(4.0, 0.7))),
    s.SlamAssociations: s.SlamAssociations(9, "lsda", (s.AssociationPair(0, 3),), (1,), (2,),
                                           0.0021, 1.75, ""),
    s.PoseCovariance: s.PoseCovariance(10, "map", (0.1, 0, 0, 0, 0.1, 0, 0, 0, 0.01)),
    s.SlamNis: s.SlamNis(11, 5.2, 4, 0.4844, 11.1433, (2.1, 3.1), (3, 7), 10.0, 0.97, 0.92,
                         1.08, True, "fej"),
}


def test_every_schema_type_has_a_strategy_and_sample() -> None:
    assert set(STRATEGIES) == set(s.SCHEMA_TYPES) == set(SAMPLES)


@pytest.mark.parametrize("cls", s.SCHEMA_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_protobuf_round_trip(cls: type, data: st.DataObject) -> None:
    obj = data.draw(STRATEGIES[cls])
    name = s.schema_name(cls)
    assert name == f"hil.{cls.__name__}"
    assert s.decode(name, s.encode(obj)) == obj


@pytest.mark.parametrize("cls", s.SCHEMA_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_decode_fast_path_equals_the_field_by_field_one(cls: type, data: st.DataObject) -> None:
    """The all-scalar types decode with one attrgetter in field order; the result is the
    field-by-field conversion's, field for field and type for type."""
    obj = data.draw(STRATEGIES[cls])
    msg = s.CODEC.message_class(cls).FromString(s.encode(obj))
    fast = s.CODEC.from_protobuf(msg, cls)
    general = s.CODEC._from_pb_general[cls](msg)
    assert fast == general == obj
    assert [type(getattr(fast, f.name)) for f in dataclasses.fields(cls)] == \
        [type(getattr(general, f.name)) for f in dataclasses.fields(cls)]


@pytest.mark.parametrize("cls", s.SCHEMA_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_encode_from_keywords_equals_the_message_by_message_one(cls: type,
                                                                data: st.DataObject) -> None:
    """Encoding through the keyword dictionaries (nested messages built in place) gives the
    bytes of the conversion message by message."""
    obj = data.draw(STRATEGIES[cls])
    assert s.encode(obj) == s.CODEC._to_pb_general[cls](obj).SerializeToString()
    assert s.CODEC._to_pb[cls].__name__ == "kwargs_to_pb"


@pytest.mark.parametrize("bad", [
    s.PtzState(2**70),
    s.PtzState(1, "left"),  # type: ignore[arg-type]
    s.LandmarkObservations(2**70),
    s.LandmarkObservations(1, (s.LandmarkObservation(1.0, 2.0, true_id=2**70),)),
    s.SlamAssociations(1, pairs=(s.AssociationPair(2**64, 1),)),
    s.SlamNis(1, nis="high"),  # type: ignore[arg-type]
], ids=lambda m: type(m).__name__)
def test_encode_errors_are_the_message_by_message_ones(bad: object) -> None:
    """A value protobuf refuses: the same SchemaError (type, which message, why) either way."""
    with pytest.raises(SchemaError) as fast:
        s.encode(bad)
    with pytest.raises(SchemaError) as general:
        s.CODEC._to_pb_general[type(bad)](bad)
    assert str(fast.value) == str(general.value) != ""


def test_decode_fast_path_is_taken_for_the_flat_types() -> None:
    assert s.CODEC._from_pb[s.CanFrame].__name__ == "flat_from_pb"
    assert s.CODEC._from_pb[s.SerialChunk].__name__ == "flat_from_pb"
    assert s.CODEC._from_pb[s.WheelOdometry].__name__ == "from_pb"  # a repeated field


def test_optional_fields_keep_presence() -> None:
    obs = s.LandmarkObservation(1.0, 0.0, label="", true_id=0)
    back = s.decode("hil.LandmarkObservations",
                    s.encode(s.LandmarkObservations(1, (obs,)))).observations[0]
    assert back.label == "" and back.true_id == 0
    none = s.LandmarkObservation(1.0, 0.0)
    back = s.decode("hil.LandmarkObservations",
                    s.encode(s.LandmarkObservations(1, (none,)))).observations[0]
    assert back.label is None and back.true_id is None


def test_descriptor_fields_follow_dataclass_order() -> None:
    fds = descriptor_pb2.FileDescriptorSet.FromString(s.CODEC.file_descriptor_set)
    (f,) = fds.file
    assert f.package == "hil" and f.syntax == "proto3"
    msgs = {m.name: m for m in f.message_type}
    can = msgs["CanFrame"]
    assert [(x.name, x.number) for x in can.field] == [
        (fl.name, i + 1) for i, fl in enumerate(dataclasses.fields(s.CanFrame))
    ]
    odo = {x.name: x for x in msgs["WheelOdometry"].field}
    assert odo["covariance"].label == descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED
    assert odo["v_mps"].type == descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE
    lm = {x.name: x for x in msgs["LandmarkObservation"].field}
    assert lm["label"].proto3_optional and lm["true_id"].proto3_optional


@pytest.mark.parametrize(
    ("make", "error"),
    [
        (lambda: s.CanFrame(0x2000_0000), "29 bits"),
        (lambda: s.CanFrame(1, dlc=65), "0..64"),
        (lambda: s.CanFrame(1, direction="up"), "direction"),
        (lambda: s.WheelOdometry(0, covariance=(1.0,)), "9 values"),
        (lambda: s.LandmarkObservation(1.0, 0.0, covariance=(1.0, 2.0, 3.0)), "4 values"),
    ],
)
def test_invalid_values_raise_schema_error(make: object, error: str) -> None:
    with pytest.raises(SchemaError, match=error):
        make()  # type: ignore[operator]


def test_decode_of_garbage_is_schema_error() -> None:
    with pytest.raises(SchemaError):
        s.decode("hil.CanFrame", b"\xff\xff\xff")
    with pytest.raises(SchemaError):
        s.decode("hil.Nope", b"")


def test_topic_table_names_existing_schemas() -> None:
    foxglove = {"foxglove.CompressedImage", "foxglove.CameraCalibration", "foxglove.PoseInFrame",
                "foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log"}
    ours = {s.schema_name(c) for c in s.SCHEMA_TYPES}
    for topic, spec in TOPICS.items():
        assert spec.topic == topic and topic.startswith("/")
        assert spec.schema_name in foxglove | ours, topic
    assert {"/can/rx", "/can/tx", "/ptz/serial/rx", "/ptz/serial/tx", "/ultrasound/serial/rx",
            "/camera/image", "/camera/calibration", "/odometry/wheels", "/ptz/state",
            "/ultrasound/range", "/perception/landmarks", "/slam/pose", "/slam/map",
            "/slam/associations", "/tf", "/diagnostics", "/groundtruth/pose",
            "/groundtruth/landmarks"} <= set(TOPICS)


def _foxglove_samples() -> list[tuple[str, object]]:
    img = CompressedImage(format="jpeg", data=b"\xff\xd8\xff\xd9", frame_id="camera")
    img.timestamp.FromNanoseconds(1_700_000_000_000_000_001)
    cal = CameraCalibration(width=640, height=480, distortion_model="plumb_bob",
                            K=[628.158, 0, 324.099, 0, 628.156, 260.908, 0, 0, 1])
    pose = PoseInFrame(frame_id="map")
    pose.pose.position.x = 1.25
    pose.pose.orientation.w = 1.0
    tf = FrameTransforms()
    t = tf.transforms.add(parent_frame_id="map", child_frame_id="odom")
    t.rotation.w = 1.0
    scene = SceneUpdate()
    ent = scene.entities.add(id="lm7", frame_id="map")
    ent.spheres.add().size.x = 0.3
    log = Log(level=Log.WARNING, message="ultrasound: 3 checksum errors", name="drivers")
    return [("/camera/image", img), ("/camera/calibration", cal), ("/slam/pose", pose),
            ("/tf", tf), ("/slam/map", scene), ("/diagnostics", log)]


def test_every_schema_through_a_file_and_foxglove_check(tmp_path: Path) -> None:
    """Every project type and every Foxglove type used: written, read back equal; channels are
    protobuf/protobuf, profile "", foxglove schemas byte-equal to mcap-protobuf's."""
    path = tmp_path / "all.mcap"
    rows: list[tuple[str, object]] = _foxglove_samples()
    spec_topic = {spec.schema_name: spec.topic for spec in TOPICS.values()}
    for cls in s.SCHEMA_TYPES:
        rows.append((spec_topic[s.schema_name(cls)], SAMPLES[cls]))
    with Recorder(path) as rec:
        for i, (topic, msg) in enumerate(rows):
            rec.write(topic, msg, log_time_ns=1_000 + i)
    back = list(read_messages(path))
    assert [(r.topic, r.decode()) for r in back] == rows
    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == ""
        summary = reader.get_summary()
        assert summary is not None
        for ch in summary.channels.values():
            assert ch.message_encoding == "protobuf"
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "protobuf"
            assert schema.name == TOPICS[ch.topic].schema_name
        fox = {sc.name: sc.data for sc in summary.schemas.values()
               if sc.name.startswith("foxglove.")}
    for _topic, msg in _foxglove_samples():
        name = msg.DESCRIPTOR.full_name  # type: ignore[attr-defined]
        assert fox[name] == build_file_descriptor_set(type(msg)).SerializeToString()
