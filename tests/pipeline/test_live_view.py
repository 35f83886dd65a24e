"""``--live-view``: the Foxglove WebSocket server (foxglove-sdk) fed by the recorder. Checked
with a real WebSocket client speaking the protocol Foxglove speaks (subprotocol
``foxglove.sdk.v1``: ``serverInfo`` and ``advertise`` as JSON, ``subscribe``, binary
``messageData`` = opcode 1, subscription id u32, log time u64, payload): the bytes served are
the bytes the MCAP holds, at the same log time; ``hil run --live-view`` serves the SLAM topics
while it runs; bad addresses are one line, exit 2."""

from __future__ import annotations

import asyncio
import base64
import json
import re
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader

from hil.cli import main
from hil.config import ConfigFileError
from hil.live_view import FoxgloveLiveView, LiveViewAddress
from logs import Recorder

websockets = pytest.importorskip("websockets")
SUBPROTOCOL = "foxglove.sdk.v1"


def _pose(t_ns: int, x: float) -> PoseInFrame:
    msg = PoseInFrame(frame_id="map")
    msg.timestamp.FromNanoseconds(t_ns)
    msg.pose.position.x = x
    msg.pose.orientation.w = 1.0
    return msg


async def _advertised(ws: Any, topics: set[str], timeout_s: float) -> dict[str, dict[str, Any]]:
    """The channels advertised (by topic) once every topic of ``topics`` is."""
    seen: dict[str, dict[str, Any]] = {}
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not topics <= set(seen):
        raw = await asyncio.wait_for(ws.recv(), max(0.01, end - loop.time()))
        if isinstance(raw, str):
            msg = json.loads(raw)
            if msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    seen[ch["topic"]] = ch
    return seen


async def _first_data(ws: Any, timeout_s: float) -> tuple[int, int, bytes]:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while True:
        raw = await asyncio.wait_for(ws.recv(), max(0.01, end - loop.time()))
        if isinstance(raw, bytes) and raw[:1] == b"\x01":
            sub_id, t_ns = struct.unpack_from("<IQ", raw, 1)
            return sub_id, t_ns, raw[13:]


def test_the_bytes_served_are_the_bytes_recorded(tmp_path: Path) -> None:
    view = FoxgloveLiveView(LiveViewAddress("127.0.0.1", 0), name="test")
    out = tmp_path / "x.mcap"
    t0 = 1_700_000_000_000_000_000
    try:
        rec = Recorder(out, mode="offline")
        rec.add_listener(view.publish)
        rec.write("/slam/pose", _pose(t0, 1.0), log_time_ns=t0)  # advertises the channel

        async def client() -> tuple[dict[str, Any], tuple[int, int, bytes]]:
            async with websockets.connect(view.url, subprotocols=[SUBPROTOCOL]) as ws:
                chans = await _advertised(ws, {"/slam/pose"}, 10.0)
                ch = chans["/slam/pose"]
                await ws.send(json.dumps({"op": "subscribe",
                                          "subscriptions": [{"id": 7, "channelId": ch["id"]}]}))
                await asyncio.sleep(0.3)  # the server takes the subscription
                rec.write("/slam/pose", _pose(t0 + 5, 2.5), log_time_ns=t0 + 5)
                return ch, await _first_data(ws, 10.0)

        ch, (sub_id, t_ns, payload) = asyncio.run(client())
        rec.close()
    finally:
        view.close()
    assert ch["encoding"] == "protobuf" and ch["schemaName"] == "foxglove.PoseInFrame"
    fds = FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
    assert "foxglove.PoseInFrame" in {f"{fd.package}.{m.name}" for fd in fds.file
                                      for m in fd.message_type}
    assert sub_id == 7 and t_ns == t0 + 5
    with out.open("rb") as f:
        recorded = [m.data for _, _, m in make_reader(f).iter_messages()]
    assert payload == recorded[1]
    assert PoseInFrame.FromString(payload).pose.position.x == 2.5
    assert view.report()["messages"] == 2 and view.report()["errors"] == 0
    assert rec.listener_errors == 0


def test_a_listener_that_raises_is_counted_and_the_message_is_written(tmp_path: Path) -> None:
    def broken(*_: Any) -> None:
        raise RuntimeError("boom")

    out = tmp_path / "x.mcap"
    with Recorder(out, mode="offline") as rec:
        rec.add_listener(broken)
        for k in range(3):
            rec.write("/slam/pose", _pose(10 + k, float(k)), log_time_ns=10 + k)
    assert rec.listener_errors == 3
    with out.open("rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 3


@pytest.mark.parametrize(("spec", "host", "port"), [
    ("8765", "127.0.0.1", 8765), (":9000", "0.0.0.0", 9000), ("10.0.0.2:0", "10.0.0.2", 0)])
def test_addresses(spec: str, host: str, port: int) -> None:
    assert LiveViewAddress.parse(spec) == LiveViewAddress(host, port)


@pytest.mark.parametrize("spec", ["http", "host:port", "70000", "-1"])
def test_bad_addresses_are_one_line_exit_2(tmp_path: Path, spec: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigFileError):
        LiveViewAddress.parse(spec)
    rc = main(["run", "--live-view", spec, "-o", str(tmp_path / "x.mcap"), "--duration", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--live-view" in err[0]
    assert not list(tmp_path.iterdir())


def test_a_port_in_use_is_one_line_exit_2(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    view = FoxgloveLiveView(LiveViewAddress("127.0.0.1", 0))
    try:
        rc = main(["run", "--live-view", f"127.0.0.1:{view.port}",
                   "-o", str(tmp_path / "x.mcap"), "--duration", "1"])
    finally:
        view.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot serve" in err[0]
    assert not list(tmp_path.iterdir())


def test_hil_run_serves_the_slam_while_it_runs(tmp_path: Path) -> None:
    out = tmp_path / "live.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", "--live-view", "127.0.0.1:0", "--duration",
         "8", "-o", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        url = None
        for line in proc.stderr:
            m = re.search(r"live view on (ws://\S+)", line)
            if m:
                url = m.group(1)
                break
        assert url is not None

        async def client() -> tuple[set[str], tuple[int, int, bytes]]:
            async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:
                chans = await _advertised(
                    ws, {"/slam/pose", "/slam/map", "/odometry/wheels", "/camera/image"}, 15.0)
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": 1, "channelId": chans["/slam/pose"]["id"]}]}))
                return set(chans), await _first_data(ws, 15.0)

        topics, (sub_id, t_ns, payload) = asyncio.run(client())
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0
    assert {"/slam/pose", "/slam/map", "/odometry/wheels", "/camera/image"} <= topics
    assert sub_id == 1
    pose = PoseInFrame.FromString(payload)
    assert pose.frame_id and pose.timestamp.ToNanoseconds() > 0 and t_ns > 0
    m = re.search(r"live view ws://\S+: (\d+) messages on (\d+) topics sent, (\d+) failed",
                  stdout)
    assert m is not None and int(m.group(1)) > 100 and int(m.group(3)) == 0
    with out.open("rb") as f:
        poses = [msg.data for _, ch, msg in make_reader(f).iter_messages(topics=["/slam/pose"])]
    assert payload in poses
