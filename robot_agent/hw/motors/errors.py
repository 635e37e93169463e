"""Errors of the motor backends."""

from __future__ import annotations

from robot_agent.errors import AgentError

__all__ = ["MotorError", "MotorSetupError"]


class MotorError(AgentError):
    """A motor backend failed (a GPIO write, a closed driver); the drive latches a fault."""


class MotorSetupError(MotorError):
    """The motors cannot start: missing library, unknown chip, wrong/duplicate/busy pin.

    Raised at start-up (constructor), never at the first command; the message names the
    config key (``[motors.gpio] pwm_pins[1]``) and the pin."""
