"""Motor backends by name, and the pieces that put the motors at zero on every exit path.

The agent (and ``fleetmap motors``) build the configured backend with :func:`make_motors`
and hand it to an ExitStack through :func:`motor_guard`, entered *after* the zenoh session
so that it is torn down *before* it::

    with ExitStack() as stack:
        session = stack.enter_context(...)
        motors = stack.enter_context(motor_guard(make_motors(cfg.motors, n_wheels=3,
                                                             max_wheel_rate=25.0, sim_base=b)))
        drive = stack.enter_context(DriveTrain(controller, motors, shutdown=stop))

A normal exit, an exception or SIGTERM turned into a stop event (protocol.daemon.
stop_on_signals) all leave through the guard. A process that is killed outright cannot run
any of this: see deploy/wiring.md for the heartbeat-gated enable that covers that case.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from robot_agent.hw.interfaces import MotorDriver, WheelBase
from robot_agent.hw.motors.config import MotorsConfig
from robot_agent.hw.motors.errors import MotorSetupError
from robot_agent.hw.motors.gpio import GpioMotors
from robot_agent.hw.motors.sim import SimMotors

__all__ = ["BACKENDS", "make_motors", "motor_guard", "stop_quietly"]

log = logging.getLogger(__name__)

Factory = Callable[[MotorsConfig, int, float, WheelBase | None, Any], MotorDriver]


def _gpio(
    cfg: MotorsConfig, n_wheels: int, max_wheel_rate: float, base: WheelBase | None, lib: Any
) -> MotorDriver:
    return GpioMotors(cfg.gpio, n_wheels, lib=lib)


def _sim(
    cfg: MotorsConfig, n_wheels: int, max_wheel_rate: float, base: WheelBase | None, lib: Any
) -> MotorDriver:
    if base is None:
        raise MotorSetupError(
            "[motors] backend = 'sim' drives the simulated base, but none was given "
            "(it is built by the simulator; on a real robot use backend = 'gpio')"
        )
    return SimMotors(base, n_wheels, max_wheel_rate)


BACKENDS: dict[str, Factory] = {"gpio": _gpio, "sim": _sim}  # keys == MOTOR_BACKENDS


def make_motors(
    cfg: MotorsConfig,
    *,
    n_wheels: int,
    max_wheel_rate: float,
    sim_base: WheelBase | None = None,
    gpio_lib: Any = None,
) -> MotorDriver:
    """Build the backend named by ``cfg.backend``; raises :class:`MotorSetupError` (naming
    the key and the pin) if it cannot start. ``gpio_lib`` replaces the lgpio module."""
    factory = BACKENDS.get(cfg.backend)
    if factory is None:
        raise MotorSetupError(
            f"[motors] backend = {cfg.backend!r} is unknown; known: {sorted(BACKENDS)}"
        )
    return factory(cfg, n_wheels, max_wheel_rate, sim_base, gpio_lib)


def stop_quietly(motors: MotorDriver) -> None:
    """Zero and release the motors; every failure is logged, none is raised (this runs
    while something else may already be going wrong)."""
    try:
        motors.stop()
    except Exception:
        log.exception("stopping the motors failed; closing them anyway")
    try:
        motors.close()
    except Exception:
        log.exception("closing the motors failed")


@contextmanager
def motor_guard(motors: MotorDriver) -> Iterator[MotorDriver]:
    """``with motor_guard(m):`` the motors are stopped and closed when the block ends,
    whether it returns, raises, or is left through KeyboardInterrupt/SystemExit."""
    try:
        yield motors
    finally:
        stop_quietly(motors)
