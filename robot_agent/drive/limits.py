"""Shaping wheel rates before they reach the motors.

Both limits act on all wheels together, with one factor, so the ratios between the wheels
stay the same: a twist that is too fast is slowed down along its own direction (the robot
still drives the same curve, only slower) and a ramp keeps the direction of its step.
Pure numpy, no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["limit_acceleration", "scale_to_limit"]

Rates = NDArray[np.float64]


def scale_to_limit(rates: Rates, max_rate: float) -> tuple[Rates, float]:
    """Uniform saturation: if some ``|rate|`` exceeds ``max_rate``, divide every rate by
    ``s = max|rate| / max_rate``. Returns the rates and ``s`` (1.0 when nothing changed)."""
    r = np.asarray(rates, dtype=np.float64)
    peak = float(np.max(np.abs(r))) if r.size else 0.0
    if peak <= max_rate:
        return r.copy(), 1.0
    s = peak / max_rate
    return r / s, s


def limit_acceleration(
    target: Rates, current: Rates, max_accel: float, dt: float
) -> tuple[Rates, float]:
    """Step from ``current`` towards ``target`` by at most ``max_accel * dt`` on any wheel.

    The whole step vector is divided by ``k = max|step| / (max_accel * dt)`` when ``k > 1``,
    so the wheels reach their targets together. Returns the new rates and ``k`` (1.0 when the
    target was reached in this step; ``inf`` when ``dt`` is 0 and a step was needed)."""
    t = np.asarray(target, dtype=np.float64)
    c = np.asarray(current, dtype=np.float64)
    step = t - c
    peak = float(np.max(np.abs(step))) if step.size else 0.0
    budget = max_accel * max(dt, 0.0)
    if peak <= budget:
        return t.copy(), 1.0
    if budget <= 0.0:
        return c.copy(), float("inf")
    k = peak / budget
    return c + step / k, k
