"""pyserial URL handler ``rplidaremu://``: a serial port wired to an emulated RPLIDAR.

Found by ``serial.serial_for_url`` once ``robot_agent.sim.devices.rplidar`` is on
``serial.protocol_handler_packages`` (:func:`~.emulated.register_url_handler` puts it there).
It implements the pyserial API the driver uses: ``read`` honouring ``timeout``, ``write``,
``in_waiting``, ``reset_input_buffer``, ``dtr`` (reaching the device: this is the transport
where DTR motor control is real), ``baudrate`` (a mismatch garbles the line), ``exclusive``.
After the emulator is unplugged, calls fail as a vanished USB adapter does on Linux.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from robot_agent.sim.devices.rplidar.emulated import EmulatedRPLidar, resolve_url

if TYPE_CHECKING:
    from _typeshed import ReadableBuffer

__all__ = ["Serial"]


class Serial(SerialBase):
    BAUDRATES = (9600, 19200, 38400, 57600, 115200, 230400, 256000, 460800, 921600, 1000000)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._emu: EmulatedRPLidar | None = None
        self._generation = -1
        self._cancel = threading.Event()
        super().__init__(*args, **kwargs)

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self.port is None:
            raise SerialException("Port must be configured before it can be used.")
        emu = resolve_url(str(self.port))
        self._generation = emu.attach(bool(self.exclusive))
        self._emu = emu
        self.is_open = True
        self._reconfigure_port()
        self._update_dtr_state()
        self._cancel.clear()

    def close(self) -> None:
        if self._emu is not None:
            self._emu.detach(self._generation, bool(self.exclusive))
        self._emu = None
        self.is_open = False

    def _device(self) -> EmulatedRPLidar:
        if not self.is_open or self._emu is None:
            raise PortNotOpenError()
        return self._emu

    def _reconfigure_port(self, force_update: bool = False) -> None:
        if self._emu is not None:
            self._emu.host_baud(int(self.baudrate))

    def _update_dtr_state(self) -> None:
        if self._emu is not None and self.is_open:
            self._emu.host_dtr(self._generation, bool(self.dtr))

    def _update_rts_state(self) -> None:
        """RTS is not wired on the lidar's adapter."""

    def _update_break_state(self) -> None:
        """A break condition means nothing to the device."""

    @property
    def in_waiting(self) -> int:
        return self._device().host_in_waiting(self._generation)

    def read(self, size: int = 1) -> bytes:
        emu = self._device()
        self._cancel.clear()
        return emu.host_read(self._generation, size, self.timeout, self._cancel)

    def cancel_read(self) -> None:
        self._cancel.set()

    def write(self, data: ReadableBuffer, /) -> int:
        emu = self._device()
        payload = bytes(data)
        emu.host_write(self._generation, payload)
        return len(payload)

    def flush(self) -> None:
        self._device()

    def reset_input_buffer(self) -> None:
        self._device().host_flush(self._generation)

    def reset_output_buffer(self) -> None:
        self._device()

    @property
    def cts(self) -> bool:
        return False

    @property
    def dsr(self) -> bool:
        return False

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return False
