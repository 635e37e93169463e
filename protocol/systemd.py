"""sd_notify over ``$NOTIFY_SOCKET`` without a dependency; a no-op without the socket.

``READY=1`` once hardware and session are up, ``WATCHDOG=1`` from the main loop itself (so a
hung loop gets restarted), ``STATUS=...`` for ``systemctl status``, ``STOPPING=1`` on exit.
"""

from __future__ import annotations

import contextlib
import os
import socket

__all__ = ["Notifier"]


class Notifier:
    """Sends notifications to systemd (or to whatever listens on ``$NOTIFY_SOCKET``)."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self._addr: str | bytes | None = None
        if addr.startswith("@"):
            self._addr = b"\0" + addr[1:].encode()  # abstract namespace socket
        elif addr.startswith("/"):
            self._addr = addr
        self._sock: socket.socket | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        self.watchdog_interval: float | None = None
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval = int(usec) / 1e6
        self.sent = 0
        self.errors = 0
        self._last_keepalive = -1e18

    @property
    def enabled(self) -> bool:
        return self._addr is not None

    def notify(self, *lines: str) -> bool:
        """Send ``lines`` as one datagram; returns False (never raises) when it fails."""
        if self._addr is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto("\n".join(lines).encode(), self._addr)
        except OSError:
            self.errors += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def keepalive(self, now: float) -> bool:
        """Call from the main loop on every iteration: sends WATCHDOG=1 at a quarter of the
        watchdog interval (systemd restarts the service when the loop stops calling)."""
        if (
            self.watchdog_interval is None
            or now - self._last_keepalive < self.watchdog_interval / 4
        ):
            return False
        self._last_keepalive = now
        return self.watchdog()

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None
