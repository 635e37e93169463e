"""CPU time and memory of a process from /proc (Linux), for reports and benchmarks."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ProcUsage", "proc_usage"]

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


@dataclass(frozen=True)
class ProcUsage:
    cpu_s: float  # user + system CPU seconds so far
    rss_mb: float  # resident set size now
    peak_rss_mb: float  # high-water mark


def proc_usage(pid: int) -> ProcUsage | None:
    """The usage of ``pid`` now, or None when it is gone or /proc is not there."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / _TICK  # utime, stime (fields 14, 15)
    mem = {k: v for k, _, v in (line.partition(":") for line in status.splitlines())}

    def kb(name: str) -> float:
        parts = mem.get(name, "0 kB").split()
        return float(parts[0]) / 1024.0 if parts else 0.0

    return ProcUsage(cpu, kb("VmRSS"), kb("VmHWM"))
