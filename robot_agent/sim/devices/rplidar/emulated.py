"""An emulated RPLIDAR behind a serial port: the device model, its clock, its cable.

``EmulatedRPLidar(model="A1", scene=...)`` registers itself under a name; its ``url``
(``rplidaremu://<name>``) opens through pyserial's ``serial_for_url`` like any port, so
``RPLidar(port=emu.url)`` runs the real driver against it. With the default clock it runs in
real time; with a :class:`~robot_agent.hw.clock.VirtualClock` shared with the driver, time
jumps to the next byte whenever the host waits (fast, deterministic fault tests).
``emu.pty()`` serves the same device on a pseudo-terminal instead (real termios).

``rplidaremu://?model=S2&seed=3&scene=room`` (no name) creates a fresh real-time emulator
when opened, for the command line (``fleetmap lidar rplidaremu://?model=A1 info``);
``rplidaremu://?replay=FILE`` one that answers from a capture (:mod:`.replay`).
"""

from __future__ import annotations

import errno
import itertools
import termios
import threading
import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol
from urllib.parse import parse_qs, urlsplit

import serial

from robot_agent.hw.clock import Clock, SystemClock, VirtualClock
from robot_agent.hw.rplidar.capture import CaptureError, read_capture
from robot_agent.sim.devices.rplidar.device import DeviceModel, Scene
from robot_agent.sim.devices.rplidar.faults import Faults
from robot_agent.sim.devices.rplidar.line import Line
from robot_agent.sim.devices.rplidar.profiles import profile
from robot_agent.sim.devices.rplidar.replay import ReplayDevice
from robot_agent.sim.devices.rplidar.scene import RoomScene, SmoothScene

if TYPE_CHECKING:
    from robot_agent.sim.devices.rplidar.ptylink import PtyLink

__all__ = ["SCHEME", "EmulatedRPLidar", "register_url_handler", "resolve_url"]

SCHEME = "rplidaremu"
_REGISTRY: weakref.WeakValueDictionary[str, EmulatedRPLidar] = weakref.WeakValueDictionary()
_names = itertools.count(1)
HANDLER_PACKAGE = "robot_agent.sim.devices.rplidar"  # holds protocol_rplidaremu.py
DISCONNECTED = (
    "device reports readiness to read but returned no data "
    "(device disconnected or multiple access on port?)"
)


class Device(Protocol):
    """What the cable needs of a device: the emulated model or a capture's replay."""

    line: Line
    host_baud: int

    def power_on(self, t: float) -> None: ...
    def at(self, t: float, action: Callable[[float], None]) -> None: ...
    def advance(self, t: float) -> None: ...
    def receive(self, t: float, data: bytes) -> None: ...
    def pump(self, t: float) -> bytes: ...
    def set_dtr(self, t: float, value: bool) -> None: ...
    def next_event(self) -> float | None: ...


def register_url_handler() -> None:
    """Make ``serial.serial_for_url`` open ``rplidaremu://`` URLs (idempotent). Building an
    :class:`EmulatedRPLidar` does it; so does a command line given such a URL."""
    if HANDLER_PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(HANDLER_PACKAGE)


class EmulatedRPLidar:
    def __init__(
        self,
        model: str = "A1",
        scene: Scene | None = None,
        faults: Faults | None = None,
        clock: Clock | None = None,
        name: str | None = None,
        rx_buffer: int = 65536,
        paced: bool = True,
        scene_span: float = 0.0,
        replay: str | None = None,
        **profile_overrides: Any,
    ) -> None:
        self.clock: Clock = clock if clock is not None else SystemClock()
        self.virtual = isinstance(self.clock, VirtualClock)
        self.lock = threading.RLock()
        self.replay: ReplayDevice | None = None
        if replay is not None:  # answer from a capture: the model is the recorded one
            capture = read_capture(replay)
            model = str(capture.header.get("model") or model)
            self.replay = ReplayDevice(capture, self.clock.now())
        self.device = DeviceModel(
            profile(model, **profile_overrides), scene or RoomScene(), faults, self.clock.now()
        )
        self.device.line.paced = paced
        self.device.scene_span = scene_span
        self._dev: Device = self.replay if self.replay is not None else self.device
        self.name = name or f"emu{next(_names)}"
        self.rx = bytearray()
        self.rx_buffer = rx_buffer
        self.overruns = 0
        self.plugged = True
        self.generation = 0  # bumps at every unplug: ports opened before stay dead
        self.ports: list[tuple[int, bool]] = []  # (generation, exclusive) of open ports
        self.bytes_to_host = 0
        _REGISTRY[self.name] = self
        register_url_handler()

    @property
    def url(self) -> str:
        return f"{SCHEME}://{self.name}"

    def __enter__(self) -> EmulatedRPLidar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        _REGISTRY.pop(self.name, None)

    # ---- faults on the cable ------------------------------------------------------------
    def at(self, t: float, action: Callable[[float], None]) -> None:
        """Run ``action(t)`` at device time t (e.g. ``emu.at(3.0, emu.unplug_at)``)."""
        with self.lock:
            self._dev.at(t, action)

    def unplug(self) -> None:
        with self.lock:
            self.plugged = False
            self.generation += 1
            self.ports.clear()
            self.rx.clear()
            self._dev.line.clear()

    def unplug_at(self, t: float) -> None:
        self.unplug()

    def replug(self) -> None:
        """Power the device up again (it boots, motor off, not scanning)."""
        with self.lock:
            self._dev.power_on(self.clock.now())
            self.plugged = True

    def replug_at(self, t: float) -> None:
        self.replug()

    # ---- the host's side, used by the fake serial port ----------------------------------
    def attach(self, exclusive: bool) -> int:
        with self.lock:
            self._dev.advance(self.clock.now())  # scheduled re-plugs happen meanwhile
            if not self.plugged:
                raise serial.SerialException(
                    errno.ENOENT, f"could not open port {self.url}: [Errno 2] No such device"
                )
            if exclusive and any(ex for _, ex in self.ports):
                raise serial.SerialException(
                    errno.EAGAIN,
                    f"Could not exclusively lock port {self.url}: [Errno 11] Resource "
                    "temporarily unavailable",
                )
            self.ports.append((self.generation, exclusive))
            return self.generation

    def detach(self, generation: int, exclusive: bool) -> None:
        with self.lock:
            if (generation, exclusive) in self.ports:
                self.ports.remove((generation, exclusive))

    def check(self, generation: int, what: str) -> None:
        self._dev.advance(self.clock.now())
        if not self.plugged or generation != self.generation:
            if what == "read":
                raise serial.SerialException(DISCONNECTED)
            if what == "write":
                raise serial.SerialException("write failed: [Errno 5] Input/output error")
            if what == "flush":
                raise termios.error(errno.EIO, "Input/output error")
            raise OSError(errno.EIO, "Input/output error")

    def _pull(self) -> None:
        data = self._dev.pump(self.clock.now())
        if data:
            room = self.rx_buffer - len(self.rx)
            if len(data) > room:
                self.overruns += len(data) - max(room, 0)
                data = data[: max(room, 0)]
            self.rx += data
            self.bytes_to_host += len(data)

    def host_write(self, generation: int, data: bytes) -> None:
        with self.lock:
            self.check(generation, "write")
            self._dev.receive(self.clock.now(), data)

    def host_in_waiting(self, generation: int) -> int:
        with self.lock:
            self.check(generation, "in_waiting")
            self._pull()
            return len(self.rx)

    def host_flush(self, generation: int) -> None:
        with self.lock:
            self.check(generation, "flush")
            self._pull()
            self.rx.clear()

    def host_dtr(self, generation: int, value: bool) -> None:
        with self.lock:
            self.check(generation, "modem")
            self._dev.set_dtr(self.clock.now(), value)

    def host_baud(self, baud: int) -> None:
        with self.lock:
            self._dev.host_baud = int(baud)

    def host_read(
        self, generation: int, size: int, timeout: float | None, cancel: threading.Event
    ) -> bytes:
        deadline = self.clock.now() + (timeout if timeout is not None else 3600.0)
        while True:
            with self.lock:
                self.check(generation, "read")
                self._pull()
                now = self.clock.now()
                if len(self.rx) >= size or now >= deadline or cancel.is_set():
                    out = bytes(self.rx[:size])
                    del self.rx[:size]
                    return out
                nxt = self._dev.next_event()
                # the missing bytes cannot arrive faster than the line carries them
                soonest = now + (size - len(self.rx)) * self._dev.line.byte_time
                if not self._dev.line.paced:
                    soonest = now + 1e-6
                target = deadline if nxt is None else min(deadline, max(nxt, soonest))
                if self.virtual:
                    assert isinstance(self.clock, VirtualClock)
                    self.clock.advance_to(target)
                    continue
            cancel.wait(min(max(target - now, 0.0005), 0.05))

    # ---- the other transport ------------------------------------------------------------
    def pty(self, symlink: str | None = None) -> PtyLink:
        """Serve this device on a new pseudo-terminal (real time; see :class:`PtyLink`)."""
        from robot_agent.sim.devices.rplidar.ptylink import PtyLink

        return PtyLink(self, symlink)


def resolve_url(url: str) -> EmulatedRPLidar:
    """The emulator a ``rplidaremu://`` URL names, or a new one built from its query."""
    parts = urlsplit(url)
    if parts.scheme.lower() != SCHEME:
        raise serial.SerialException(f"{url!r} is not a {SCHEME}:// URL")
    name = parts.netloc
    if name:
        emu = _REGISTRY.get(name)
        if emu is None:
            raise serial.SerialException(
                errno.ENOENT, f"could not open port {url}: no emulated lidar named {name!r}"
            )
        return emu
    query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
    try:
        model = query.pop("model", "A1")
        seed = int(query.pop("seed", "0"))
        scene_name = query.pop("scene", "room")
        stale = query.pop("stale", "0") == "1"
        replay = query.pop("replay", None)
        if query:
            raise ValueError(f"unknown option(s) {', '.join(sorted(query))}")
        scene: Scene = SmoothScene() if scene_name == "smooth" else RoomScene()
        if scene_name not in ("room", "smooth"):
            raise ValueError(f"unknown scene {scene_name!r} (room, smooth)")
        return EmulatedRPLidar(model, scene, Faults(seed=seed, stale_stream=stale), replay=replay)
    except CaptureError as e:
        raise serial.SerialException(f"could not open port {url}: {e}") from e
    except ValueError as e:
        raise serial.SerialException(f"bad emulator URL {url!r}: {e}") from e
