"""Drive numbers: control-step cost, and how late the wheels stop after the last command.

    .venv/bin/python benchmarks/drive.py [--trials 200] [--json out.json]

1. Cost of one control step (controller only, and controller + gpio backend on the fake
   lgpio chip), median over many steps, as a fraction of the 20 ms control period.
2. Watchdog stop latency on a fake clock: commands stop at a random phase; how long after
   ``command_timeout`` the PWM pins read zero. Baseline, same run: the same controller
   stepped by the agent's lidar loop (5.5 Hz, an RPLIDAR A1) instead of its own 50 Hz
   thread. Max and median over ``--trials`` phases.
3. Shutdown latency with the real control thread: time from setting the shutdown event
   (what SIGTERM does) to zero duty on the pins, wall clock, median and max.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fleetmap.devtools.progress import progress
from robot_agent.drive.config import DriveConfig
from robot_agent.drive.controller import DriveController
from robot_agent.drive.kinematics import Twist
from robot_agent.drivetrain import DriveTrain
from robot_agent.hw.motors.config import GpioMotorConfig
from robot_agent.hw.motors.gpio import GpioMotors
from robot_agent.sim.devices.fake_gpio import FakeLgpio

PINS = GpioMotorConfig(pwm_pins=(12, 13, 18), dir_pins=(22, 23, 24), heartbeat_pin=26)
TWISTS = [Twist(0.3, 0.1, 0.5), Twist(-0.2, 0.3, -1.0), Twist(0.5, 0.0, 2.0)]


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def step_cost(n: int = 5000) -> dict[str, float]:
    clock = Clock()
    ctl = DriveController(DriveConfig(), clock)
    drive = DriveTrain(DriveController(DriveConfig(), clock), GpioMotors(PINS, 3, lib=FakeLgpio()))
    out: dict[str, list[float]] = {"controller_us": [], "tick_with_gpio_us": []}
    for i in range(n):
        clock.t += 0.02
        tw = TWISTS[(i // 50) % len(TWISTS)]
        ctl.command(tw)
        drive.command(tw)
        t0 = time.perf_counter()
        ctl.step()
        t1 = time.perf_counter()
        drive.tick()
        t2 = time.perf_counter()
        out["controller_us"].append((t1 - t0) * 1e6)
        out["tick_with_gpio_us"].append((t2 - t1) * 1e6)
    drive.close()
    return {k: statistics.median(v) for k, v in out.items()}


def stop_latency(rate_hz: float, phase: float) -> float:
    """Seconds after command_timeout until the PWM pins are zero, stepping at rate_hz."""
    clock = Clock()
    chip = FakeLgpio()
    cfg = DriveConfig()
    drive = DriveTrain(DriveController(cfg, clock), GpioMotors(PINS, 3, lib=chip))
    period = 1.0 / rate_hz
    drive.tick()
    for _ in range(int(2.0 * rate_hz)):  # drive for 2 s, commands at 10 Hz
        clock.t += period
        drive.command(TWISTS[0])
        drive.tick()
    clock.t += phase * period  # the last command arrives between two steps
    drive.command(TWISTS[0])
    last = clock.t
    clock.t -= phase * period
    while any(chip.duty(p) > 0 for p in PINS.pwm_pins):
        clock.t += period
        drive.tick()
    drive.close()
    return clock.t - last - cfg.command_timeout


def shutdown_latency(trials: int) -> list[float]:
    out = []
    for _ in progress(range(trials), label="shutdown"):
        chip = FakeLgpio()
        stop = threading.Event()
        drive = DriveTrain(
            DriveController(DriveConfig()), GpioMotors(PINS, 3, lib=chip), shutdown=stop
        )
        drive.start()
        while not any(chip.duty(p) > 0 for p in PINS.pwm_pins):
            drive.command(TWISTS[0])
            time.sleep(0.005)
        time.sleep(float(np.random.default_rng(len(out)).uniform(0, 0.02)))
        t0 = time.perf_counter()
        stop.set()
        while any(chip.duty(p) > 0 for p in PINS.pwm_pins):
            time.sleep(0.0002)
        out.append(time.perf_counter() - t0)
        drive.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    period = DriveConfig().control_period
    results: dict[str, Any] = {}

    cost = step_cost()
    results["step_cost"] = cost
    print("control step cost (median):")
    for k, v in cost.items():
        print(
            f"  {k:<20} {v:8.1f} us  = {v / (period * 1e6):.2%} of the {period * 1e3:.0f} ms period"
        )

    rng = np.random.default_rng(0)
    phases = rng.uniform(0.0, 1.0, args.trials)
    lat: dict[str, list[float]] = {"own thread 50 Hz": [], "lidar loop 5.5 Hz": []}
    for ph in progress(phases, label="watchdog"):
        lat["own thread 50 Hz"].append(stop_latency(50.0, float(ph)))
        lat["lidar loop 5.5 Hz"].append(stop_latency(5.5, float(ph)))
    print("watchdog: wheels at zero this long after command_timeout (fake clock):")
    for k, v in lat.items():
        print(f"  {k:<20} median {statistics.median(v) * 1e3:6.1f} ms  max {max(v) * 1e3:6.1f} ms")
    ratio = max(lat["lidar loop 5.5 Hz"]) / max(lat["own thread 50 Hz"])
    print(f"  worst case, lidar loop / own thread: {ratio:.1f}x")
    results["watchdog_ms"] = {
        k: {"median": statistics.median(v) * 1e3, "max": max(v) * 1e3} for k, v in lat.items()
    }

    sd = shutdown_latency(max(10, args.trials // 10))
    print(
        f"shutdown event -> zero duty, real thread: median {statistics.median(sd) * 1e3:.1f} ms, "
        f"max {max(sd) * 1e3:.1f} ms (period {period * 1e3:.0f} ms; "
        f"max/period {max(sd) / period:.2f})"
    )
    results["shutdown_ms"] = {"median": statistics.median(sd) * 1e3, "max": max(sd) * 1e3}
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
