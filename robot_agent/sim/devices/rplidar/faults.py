"""Faults the emulated device can inject: the fault table of the hardware notes (5.3).

Rates are per byte of measurement data; ``*_every`` counts packets (or revolutions). One-shot
faults that happen at a moment (unplug, motor stall, output stall) are methods of the device
and of :class:`~robot_agent.sim.devices.rplidar.emulated.EmulatedRPLidar`, scheduled with ``at()``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Faults"]


@dataclass
class Faults:
    seed: int = 0
    stale_stream: bool = False  # already scanning when the host opens the port
    garbage_before_descriptor: int = 0  # noise bytes (with A5 not followed by 5A) first
    insert_rate: float = 0.0
    delete_rate: float = 0.0
    flip_rate: float = 0.0
    flip_mask: int = 0xFF  # bits that may flip (0x03: S/S̄ of standard nodes, ...)
    flip_offsets: tuple[int, ...] = ()  # byte offsets within a packet that may flip (all)
    descriptor_type: int | None = None  # answer type sent instead of the mode's
    descriptor_length: int | None = None
    descriptor_send_mode: int | None = None
    descriptor_faults: int = 1 << 30  # how many scan starts get the overrides above
    truncate_descriptors: int = 0  # scan starts that send 4 descriptor bytes, then nothing
    spin_up_s: float | None = None  # motor settling time before the first sample
    health_status: int = 0  # 0 Good, 1 Warning, 2 Error (protection stop)
    health_code: int = 0
    health_clears_on_reset: bool = True
    reset_s: float | None = None  # deaf time after RESET (and power-on)
    deaf_after_stop_s: float = 0.001  # requests sooner than this after STOP are lost
    ignore_commands: frozenset[int] = field(default_factory=frozenset)  # old firmware
    capsule_s_every: int = 0  # S bit set mid-stream ("rotation unstable")
    angle_jump_every: int = 0  # one capsule's start angle off by 30°
    angle_back_every: int = 0  # one capsule's start angle 5° behind its predecessor
    duplicate_every: int = 0  # a capsule sent twice
    zero_revolution_every: int = 0  # every Nth revolution has no returns at all
    extra_start_every: int = 0  # standard nodes: an S flag on a mid-revolution node
