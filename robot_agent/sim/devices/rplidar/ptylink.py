"""An emulated RPLIDAR served on a pseudo-terminal: real termios, select and timeouts.

The driver opens ``link.path`` (the slave, or a symlink to it that plays ``/dev/rplidar``).
A thread serves the master in real time. ``unplug()`` closes the master (the driver's reads
then fail as on a vanished USB adapter); ``replug()`` makes a new pty with a new path and
moves the symlink, as udev does. A pty has no modem lines, so a DTR-driven motor counts as
running (the driver's DTR calls raise ENOTTY there and must be optional).
"""

from __future__ import annotations

import contextlib
import errno
import os
import pty
import select
import threading
import tty
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from robot_agent.sim.devices.rplidar.emulated import EmulatedRPLidar

__all__ = ["PtyLink"]

USB_FRAME_S = 0.001


class PtyLink:
    def __init__(self, emu: EmulatedRPLidar, symlink: str | None = None) -> None:
        if emu.virtual:
            raise ValueError("a pty runs in real time: build the emulator with the system clock")
        self.emu = emu
        self.symlink = symlink
        self.dropped = 0  # bytes the pty would not take (the host did not read)
        self._stop = threading.Event()
        self._master = -1
        self._slave = -1
        self._thread: threading.Thread | None = None
        self.slave_path = ""
        self._plug()

    @property
    def path(self) -> str:
        return self.symlink or self.slave_path

    def _plug(self, avoid: str = "") -> None:
        master, slave = pty.openpty()
        if avoid and os.ttyname(slave) == avoid:  # renumber, as a re-plugged USB adapter does
            spare = (master, slave)
            master, slave = pty.openpty()
            for fd in spare:
                os.close(fd)
        tty.setraw(master)
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.slave_path = os.ttyname(slave)
        if self.symlink:
            tmp = f"{self.symlink}.tmp{os.getpid()}"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(self.slave_path, tmp)
            os.replace(tmp, self.symlink)
        with self.emu.lock:
            self.emu.device.dtr = False
            self.emu.device.set_dtr(self.emu.clock.now(), False)
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="rplidar-pty", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        master = self._master
        while not self._stop.is_set():
            with self.emu.lock:
                now = self.emu.clock.now()
                nxt = self.emu.device.next_event()
            # deliver at most every USB_FRAME_S, in batches, as a USB serial adapter does
            wait = 0.005 if nxt is None else min(max(nxt - now, USB_FRAME_S), 0.005)
            try:
                readable, _, _ = select.select([master], [], [], wait)
                if readable:
                    data = os.read(master, 4096)
                    with self.emu.lock:
                        self.emu.device.receive(self.emu.clock.now(), data)
                with self.emu.lock:
                    out = self.emu.device.pump(self.emu.clock.now())
                    self.emu.bytes_to_host += len(out)
                if out:
                    self._write(master, out)
            except OSError as e:
                if self._stop.is_set() or e.errno in (errno.EBADF,):
                    return
                if e.errno == errno.EIO:  # nobody has the slave open: keep serving
                    self._stop.wait(0.005)
                    continue
                raise

    def _write(self, master: int, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(master, view)
            except BlockingIOError:
                self.dropped += len(view)  # the kernel buffer is full: a UART overrun
                return
            view = view[n:]

    def unplug(self) -> None:
        """Pull the cable: the master closes, the path (and symlink target) disappear."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1
        if self.symlink:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.symlink)
        self.emu.unplug()

    def replug(self) -> None:
        """Plug the device back in: it boots, under a new pty path (the symlink follows)."""
        self.emu.replug()
        self._plug(avoid=self.slave_path)

    def speed(self) -> int | None:
        """The input speed the host set on the slave (termios constant decoded), if any."""
        import termios

        try:
            ispeed = termios.tcgetattr(self._slave)[4]
        except termios.error:
            return None
        for name in dir(termios):
            if name.startswith("B") and name[1:].isdigit() and getattr(termios, name) == ispeed:
                return int(name[1:])
        return None

    def close(self) -> None:
        if self._master >= 0:
            self.unplug()
        self.emu.close()
