"""Fault injection for fleet runs, shared by the chaos benchmark and the slow chaos test.

* :class:`TcpRelay`: a TCP relay between one agent and the router that can cut the link
  (connections reset, new ones refused), stall it (bytes held, nothing forwarded, as a Wi-Fi
  dead spot does to TCP), throttle it (bytes per second) and delay it (seconds per chunk).
  ``tc netem`` is not available on these machines; a relay in user space is.
* :class:`Daemon`: a real ``robot_agent`` / ``merge_server`` process that can be killed
  with SIGKILL and restarted with the same config, its log appended to.
* :class:`SmallDisk`: a state directory on a small tmpfs that can be filled (ENOSPC) and
  freed, or turned read-only; mounting needs root (CI runs as root).

A lidar unplug is the emulator's own fault, scheduled in the robot's config
(``[sim] lidar_unplug = [after_s, for_s]``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from fleetmap.devtools.procstat import proc_usage

__all__ = ["Daemon", "SmallDisk", "TcpRelay", "error_lines"]


class TcpRelay:
    """Listens on 127.0.0.1 (``port``, 0: any free one) and forwards every connection to
    ``upstream`` (host, port). Thread-safe controls; :meth:`close` stops everything."""

    def __init__(self, upstream: tuple[str, int], port: int = 0) -> None:
        self.upstream = upstream
        self._lock = threading.Lock()
        self._cut = False
        self._flowing = threading.Event()
        self._flowing.set()
        self._rate = 0.0  # bytes/s per direction; 0: unlimited
        self._delay = 0.0
        self._closed = False
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self.forwarded = 0  # bytes, both directions
        self.refused = 0  # connections refused while cut
        self._srv = socket.create_server(("127.0.0.1", port))
        self._srv.settimeout(0.2)
        self.port = int(self._srv.getsockname()[1])
        self._thread = threading.Thread(target=self._accept, name="relay-accept", daemon=True)
        self._thread.start()

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    # ---- faults -------------------------------------------------------------------------
    def cut(self) -> None:
        """The link is gone: open connections are reset, new ones refused until restore()."""
        with self._lock:
            self._cut = True
            pairs, self._pairs = self._pairs, []
        for a, b in pairs:
            _close(a, reset=True)
            _close(b, reset=True)

    def stall(self) -> None:
        """Stop forwarding (connections stay open; TCP buffers fill, then senders block)."""
        self._flowing.clear()

    def restore(self) -> None:
        """Back to normal: no cut, no stall (throttle and delay stay as set)."""
        with self._lock:
            self._cut = False
        self._flowing.set()

    def throttle(self, bytes_per_s: float) -> None:
        """Limit each direction to ``bytes_per_s`` (0: unlimited)."""
        self._rate = max(0.0, bytes_per_s)

    def delay(self, seconds: float) -> None:
        """Hold every chunk this long before forwarding it (0: none)."""
        self._delay = max(0.0, seconds)

    def close(self) -> None:
        self._closed = True
        self.cut()
        self._flowing.set()
        self._srv.close()
        self._thread.join(2.0)

    # ---- plumbing -----------------------------------------------------------------------
    def _accept(self) -> None:
        while not self._closed:
            try:
                conn, _ = self._srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                cut = self._cut or self._closed
            if cut:
                self.refused += 1
                _close(conn, reset=True)
                continue
            try:
                up = socket.create_connection(self.upstream, timeout=2.0)
            except OSError:
                _close(conn, reset=True)
                continue
            up.settimeout(None)
            for s in (conn, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._pairs.append((conn, up))
            for src, dst in ((conn, up), (up, conn)):
                threading.Thread(
                    target=self._pump, args=(src, dst), name="relay-pump", daemon=True
                ).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                self._flowing.wait()
                data = src.recv(65536)
                if not data:
                    break
                got = time.monotonic()
                self._flowing.wait()  # a stall that began meanwhile holds this chunk too
                if self._delay > 0:
                    time.sleep(max(0.0, got + self._delay - time.monotonic()))
                if self._rate > 0:
                    time.sleep(len(data) / self._rate)
                self._flowing.wait()
                dst.sendall(data)
                self.forwarded += len(data)
        except OSError:
            pass
        finally:
            _close(src, reset=False)
            _close(dst, reset=False)
            with self._lock:
                self._pairs = [p for p in self._pairs if src not in p]


def _close(s: socket.socket, reset: bool) -> None:
    with contextlib.suppress(OSError):
        if reset:  # RST, as a vanished peer's stack would eventually answer
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        s.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        s.close()


class Daemon:
    """One fleet daemon (``python -m <module> --config <config>``) as a real process."""

    def __init__(self, name: str, module: str, config: Path, log: Path) -> None:
        self.name, self.module, self.config, self.log = name, module, config, log
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0
        self.kills = 0  # SIGKILLs this object sent (deaths it did not cause are others)
        self.rss_mb_start: float | None = None

    def start(self) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env.pop("NOTIFY_SOCKET", None)
        with self.log.open("ab") as out:  # the child keeps its own copy of the descriptor
            self.proc = subprocess.Popen(
                [sys.executable, "-m", self.module, "--config", str(self.config)],
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
            )
        self.starts += 1

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def died(self) -> bool:
        """Exited although nobody killed or stopped it."""
        return self.proc is not None and self.proc.poll() is not None

    def kill9(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10.0)
            self.kills += 1
        self.proc = None

    def restart(self) -> None:
        self.kill9()
        self.start()

    def rss_mb(self) -> float | None:
        if self.proc is None:
            return None
        u = proc_usage(self.proc.pid)
        return None if u is None else u.rss_mb

    def stop(self, timeout: float = 15.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout``; the exit code (None: was not running)."""
        p, self.proc = self.proc, None
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:
            return p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            return p.wait(5.0)


class SmallDisk:
    """A tmpfs of ``size_kb`` mounted on ``path`` (root only): fill() makes every write
    there fail with ENOSPC until free(); read_only() / writable() remount it."""

    def __init__(self, path: Path, size_kb: int = 4096) -> None:
        if os.geteuid() != 0:
            raise PermissionError("mounting a tmpfs needs root")
        self.path = path
        path.mkdir(parents=True, exist_ok=True)
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size_kb}k,mode=0755", "tmpfs", str(path)],
            check=True,
        )
        self._filler = path / ".chaos-filler"

    def fill(self) -> int:
        """Write a filler file until the disk is full; returns its size in bytes."""
        n = 0
        with self._filler.open("ab", buffering=0) as f:
            for block in (b"\0" * 65536, b"\0" * 512):  # then the last partial block
                with contextlib.suppress(OSError):
                    while True:
                        n += f.write(block) or 0
        return n

    def free(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self._filler.unlink()

    def read_only(self) -> None:
        subprocess.run(["mount", "-o", "remount,ro", str(self.path)], check=True)

    def writable(self) -> None:
        subprocess.run(["mount", "-o", "remount,rw", str(self.path)], check=True)

    def close(self) -> None:
        """Unmount (lazily: a daemon may still hold a file open)."""
        subprocess.run(["umount", "-l", str(self.path)], check=False)


def error_lines(log: Path) -> list[str]:
    """The lines of a daemon's log at ERROR or CRITICAL (and tracebacks' first lines)."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return []
    out = []
    for line in text.splitlines():
        parts = line.split(maxsplit=3)  # "date time LEVEL ..." (protocol.daemon's format)
        if line.startswith("Traceback") or (len(parts) > 2 and parts[2] in ("ERROR", "CRITICAL")):
            out.append(line)
    return out
