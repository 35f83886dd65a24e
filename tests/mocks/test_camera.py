"""Camera frames: the OpenCV source on a video file written here with cv2.VideoWriter (stale
frames), the reconnecting driver, the log replay (round trip, timing, determinism, decode
failures), ``[camera]`` in ``hil record`` and ``hil camera grab``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from drivers.camera import CameraConfig, CameraDriver, CameraInfo, Frame, FrameSource
from drivers.camera.opencv import VideoCaptureSource, parse_source
from drivers.camera.pattern import PatternSource, parse_pattern
from drivers.camera.source import FrameDecodeError, FrameSourceError
from drivers.errors import ConfigError
from hil.cli import main
from hil.config import ConfigFileError
from hil.devices.camera import CameraPublisher
from hil.runtime import RecordPlan, RecordSession
from hil_base.clock import ManualClock
from hil_mocks.camera_replay import McapFrameSource
from hil_mocks.timebase import ManualTimebase
from logs import Recorder, read_messages

MS = 1_000_000
START_NS = 1_700_000_000_000_000_000


def _video(path: Path, colours: list[int], fps: float = 25.0) -> Path:
    """An MJPG .avi whose frame i is a flat grey of ``colours[i]`` with its number drawn."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (160, 120))
    assert writer.isOpened()
    for c in colours:
        image = np.full((120, 160, 3), c, dtype=np.uint8)
        cv2.rectangle(image, (10, 10), (10 + c % 140, 60), (255 - c, 0, c), -1)
        writer.write(image)
    writer.release()
    return path


# -------------------------------------------------------------------- OpenCV source
def test_source_strings() -> None:
    assert parse_source("0") == ("device", 0)
    assert parse_source("/dev/video2") == ("device", "/dev/video2")
    assert parse_source("rtsp://cam.local/live") == ("url", "rtsp://cam.local/live")
    with pytest.raises(ConfigError, match="no such video file"):
        parse_source("missing.mp4")
    with pytest.raises(ConfigError, match="empty"):
        parse_source(" ")
    assert parse_pattern("pattern:320x240@15") == (320, 240, 15.0)
    assert parse_pattern("pattern:64x48") == (64, 48, 30.0)
    with pytest.raises(ConfigError, match="WIDTHxHEIGHT"):
        parse_pattern("pattern:big")


def test_video_file_frames_are_stamped_and_repeats_are_stale(tmp_path: Path) -> None:
    colours = [20, 40, 40, 40, 60, 80, 80, 100]  # 3 repeats of the frame before
    path = _video(tmp_path / "clip.avi", colours)
    clock = ManualClock(START_NS)
    frames: list[Frame] = []
    with VideoCaptureSource(str(path), clock) as source:
        assert source.kind == "file" and source.fps == pytest.approx(25.0)
        assert source.size == (160, 120)
        while True:
            clock.advance(10 * MS)
            frame = source.read(1.0)
            if frame is None:
                break
            frames.append(frame)
        assert source.ended
        assert (source.counters.frames, source.counters.stale) == (5, 3)
    got = [int(np.median(f.image[100:, :, 0])) for f in frames]
    assert got == pytest.approx([20, 40, 60, 80, 100], abs=2)  # the distinct frames, in order
    # stamped on arrival with the injected clock; the file's own position ticks at 1/25 s
    # (a stale frame is skipped inside the same read: the next one has that read's stamp)
    assert [f.host_ns for f in frames] == [START_NS + k * 10 * MS for k in range(1, 6)]
    positions = [f.device_ns for f in frames]
    assert positions[0] is None and positions[1] == 40 * MS  # frame 0 has position 0


def test_video_file_read_in_real_time_at_its_frame_rate(tmp_path: Path) -> None:
    path = _video(tmp_path / "clip.avi", [10 * i for i in range(10)], fps=50.0)
    now = [0.0]
    source = VideoCaptureSource(str(path), ManualClock(START_NS), rate=1.0,
                                sleep=lambda s: now.__setitem__(0, now[0] + s),
                                monotonic=lambda: now[0])
    times = []
    while (frame := source.read(1.0)) is not None:
        times.append(now[0])
        assert frame.width == 160
    source.close()
    assert len(times) == 10
    assert np.diff(times) == pytest.approx([0.02] * 9)  # frame n at n / 50 s


def test_missing_device_is_one_line() -> None:
    with pytest.raises(FrameSourceError, match="cannot open camera 9"):
        VideoCaptureSource("9", ManualClock(0))


# -------------------------------------------------------------------------- driver
class FlakySource(FrameSource):
    """Frames from a pattern; the device 'unplugs' (raises) after ``fail_after`` frames."""

    opened = 0

    def __init__(self, clock: ManualClock, fail_after: int | None, silent: bool = False) -> None:
        super().__init__()
        FlakySource.opened += 1
        self.clock = clock
        self.pattern = PatternSource(clock, width=32, height=24, fps=0)
        self.fail_after = fail_after
        self.silent = silent
        self.n = 0
        self.calibration = CameraInfo.pinhole(32, 24, 30.0, 30.0, 16.0, 12.0)

    def _read_frame(self, timeout_s: float | None) -> Frame | None:
        if self.fail_after is not None and self.n >= self.fail_after:
            if self.silent:
                return None
            raise FrameSourceError("device gone")
        self.n += 1
        return self.pattern._read_frame(timeout_s)


def test_driver_reopens_a_lost_source_with_back_off() -> None:
    clock = ManualClock(START_NS)
    plan = [3, None]  # the first source fails after 3 frames, the second keeps going
    made: list[FlakySource] = []

    def factory() -> FrameSource:
        made.append(FlakySource(clock, plan[min(len(made), 1)]))
        return made[-1]

    frames: list[Frame] = []
    calibrations: list[tuple[CameraInfo, int]] = []
    driver = CameraDriver(None, clock, CameraConfig(reopen_initial_s=0.1),
                          source_factory=factory, on_event=frames.append,
                          on_calibration=lambda i, t: calibrations.append((i, t)))
    with driver:
        for _ in range(4):
            driver.poll(0.0)
            clock.advance(10 * MS)
        h = driver.health()
        assert (h.frames, h.read_errors, h.source_open) == (3, 1, False)
        clock.advance(50 * MS)
        driver.poll(0.0)  # 60 ms after the failure: still backing off
        assert len(made) == 1
        clock.advance(40 * MS)  # 100 ms after: reopened
        driver.poll(0.0)
        driver.poll(0.0)
        h = driver.health()
    assert len(made) == 2 and (h.reopen_count, h.frames) == (1, 5)
    assert len(calibrations) == 1  # the same intrinsics after the reopen: published once
    assert h.fault_count() == 1


def test_driver_reopens_a_silent_source_and_stops_at_the_end_of_a_file(tmp_path: Path) -> None:
    clock = ManualClock(START_NS)
    sources = [FlakySource(clock, 2, silent=True), FlakySource(clock, None)]
    driver = CameraDriver(None, clock, CameraConfig(max_silence_s=0.5, reopen_initial_s=0.1),
                          source_factory=lambda: sources.pop(0))
    with driver:
        for _ in range(100):
            driver.poll(0.0)
            clock.advance(10 * MS)
        h = driver.health()
    # 2 frames at 0 and 10 ms; silent over 0.5 s at 520 ms; reopened at 620; frames to 990
    assert (h.silences, h.reopen_count, h.frames) == (1, 1, 2 + 38)
    path = _video(tmp_path / "short.avi", [30, 60, 90])
    ended = CameraDriver(VideoCaptureSource(str(path), clock), clock)
    with ended:
        got = [f for _ in range(10) for f in ended.poll(0.1)]
        assert len(got) == 3 and ended.health().ended and not ended.health().source_open


# -------------------------------------------------------------------------- replay
def _grab(path: Path, n: int, clock: ManualClock, *, step_ms: int = 33) -> list[Any]:
    """Frames of a paced-off pattern through the camera driver into a log, the way
    ``hil record`` and ``hil camera grab`` write them; returns the published images."""
    published: list[Any] = []
    with Recorder(path, overwrite=True) as recorder:
        def publish(topic: str, message: Any, *, log_time_ns: int,
                    publish_time_ns: int | None = None) -> bool:
            recorder.write(topic, message, log_time_ns=log_time_ns)
            if topic == "/camera/image":
                published.append(message)
            return True

        sink = CameraPublisher(publish, quality=85)
        source = PatternSource(clock, width=640, height=480, fps=0, frames=n)
        source.calibration = CameraInfo.pinhole(640, 480, 520.0, 521.0, 319.5, 239.5,
                                                (0.1, -0.2, 0.001, 0.002, 0.05))
        with CameraDriver(source, clock, on_event=sink.frame,
                          on_calibration=sink.calibration) as driver:
            while not driver.health().ended:
                driver.poll(0.0)
                clock.advance(step_ms * MS)
    return published


def _replay(path: Path, **kw: Any) -> tuple[list[Frame], McapFrameSource]:
    source = McapFrameSource(path, **kw)
    frames = []
    while (frame := source.read(5.0)) is not None:
        frames.append(frame)
    return frames, source


def test_camera_replay_round_trip_gives_identical_frames_and_stamps(tmp_path: Path) -> None:
    log = tmp_path / "cam.mcap"
    published = _grab(log, 12, ManualClock(START_NS))
    assert len(published) == 12
    frames, source = _replay(log)
    assert source.ended and source.counters.frames == 12 and source.counters.decode_failures == 0
    assert [f.data for f in frames] == [m.data for m in published]  # the same JPEG bytes
    assert [f.host_ns for f in frames] == [START_NS + i * 33 * MS for i in range(12)]
    assert [f.device_ns for f in frames] == [m.timestamp.ToNanoseconds() for m in published]
    for f, m in zip(frames, published):
        expected = cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert f.image.shape == (480, 640, 3) and np.array_equal(f.image, expected)
    assert source.calibration == CameraInfo.pinhole(640, 480, 520.0, 521.0, 319.5, 239.5,
                                                    (0.1, -0.2, 0.001, 0.002, 0.05))
    # and the JPEG is the pattern within JPEG's error
    original = PatternSource(ManualClock(0), width=640, height=480, fps=0).render(0)
    diff = np.abs(frames[0].image.astype(int) - original.astype(int))
    assert diff.mean() < 4.0


def test_camera_replay_is_deterministic_and_keeps_the_recorded_timing(tmp_path: Path) -> None:
    log = tmp_path / "cam.mcap"
    _grab(log, 8, ManualClock(START_NS), step_ms=40)
    runs = []
    for _ in range(2):
        tb = ManualTimebase(0)
        source = McapFrameSource(log, timebase=tb, rate=1.0)
        got = []
        while (frame := source.read(1.0)) is not None:
            got.append((tb.now_ns(), frame.host_ns, frame.data))
        runs.append(got)
    assert runs[0] == runs[1]
    released = [t for t, _, _ in runs[0]]
    assert np.diff(released).tolist() == [40 * MS] * 7  # the recorded spacing, on the time base
    tb = ManualTimebase(0)
    fast = McapFrameSource(log, timebase=tb, rate=4.0)
    while fast.read(1.0) is not None:
        pass
    assert tb.now_ns() == 7 * 10 * MS  # four times as fast


def test_camera_replay_counts_what_does_not_decode(tmp_path: Path) -> None:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from mcap.writer import Writer
    from mcap_protobuf.schema import build_file_descriptor_set

    log = tmp_path / "bad.mcap"
    good = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))[1].tobytes()
    with log.open("wb") as f:  # with the official writer: one message that is no protobuf
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema(
            "foxglove.CompressedImage", "protobuf",
            build_file_descriptor_set(CompressedImage).SerializeToString())
        channel = writer.register_channel("/cam", "protobuf", schema)
        messages = [CompressedImage(data=d, format="jpeg", frame_id="c").SerializeToString()
                    for d in (good, b"not a jpeg", good[:-60] + bytes(60))]
        for i, data in enumerate([*messages, b"\xff\xff\xff"]):
            writer.add_message(channel, START_NS + i * MS, data, START_NS + i * MS)
        writer.finish()
    frames, source = _replay(log, topic="/cam", stale_check="none")
    assert len(frames) == 3 and source.counters.decode_failures == 1  # the broken message
    assert frames[0].image.shape == (8, 8, 3)
    with pytest.raises(FrameDecodeError):
        _ = frames[1].image
    with pytest.raises(FrameDecodeError):
        _ = frames[1].image  # counted once
    assert source.counters.decode_failures == 2


# ------------------------------------------------------------ hil record, hil camera
def test_hil_record_logs_camera_frames_and_calibration(tmp_path: Path) -> None:
    cfg = {"camera": {"source": "pattern:320x240@20", "quality": 80,
                      "calibration": {"fx": 300.0, "fy": 300.0, "cx": 160, "cy": 120,
                                      "d": [0.01, 0.0, 0.0, 0.0, 0.0]}}}
    out = tmp_path / "cam.mcap"
    with RecordSession(RecordPlan.from_config(cfg), out) as session:
        import time

        time.sleep(1.2)
    health = session.devices["camera"].health()
    records = list(read_messages([out], topics=["/camera/image", "/camera/calibration"]))
    images = [r for r in records if r.topic == "/camera/image"]
    cals = [r.decode() for r in records if r.topic == "/camera/calibration"]
    assert len(images) == health.frames >= 15 and len(cals) == 1
    assert records[0].topic == "/camera/calibration"  # before the first frame
    assert list(cals[0].K) == [300.0, 0.0, 160.0, 0.0, 300.0, 120.0, 0.0, 0.0, 1.0]
    assert (cals[0].width, cals[0].height) == (320, 240)
    first = images[0].decode()
    assert first.format == "jpeg" and first.timestamp.ToNanoseconds() == images[0].log_time_ns
    assert cv2.imdecode(np.frombuffer(first.data, np.uint8), 1).shape == (240, 320, 3)


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ({"source": "pattern:64x48", "faults": {"drop_rate": 0.1}}, "is for the simulated"),
        ({}, "needs source"),
        ({"source": "pattern:x"}, "WIDTHxHEIGHT"),
        ({"source": "replay:/no/such.mcap"}, "no such MCAP file"),
        ({"source": "pattern:64x48", "quality": 0}, "quality must be"),
        ({"source": "pattern:64x48", "rate": -1}, "rate must be"),
        ({"source": "pattern:64x48", "calibration": {"fx": 0, "fy": 1, "cx": 1, "cy": 1}},
         "fx must be"),
        ({"source": "pattern:64x48", "calibration": {"fx": 1, "fy": 1, "cx": 1, "cy": 1,
                                                     "d": [math.nan]}}, "d must be"),
        ({"source": "pattern:64x48", "calibration": {"fov": 1}}, "unknown keys"),
    ],
)
def test_camera_table_errors(table: dict[str, Any], needle: str) -> None:
    with pytest.raises((ConfigFileError, ConfigError), match=needle.replace("[", r"\[")):
        RecordPlan.from_config({"camera": table} if table else {"camera": {"enabled": True}})


def test_hil_camera_grab_from_a_video_file_and_errors(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    clip = _video(tmp_path / "clip.avi", [10, 30, 30, 50, 70])
    out = tmp_path / "grab.mcap"
    assert main(["camera", "grab", "--source", str(clip), "-o", str(out)]) == 0
    line = capsys.readouterr().out
    assert "(4 frames, 0 calibrations; 1 stale skipped" in line
    assert sum(1 for _ in read_messages([out], topics=["/camera/image"])) == 4
    bad: list[tuple[list[str], str]] = [
        (["--source", str(clip), "-o", str(out)], "exists (use --force"),
        (["--source", str(clip), "-o", str(tmp_path / "x.txt")], "must be a .mcap file"),
        (["--source", "sim:render", "-o", str(tmp_path / "y.mcap")],
         "simulated camera of a simulated robot"),
        (["--source", "pattern:64x48", "--frames", "0", "-o", str(tmp_path / "y.mcap")],
         "--frames must be >= 1"),
        (["--source", "pattern:64x48", "--calibration", "1,2", "-o", str(tmp_path / "y.mcap")],
         "at least FX,FY,CX,CY"),
        (["--source", "replay:" + str(out), "-o", str(out), "--force"], "cannot be the log"),
        (["--source", "8", "-o", str(tmp_path / "y.mcap")], "cannot open camera 8"),
    ]
    for argv, needle in bad:
        assert main(["camera", "grab", *argv]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1, err
    assert not (tmp_path / "y.mcap").exists()
    assert main(["camera", "grab", "--source", "pattern:64x48@0", "--frames", "5", "-o",
                 str(out), "--force"]) == 0
    assert sum(1 for _ in read_messages([out], topics=["/camera/image"])) == 5


def test_hil_camera_grab_never_writes_over_its_input_or_an_old_output(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A hard link to the replayed log as the output, with --force: refused, the log intact
    (it was truncated, then the replay died of SIGBUS). A grab that gets no frame leaves the
    old output as it was; the log is written to OUT.part until the grab ends."""
    src = tmp_path / "src.mcap"
    assert main(["camera", "grab", "--source", "pattern:64x48@0", "--frames", "3", "-o",
                 str(src)]) == 0
    assert not (tmp_path / "src.mcap.part").exists()
    before = src.read_bytes()
    link = tmp_path / "link.mcap"
    link.hardlink_to(src)
    capsys.readouterr()
    assert main(["camera", "grab", "--source", f"replay:{src}", "-o", str(link),
                 "--force"]) == 2
    err = capsys.readouterr().err
    assert "is the input file" in err and err.count("\n") == 1, err
    assert src.read_bytes() == before
    empty = tmp_path / "empty.mcap"
    with Recorder(empty, mode="offline"):
        pass
    assert main(["camera", "grab", "--source", f"replay:{empty}", "-o", str(src),
                 "--force"]) == 2
    err = capsys.readouterr().err
    assert "no frame came from the source" in err
    assert src.read_bytes() == before and not (tmp_path / "src.mcap.part").exists()


def test_a_cut_video_file_counts_the_frames_it_lost(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A video file cut in the middle: OpenCV's reads end early and the file looked complete
    (20 of 40 frames, '0 dropped'). The frames its container declares but no read gave are
    counted as dropped; a whole file drops none."""
    whole = _video(tmp_path / "whole.avi", [(7 * i) % 200 + 20 for i in range(40)])
    data = whole.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    src = VideoCaptureSource(str(whole), ManualClock(0))
    n = 0
    while not src.ended:
        n += src.read(0.0) is not None
    assert (n, src.declared_frames, src.counters.dropped) == (40, 40, 0)
    src.close()
    src = VideoCaptureSource(str(cut), ManualClock(0))
    n = 0
    while not src.ended:
        n += src.read(0.0) is not None
    assert src.declared_frames == 40 and 0 < n < 40 and src.counters.dropped == 40 - n
    src.close()
    out = tmp_path / "cut.mcap"
    assert main(["camera", "grab", "--source", str(cut), "-o", str(out)]) == 0
    assert f"({n} frames, 0 calibrations; 0 stale skipped, {40 - n} dropped by the source" \
        in capsys.readouterr().out


def test_frame_needs_pixels_or_bytes() -> None:
    with pytest.raises(ValueError):
        Frame(0)
    f = Frame(5, image=np.zeros((4, 6), np.uint8))
    assert (f.width, f.height, f.encoded) == (6, 4, False)
