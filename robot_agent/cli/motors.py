"""``fleetmap motors``: check the motor pins, calibrate wheel polarity, switch motors off.

Reads the ``[drive]`` and ``[motors]`` tables of robot.toml (other tables are ignored) and
drives the ``gpio`` backend; ``--fake-gpio`` runs the same code on the fake chip and prints
the pins, to try a config without a Pi. Actions (deploy/wiring.md has the procedure):

  pins            claim every pin, show what it does, release it (a start-up check)
  spin WHEEL      turn one wheel in its positive direction (robot on blocks)
  twist VX VY WZ  drive the base through the controller (limits, watchdog, ramps)
  off             drive every motor pin low and release it (systemd ExecStopPost); on a
                  robot without GPIO motors (backend "sim") a quiet no-op

Exit codes: 0 done, 1 the motors failed, 2 bad config or arguments.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field

from protocol.errors import ConfigError
from protocol.tomlconfig import parse
from robot_agent.drive.config import DriveConfig
from robot_agent.drive.controller import DriveController
from robot_agent.drive.kinematics import Twist
from robot_agent.drivetrain import DriveTrain
from robot_agent.hw.motors.config import MotorsConfig
from robot_agent.hw.motors.errors import MotorError
from robot_agent.hw.motors.gpio import GpioMotors
from robot_agent.hw.motors.registry import motor_guard
from robot_agent.sim.devices.fake_gpio import FakeLgpio

__all__ = ["add_arguments", "run"]


@dataclass(frozen=True)
class DriveTables:
    """The two tables of robot.toml this command needs."""

    drive: DriveConfig = field(default_factory=DriveConfig)
    motors: MotorsConfig = field(default_factory=MotorsConfig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="robot.toml with [drive] and [motors.gpio]")
    p.add_argument("--fake-gpio", action="store_true", help="use the fake chip, print the pins")
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    sub.add_parser("pins", help="claim every motor pin, show its role, release it")
    spin = sub.add_parser("spin", help="turn one wheel in its positive direction")
    spin.add_argument("wheel", type=int, help="wheel number, 1 = first of wheel_angles_deg")
    spin.add_argument("--duty", type=float, default=0.3, help="duty in (0, 1] (default 0.3)")
    spin.add_argument("--seconds", type=float, default=2.0, help="how long (default 2)")
    twist = sub.add_parser("twist", help="drive the base with a body twist")
    twist.add_argument("vx", type=float, help="m/s forward")
    twist.add_argument("vy", type=float, help="m/s to the left")
    twist.add_argument("wz", type=float, help="rad/s counter-clockwise")
    twist.add_argument("--seconds", type=float, default=2.0, help="how long (default 2)")
    sub.add_parser("off", help="drive every motor pin low and release it")


def load_tables(path: str) -> DriveTables:
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError as e:
        raise ConfigError("config file not found", path=path) from e
    except OSError as e:
        raise ConfigError(f"cannot read config file: {e}", path=path) from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML: {e}", path=path) from e
    wanted = {k: v for k, v in data.items() if k in ("drive", "motors")}
    return parse(DriveTables, wanted, source=path)


def say(text: str = "") -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_tables(args.config)
        if args.action == "off" and cfg.motors.backend != "gpio" and not args.fake_gpio:
            return 0  # no GPIO motors to switch off (sim): the unit's ExecStopPost is a no-op
        _check_args(args, cfg)
    except (ConfigError, ValueError) as e:
        sys.stderr.write(f"fleetmap motors: {e}\n")
        return 2
    chip = FakeLgpio(chip=cfg.motors.gpio.chip) if args.fake_gpio else None
    try:
        motors = GpioMotors(cfg.motors.gpio, cfg.drive.n_wheels, lib=chip)
    except MotorError as e:
        sys.stderr.write(f"fleetmap motors: {args.config}: {e}\n")
        return 2
    try:
        with motor_guard(motors):
            ACTIONS[args.action](args, cfg, motors)
    except MotorError as e:
        sys.stderr.write(f"fleetmap motors: {e}\n")
        return 1
    finally:
        if chip is not None:
            _print_fake_pins(chip, cfg)
    return 0


def _check_args(args: argparse.Namespace, cfg: DriveTables) -> None:
    if cfg.motors.backend != "gpio" and not args.fake_gpio:
        raise ValueError(
            f"{args.config}: [motors] backend is {cfg.motors.backend!r}, so there are no "
            "motors to drive; set backend = 'gpio' (or try the pins with --fake-gpio)"
        )
    if args.action == "spin":
        if not 1 <= args.wheel <= cfg.drive.n_wheels:
            raise ValueError(f"wheel must be 1..{cfg.drive.n_wheels}, got {args.wheel}")
        if not 0 < args.duty <= 1:
            raise ValueError(f"--duty must be in (0, 1], got {args.duty}")
    if args.action in ("spin", "twist") and not 0 < args.seconds <= 30:
        raise ValueError(f"--seconds must be in (0, 30], got {args.seconds}")
    if args.action == "twist":
        d = cfg.drive
        lin, ang = d.max_linear_speed, d.max_angular_speed
        values = (args.vx, args.vy, args.wz)
        if not all(math.isfinite(v) for v in values) or not (
            abs(args.vx) <= lin and abs(args.vy) <= lin and abs(args.wz) <= ang
        ):
            raise ValueError(
                f"twist {args.vx:g} {args.vy:g} {args.wz:g} is beyond [drive] "
                f"max_linear_speed = {lin:g} m/s / max_angular_speed = {ang:g} rad/s"
            )


def _pins(cfg: DriveTables) -> None:
    g = cfg.motors.gpio
    say(f"gpiochip{g.chip}, wiring {g.wiring}, PWM {g.pwm_frequency:g} Hz")
    for i, angle in enumerate(cfg.drive.wheel_angles_deg):
        roles = [
            f"{key.removesuffix('_pins')}={pins[i]}"
            for key in ("pwm_pins", "dir_pins", "dir_inv_pins", "in1_pins", "in2_pins")
            if (pins := getattr(g, key))
        ]
        sign = cfg.drive.wheel_signs[i]
        say(f"  wheel {i + 1} at {angle:g} deg, sign {sign:+d}: {' '.join(roles)}")
    for key in ("enable_pin", "heartbeat_pin"):
        if (pin := getattr(g, key)) is not None:
            say(f"  {key.removesuffix('_pin')}={pin}")


def _do_pins(args: argparse.Namespace, cfg: DriveTables, motors: GpioMotors) -> None:
    _pins(cfg)
    say("every pin claimed as an output (low) and released again: the wiring config is usable")


def _do_off(args: argparse.Namespace, cfg: DriveTables, motors: GpioMotors) -> None:
    say("every motor pin driven low and released")


def _do_spin(args: argparse.Namespace, cfg: DriveTables, motors: GpioMotors) -> None:
    i = args.wheel - 1
    sign = cfg.drive.wheel_signs[i]
    duties = [0.0] * cfg.drive.n_wheels
    duties[i] = sign * args.duty
    say(
        f"wheel {args.wheel} (at {cfg.drive.wheel_angles_deg[i]:g} deg): duty {duties[i]:+.2f} "
        f"for {args.seconds:g} s. Facing this wheel from outside the robot, its top must move "
        "to your RIGHT (it pushes the robot counter-clockwise); if it moves left, flip its "
        "entry in [drive] wheel_signs."
    )
    _hold(motors, tuple(duties), args.seconds, cfg.drive.control_period)


def _do_twist(args: argparse.Namespace, cfg: DriveTables, motors: GpioMotors) -> None:
    twist = Twist(args.vx, args.vy, args.wz)
    stop = threading.Event()
    with DriveTrain(DriveController(cfg.drive), motors, shutdown=stop) as drive:
        drive.command(twist)
        say(f"driving vx={args.vx:g} m/s vy={args.vy:g} m/s wz={args.wz:g} rad/s")
        drive.start()
        end = time.monotonic() + args.seconds
        while time.monotonic() < end and not stop.wait(0.05):
            drive.command(twist)
        drive.command(Twist())
        settle = time.monotonic() + 2.0
        while any(drive.status().wheel_rates) and time.monotonic() < settle:
            stop.wait(0.02)
        s = drive.status()
    x, y, th = s.odometry
    say(
        f"commanded motion: x={x:+.3f} m y={y:+.3f} m theta={math.degrees(th):+.1f} deg "
        f"(saturated steps {s.counters['saturated_steps']}). If the robot went shorter or "
        "further, scale [drive] max_wheel_rate by commanded / measured."
    )


def _hold(motors: GpioMotors, duties: tuple[float, ...], seconds: float, period: float) -> None:
    stop = threading.Event()
    end = time.monotonic() + seconds
    while time.monotonic() < end and not stop.wait(period):
        motors.set_duty(duties)  # repeated: keeps a heartbeat-gated enable alive
    motors.stop()


def _print_fake_pins(chip: FakeLgpio, cfg: DriveTables) -> None:
    say("fake gpio pins now:")
    roles = {pin: role for role, pin in cfg.motors.gpio.pin_roles()}
    for pin in sorted(roles):
        line = chip.lines.get(pin)
        held = "claimed" if line is not None and line.owner is not None else "released"
        peak = line.peak if line is not None else 0.0
        say(f"  {roles[pin]:<16} GPIO{pin:<3} duty {chip.duty(pin):.2f} (peak {peak:.2f}) {held}")


Action = Callable[[argparse.Namespace, DriveTables, GpioMotors], None]
ACTIONS: dict[str, Action] = {
    "pins": _do_pins,
    "spin": _do_spin,
    "twist": _do_twist,
    "off": _do_off,
}
