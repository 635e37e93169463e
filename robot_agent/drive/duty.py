"""Wheel rate -> signed PWM duty, open loop, with a per-motor deadband.

``duty = rate / max_wheel_rate`` (full duty turns the wheel at ``max_wheel_rate``). A DC
motor does not turn below its static-friction duty, so a non-zero command is mapped onto
``[deadband_i, 1]``: ``duty = sign * (deadband_i + (1 - deadband_i) * |rate| / max)``.
Magnitudes below :data:`ZERO_DUTY` are output as exactly 0, so a stopped wheel is never
fed the deadband duty. Pure numpy, no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["ZERO_DUTY", "duties_from_rates"]

ZERO_DUTY = 1e-3  # |rate| / max below this is "stopped"


def duties_from_rates(
    rates: NDArray[np.float64], max_rate: float, deadband: Sequence[float]
) -> NDArray[np.float64]:
    """Signed duties in [-1, 1], one per wheel."""
    r = np.asarray(rates, dtype=np.float64)
    band = np.asarray(deadband, dtype=np.float64)
    if band.shape != r.shape:
        raise ValueError(f"deadband has {band.size} values for {r.size} wheels")
    frac = np.clip(r / max_rate, -1.0, 1.0)
    mag = np.abs(frac)
    out = np.sign(frac) * (band + (1.0 - band) * mag)
    out[mag < ZERO_DUTY] = 0.0
    return out
