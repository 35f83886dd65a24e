"""Build the simulated devices of a config (the ``[sim]``, ``[encoders.*]``, ``[ultrasound.*]``
tables of ``hil record``) and run them in real time.

A :class:`SimRig` owns the simulation, its links (SLCAN adapter on a pty or the virtual bus for
the encoder board; a pty for the rangefinder) and a :class:`RealTimeRunner`; it tells the
driver side what to open (:meth:`SimRig.can_config`, :attr:`SimRig.serial_path`). Devices are
added one by one before :meth:`SimRig.start` (:meth:`add_encoder_board`,
:meth:`add_rangefinder`; a new simulator gets its own ``add_*``), each reporting its injected
faults under its name in :meth:`fault_counts`. The PTZ head (:meth:`add_ptz`) sits on its own
pty or UDP port and is serviced by the same runner thread (every ``period_s``, 5 ms), so it
stops answering when the runner stops, like the other devices.

The pty links (``ttyCAN0``, ``ttyUS0``) live in a directory per rig under one per-user runtime
directory (:func:`runtime_dir`: ``$HIL_RUNTIME_DIR``, else ``$XDG_RUNTIME_DIR/hil``, else
``/tmp/hil-<uid>``; mode 0700). A rig's directory is named after its owner process
(``sim-<pid namespace>-<pid>-<start time>-<random>``); a process killed with SIGKILL cannot
remove its own, so every new rig first removes those whose owner process is gone
(:func:`clean_stale`; only directories of its own pid namespace, where the pid means the same).
"""

from __future__ import annotations

import logging
import os
import re
import secrets
import shutil
import stat
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from hil_base.owner import owner_alive, pid_namespace, start_time
from hil_mocks.errors import SimConfigError
from hil_mocks.faults import FaultConfig, FaultInjector
from hil_mocks.motion import DiffDriveParams, RobotMotion
from hil_mocks.pty import PtyDevice
from hil_mocks.sim.backends import (  # noqa: F401 (their old home)
    CAMERA_BACKENDS,
    CAN_BACKENDS,
    PTZ_BACKENDS,
    SERIAL_BACKENDS,
)
from hil_mocks.sim.camera import CameraFaultConfig, RenderFrameSource, TruthSink
from hil_mocks.sim.encoder_board import EncoderBoardConfig, EncoderBoardSim
from hil_mocks.sim.links import SlcanPtyLink, VirtualBusLink
from hil_mocks.sim.ptz import PtzPtySim, PtzSimConfig, ViscaUdpSim, make_ptz_sim
from hil_mocks.sim.rangefinder import RangefinderConfig, RangefinderSim
from hil_mocks.sim.runner import Pollable, RealTimeRunner
from hil_mocks.sim.simulation import Simulation
from hil_mocks.timebase import Timebase
from hil_mocks.world import World

if TYPE_CHECKING:
    from hil_base.clock import Clock
    from hil_mocks.render import Renderer

RUNTIME_ENV = "HIL_RUNTIME_DIR"
_RIG_DIR = re.compile(r"^sim-(\d+)-(\d+)-(\d+)-[0-9a-f]+$")
log = logging.getLogger(__name__)


def runtime_dir() -> Path:
    """The per-user directory that holds the rigs' directories (created 0700 if missing).

    Refused (:class:`SimConfigError`) when it is not a directory owned by this user, or is
    writable by others: pty links there are opened by the drivers.
    """
    env = os.environ.get(RUNTIME_ENV)
    if env:
        base = Path(env)
    elif os.environ.get("XDG_RUNTIME_DIR"):
        base = Path(os.environ["XDG_RUNTIME_DIR"]) / "hil"
    else:
        base = Path(tempfile.gettempdir()) / f"hil-{os.getuid()}"
    try:
        base.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = base.lstat()
    except OSError as exc:
        raise SimConfigError(f"{base}: cannot create the simulator runtime directory: "
                             f"{exc.strerror or exc}") from exc
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o022:
        raise SimConfigError(f"{base}: not a private directory of this user (set "
                             f"{RUNTIME_ENV} to one)")
    return base


def clean_stale(base: Path | None = None) -> int:
    """Remove the rig directories under ``base`` whose owner process is gone; how many."""
    base = runtime_dir() if base is None else base
    removed = 0
    ns = pid_namespace()
    for entry in base.iterdir():
        m = _RIG_DIR.match(entry.name)
        if m is None or int(m.group(1)) != ns or owner_alive(int(m.group(2)), int(m.group(3))):
            continue
        shutil.rmtree(entry, ignore_errors=True)  # pty links are removed, not followed
        removed += not entry.exists()
    if removed:
        log.info("removed %d stale simulator directories under %s", removed, base)
    return removed


def make_rig_dir() -> Path:
    """A new private directory for one rig, after :func:`clean_stale`."""
    base = runtime_dir()
    clean_stale(base)
    pid = os.getpid()
    path = base / f"sim-{pid_namespace()}-{pid}-{start_time(pid)}-{secrets.token_hex(4)}"
    path.mkdir(mode=0o700)
    return path


def _table(cfg: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = cfg.get(key, {})
    if not isinstance(value, Mapping):
        raise SimConfigError(f"[{key}] must be a table")
    return value


class SimRig:
    """The simulated robot's devices for one session. Context manager; ``close`` idempotent."""

    def __init__(
        self,
        sim_cfg: Mapping[str, Any],
        *,
        start_ns: int,
        encoder_backend: str | None,
        encoder_cfg: Mapping[str, Any] | None = None,
        encoder_faults: Mapping[str, Any] | None = None,
        rangefinder: bool = False,
        rangefinder_cfg: Mapping[str, Any] | None = None,
        rangefinder_faults: Mapping[str, Any] | None = None,
        workdir: str | Path | None = None,
        simulation: Simulation | None = None,
        timebase: Timebase | None = None,
        renderer: Renderer | None = None,
    ) -> None:
        unknown = set(sim_cfg) - {"seed", "world", "robot", "tick_ms"}
        if unknown:
            raise SimConfigError(f"unknown [sim] keys: {sorted(unknown)}")
        seed = sim_cfg.get("seed", 0)
        if not isinstance(seed, int):
            raise SimConfigError(f"[sim] seed must be an integer, got {seed!r}")
        world = World.from_mapping(_table(sim_cfg, "world"))
        robot = DiffDriveParams.from_mapping(_table(sim_cfg, "robot"))
        tick_ms = sim_cfg.get("tick_ms", 10)
        if not isinstance(tick_ms, int) or tick_ms <= 0:
            raise SimConfigError(f"[sim] tick_ms must be a positive integer, got {tick_ms!r}")
        #: simulated time for the devices' own schedules (PTZ replies, camera pacing); the
        #: field simulator shares one manual time base between the simulators and the drivers
        self.timebase = timebase
        self.sim = simulation if simulation is not None else Simulation(
            world, RobotMotion(robot, world.bounds, seed=seed), start_ns=start_ns,
            tick_ns=tick_ms * 1_000_000)
        self.renderer = renderer
        #: landmark id of each of the renderer's posts (None: the post's index)
        self.landmark_ids: tuple[int, ...] | None = None
        self.camera: CameraSim | None = None
        self._own_workdir = workdir is None
        self.workdir = make_rig_dir() if workdir is None else Path(workdir)
        self.encoder_link: SlcanPtyLink | VirtualBusLink | None = None
        self.board: EncoderBoardSim | None = None
        self.rangefinder_pty: PtyDevice | None = None
        self.rangefinder: RangefinderSim | None = None
        self.ptz: PtzPtySim | ViscaUdpSim | None = None
        self.virtual_channel = f"hil-sim-{id(self):x}"
        self._robot = robot
        self._fault_sources: dict[str, Callable[[], dict[str, Any]]] = {}
        self.runner = RealTimeRunner(self.sim, [], timebase=timebase)
        self._closed = False
        try:
            if encoder_backend is not None:
                self.add_encoder_board(encoder_backend, encoder_cfg, encoder_faults)
            if rangefinder:
                self.add_rangefinder(rangefinder_cfg, rangefinder_faults)
        except BaseException:
            self.close()
            raise

    def _add_polled(self, link: Pollable) -> None:
        if self.runner.running:
            raise SimConfigError("add simulated devices before SimRig.start()")
        self.runner.links.append(link)

    def add_encoder_board(
        self,
        backend: str,
        cfg: Mapping[str, Any] | None = None,
        faults: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]:
        """The encoder board behind ``backend`` (``sim:slcan`` or ``sim:virtual``); returns the
        ``can.Bus`` arguments that reach it (:meth:`can_config`)."""
        if backend not in CAN_BACKENDS:
            raise SimConfigError(f"simulated CAN backend must be one of {CAN_BACKENDS}")
        if self.board is not None:
            raise SimConfigError("this rig already has an encoder board")
        board_cfg = dict(cfg or {})
        board_cfg.setdefault("wheel_radius_m", self._robot.wheel_radius_m)
        config = EncoderBoardConfig.from_mapping(board_cfg)
        injector = FaultInjector(FaultConfig.from_mapping(faults or {}))
        if backend == "sim:slcan":
            self.encoder_link = SlcanPtyLink(self.workdir / "ttyCAN0")
        else:
            self.encoder_link = VirtualBusLink(self.virtual_channel)
        self.board = EncoderBoardSim(self.encoder_link, config, injector)
        self.encoder_link.on_frame = self.board.handle
        self.sim.add(self.board)
        self._add_polled(self.encoder_link)
        self._fault_sources["encoder_board"] = self._board_faults
        return self.can_config()

    def add_rangefinder(
        self,
        cfg: Mapping[str, Any] | None = None,
        faults: Mapping[str, Any] | None = None,
    ) -> str:
        """The rangefinder on a pseudo-terminal; returns the path to open (:attr:`serial_path`)."""
        if self.rangefinder is not None:
            raise SimConfigError("this rig already has a rangefinder")
        rcfg = RangefinderConfig.from_mapping(cfg or {})
        rfaults = FaultInjector(FaultConfig.from_mapping(faults or {}))
        self.rangefinder_pty = PtyDevice(self.workdir / "ttyUS0")
        self.rangefinder = RangefinderSim(self.rangefinder_pty, rcfg, rfaults)
        self.sim.add(self.rangefinder)
        self._fault_sources["rangefinder"] = self._rangefinder_faults
        return self.serial_path

    def add_ptz(
        self,
        backend: str,
        cfg: Mapping[str, Any] | None = None,
        faults: Mapping[str, Any] | None = None,
    ) -> str:
        """The PTZ head behind ``backend``: ``sim:pty`` (Pelco-D or VISCA on a pseudo-terminal,
        ``cfg["protocol"]``) or ``sim:udp`` (VISCA over IP on a free localhost port). ``cfg``:
        :class:`~hil_mocks.sim.ptz.PtzSimConfig` keys (protocol, profile, address,
        zoom_travel_s, timing); ``faults``: :class:`~hil_mocks.sim.ptz_faults.PtzFaultConfig`.
        Returns what the driver opens: the tty path, or ``udp://127.0.0.1:<port>``."""
        if backend not in PTZ_BACKENDS:
            raise SimConfigError(f"simulated PTZ backend must be one of {PTZ_BACKENDS}")
        if self.ptz is not None:
            raise SimConfigError("this rig already has a PTZ head")
        sim_cfg = dict(cfg or {})
        if faults:
            sim_cfg["faults"] = dict(faults)
        sim_cfg.setdefault("protocol", "visca-ip" if backend == "sim:udp" else "visca")
        if (sim_cfg["protocol"] == "visca-ip") != (backend == "sim:udp"):
            raise SimConfigError(f"PTZ protocol {sim_cfg['protocol']!r} does not run on "
                                 f"{backend} (visca-ip needs sim:udp, the others sim:pty)")
        if backend == "sim:udp":  # no wire time on UDP unless the table asks for it
            timing = sim_cfg.get("timing", {})
            if isinstance(timing, Mapping):
                sim_cfg["timing"] = {"baudrate": None, **timing}
        config = PtzSimConfig.from_mapping(sim_cfg)
        self.ptz = make_ptz_sim(config, link_path=str(self.workdir / "ttyPTZ0"),
                                timebase=self.timebase)
        self._add_polled(_Serviced(self.ptz))
        self._fault_sources["ptz"] = self._ptz_faults
        return self.ptz_target

    def add_camera(self, backend: str, *, fps: float, frame_id: str = "camera",
                   faults: Mapping[str, Any] | None = None) -> CameraSim:
        """The simulated camera (``sim:render``): renders :attr:`renderer`'s scene (default: the
        simulation's walls, no posts, OpenCV's tutorial camera) from the robot's pose and the
        PTZ head's pointing (a fixed head looking ahead if the rig has none). Returns what
        opens its frame source (:meth:`CameraSim.open`)."""
        if backend not in CAMERA_BACKENDS:
            raise SimConfigError(f"simulated camera backend must be one of {CAMERA_BACKENDS}")
        if self.camera is not None:
            raise SimConfigError("this rig already has a camera")
        if self.renderer is None:
            from hil_mocks.render import Renderer, RenderWorld

            self.renderer = Renderer(RenderWorld(walls=self.sim.world.walls))
        self.camera = CameraSim(self, fps, frame_id, CameraFaultConfig.from_mapping(faults or {}))
        self._fault_sources["camera"] = self._camera_faults
        return self.camera

    def _camera_faults(self) -> dict[str, Any]:
        assert self.camera is not None
        source = self.camera.source
        return vars(source.injected).copy() if source is not None else {}

    @property
    def ptz_target(self) -> str:
        """What the PTZ driver opens: a tty path or ``udp://host:port``."""
        if isinstance(self.ptz, ViscaUdpSim):
            host, port = self.ptz.address
            return f"udp://{host}:{port}"
        if isinstance(self.ptz, PtzPtySim):
            return self.ptz.path
        raise SimConfigError("no simulated PTZ head in this rig")

    def _ptz_faults(self) -> dict[str, Any]:
        assert self.ptz is not None
        out: dict[str, Any] = vars(self.ptz.faults.counts).copy()
        out["commands"] = self.ptz.device.commands
        return out

    def can_config(self) -> dict[str, Any]:
        """``can.Bus`` keyword arguments that reach the simulated encoder board."""
        if isinstance(self.encoder_link, SlcanPtyLink):
            return {"interface": "slcan", "channel": self.encoder_link.path, "bitrate": 500_000,
                    "sleep_after_open": 0}
        if isinstance(self.encoder_link, VirtualBusLink):
            return {"interface": "virtual", "channel": self.virtual_channel}
        raise SimConfigError("no simulated encoder board in this rig")

    @property
    def serial_path(self) -> str:
        if self.rangefinder_pty is None:
            raise SimConfigError("no simulated rangefinder in this rig")
        return self.rangefinder_pty.path

    def fault_counts(self) -> dict[str, Any]:
        """Injected faults per device, and how many frames/readings each device sent."""
        return {name: source() for name, source in self._fault_sources.items()}

    def _board_faults(self) -> dict[str, Any]:
        assert self.board is not None
        out: dict[str, Any] = vars(self.board.faults.counts).copy()
        out["frames_sent"] = self.board.frames_sent
        if isinstance(self.encoder_link, SlcanPtyLink):
            out["adapter_closed_drops"] = self.encoder_link.engine.counters.frames_dropped_closed
        return out

    def _rangefinder_faults(self) -> dict[str, Any]:
        assert self.rangefinder is not None
        out: dict[str, Any] = vars(self.rangefinder.faults.counts).copy()
        out["readings_sent"] = self.rangefinder.readings_sent
        return out

    def start(self) -> SimRig:
        self.runner.start()
        return self

    def close(self) -> None:
        if getattr(self, "_closed", False):
            return
        self._closed = True
        runner = getattr(self, "runner", None)
        if runner is not None:
            runner.stop()
        if self.encoder_link is not None:
            self.encoder_link.close()
        if self.rangefinder_pty is not None:
            self.rangefinder_pty.close()
        if self.ptz is not None:
            self.ptz.close()
        if getattr(self, "_own_workdir", False):
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> SimRig:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class _Serviced:
    """A PTZ simulator as one of the runner's links: each poll serves it once."""

    def __init__(self, sim: PtzPtySim | ViscaUdpSim) -> None:
        self.sim = sim

    def poll(self, timeout_s: float = 0.0) -> int:
        return len(self.sim.service(timeout_s))


class CameraSim:
    """The rig's simulated camera: :meth:`open` makes its frame source (once per open; the
    frame schedule restarts at the open, as a camera's does when it is reconnected)."""

    def __init__(self, rig: SimRig, fps: float, frame_id: str,
                 faults: CameraFaultConfig) -> None:
        self.rig = rig
        self.fps = fps
        self.frame_id = frame_id
        self.faults = faults
        self.source: RenderFrameSource | None = None

    def open(self, clock: Clock, on_truth: TruthSink | None = None) -> RenderFrameSource:
        from hil_mocks.timebase import RealTimebase

        rig = self.rig
        assert rig.renderer is not None
        head = rig.ptz.head_pointing if rig.ptz is not None else None
        self.source = RenderFrameSource(rig.renderer, rig.sim, clock=clock,
                                        timebase=rig.timebase or RealTimebase(), fps=self.fps,
                                        head_at=head, frame_id=self.frame_id,
                                        faults=self.faults, on_truth=on_truth)
        return self.source
