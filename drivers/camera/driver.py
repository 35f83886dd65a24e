"""Camera driver: a :class:`~drivers.camera.source.FrameSource` read in a thread, reopened
with back-off when it fails (:class:`~drivers.lifecycle.ReopeningDriver`).

Public API (stable)::

    CameraConfig(read_timeout_s=0.5, max_silence_s=2.0, reopen_initial_s=0.1, reopen_max_s=5.0)
        CameraConfig.from_config(mapping)
    CameraDriver(source, clock, config=None, *, source_factory=None, on_event=None,
                 on_calibration=None, label=None)
        .configure() .activate() .deactivate() .shutdown()   # context manager
        .poll(timeout_s=0.0) -> list[Frame]                  # deterministic, no thread
        .start() / .stop()                                   # reader thread
        .health() -> CameraHealth                            # a DeviceHealth

A read that raises :class:`~drivers.camera.source.FrameSourceError` (device unplugged,
stream lost), or ``max_silence_s`` without a frame from a live source, closes the source and
reopens it with ``source_factory`` after the back-off on the injected clock. A finite source
(file, log) that ended stays closed: no reconnect, ``ended`` in the health. Frames go to
``on_event`` in the reader thread; ``on_calibration(info)`` is called before the first frame
and whenever the source's :class:`~drivers.camera.source.CameraInfo` changes. Faults: stale
frames, decode failures, read errors (reconnects are counted in ``reopen_count``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

from drivers.camera.source import CameraInfo, Frame, FrameSource, FrameSourceError
from drivers.errors import ConfigError
from drivers.lifecycle import ReopeningDriver, ReopenPolicy
from hil_base.checks import Real, check_fields, rule
from hil_base.clock import Clock

LOG = logging.getLogger(__name__)
NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """The camera driver's settings (``[camera.driver]``)."""

    read_timeout_s: float = rule(Real("s", gt=0), 0.5)  #: one read waits at most this
    max_silence_s: float = rule(Real("s", gt=0), 2.0)  #: no frame this long: reopen
    reopen_initial_s: float = rule(Real("s", gt=0), 0.1)
    reopen_max_s: float = rule(Real("s", gt=0), 5.0)

    def __post_init__(self) -> None:
        check_fields(self, ConfigError, "camera driver")
        if self.reopen_max_s < self.reopen_initial_s:
            raise ConfigError("camera driver: reopen_max_s must be >= reopen_initial_s")

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> CameraConfig:
        unknown = set(config) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"camera driver config: unknown keys {sorted(unknown)}")
        return cls(**dict(config))


@dataclass(frozen=True, slots=True)
class CameraHealth:
    frames: int  #: frames read (fresh ones)
    stale: int
    decode_failures: int
    dropped: int  #: frames the source lost before they were read
    read_errors: int
    silences: int  #: reopened because no frame came for max_silence_s
    calibrations: int  #: CameraInfo changes published
    callback_errors: int
    loop_errors: int
    reopen_count: int
    reopen_failures: int
    source_open: bool
    ended: bool

    def fault_count(self) -> int:
        """Stale frames, decode failures, dropped frames and failed reads."""
        return self.stale + self.decode_failures + self.dropped + self.read_errors

    def activity(self) -> int:
        return self.frames + self.stale

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class CameraDriver(ReopeningDriver[Frame, FrameSource]):
    """Reads frames from a source (module docstring)."""

    link_name = "camera"

    def __init__(
        self,
        source: FrameSource | None,
        clock: Clock,
        config: CameraConfig | None = None,
        *,
        source_factory: Callable[[], FrameSource] | None = None,
        on_event: Callable[[Frame], None] | None = None,
        on_calibration: Callable[[CameraInfo, int], None] | None = None,
        label: str | None = None,
    ) -> None:
        config = config or CameraConfig()
        if source is None and source_factory is None:
            raise ConfigError("CameraDriver needs a source or a source_factory")
        super().__init__(source, clock, factory=source_factory,
                         policy=ReopenPolicy(config.reopen_initial_s, config.reopen_max_s),
                         label=label)
        self.config = config
        self._on_event = on_event
        self._on_calibration = on_calibration
        self._calibration: CameraInfo | None = None
        self._totals = {"frames": 0, "stale": 0, "decode_failures": 0, "dropped": 0,
                        "read_errors": 0}  # of sources already closed
        self._live: FrameSource | None = None
        self._last_frame_ns: int | None = None
        self._ended = False
        self.silences = 0
        self.calibrations = 0
        self.callback_errors = 0

    @property
    def source(self) -> FrameSource | None:
        return self._transport

    # ------------------------------------------------------------ transport hooks
    def _prepare_transport(self, transport: FrameSource) -> None:
        self._live = transport
        self._last_frame_ns = self._clock.now_ns()

    def _release_transport(self, transport: FrameSource) -> None:
        self._bank(transport)
        transport.close()

    def _bank(self, transport: FrameSource) -> None:
        if self._live is transport:
            for key in self._totals:
                self._totals[key] += getattr(transport.counters, key)
            self._live = None

    # ---------------------------------------------------------------------- reading
    def _poll(self, timeout_s: float) -> list[Frame]:
        if self._ended:
            return []
        source = self._link_transport()
        if source is None:
            return []
        try:
            frame = source.read(min(timeout_s, self.config.read_timeout_s))
        except FrameSourceError as exc:
            self._link_failed(f"read failed: {exc}")
            return []
        now = self._clock.now_ns()
        if frame is None:
            if source.ended:
                self._ended = True
                LOG.info("%s: the source ended", self.label)
                self._close_transport(failed=False)
            elif self._last_frame_ns is not None and (
                    now - self._last_frame_ns > self.config.max_silence_s * NS):
                self.silences += 1
                self._link_failed(f"no frame for {self.config.max_silence_s:g} s")
            return []
        self._last_frame_ns = now
        self._link_ok()
        info = source.calibration
        if info is not None and info != self._calibration:
            self._calibration = info
            self.calibrations += 1
            self._call(self._on_calibration, info, frame.host_ns)
        self._call(self._on_event, frame)
        return [frame]

    def _call(self, fn: Callable[..., None] | None, *args: Any) -> None:
        if fn is None:
            return
        try:
            fn(*args)
        except Exception:
            self.callback_errors += 1
            LOG.exception("%s: callback failed", self.label)

    def _idle_wait_s(self) -> float:
        return self.poll_interval_s if self._ended else super()._idle_wait_s()

    @property
    def calibration(self) -> CameraInfo | None:
        """The last calibration handed to ``on_calibration``."""
        return self._calibration

    # --------------------------------------------------------------------- health
    def health(self) -> CameraHealth:
        totals = dict(self._totals)
        live = self._live
        if live is not None:
            for key in totals:
                totals[key] += getattr(live.counters, key)
        return CameraHealth(
            frames=totals["frames"], stale=totals["stale"],
            decode_failures=totals["decode_failures"], dropped=totals["dropped"],
            read_errors=totals["read_errors"], silences=self.silences,
            calibrations=self.calibrations, callback_errors=self.callback_errors,
            loop_errors=self.loop_errors, reopen_count=self.link.reopen_count,
            reopen_failures=self.link.reopen_failures,
            source_open=self._transport is not None, ended=self._ended,
        )
