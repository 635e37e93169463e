"""deploy/config/*.toml: every option with its default, generated from the config
dataclasses (so they cannot drift), loadable, and equal to the built-in defaults."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import pytest

from fleetmap.cli import main
from fleetmap.config_cmd import example
from merge_server.config import ServerConfig
from merge_server.config import load_config as load_server
from protocol.errors import ConfigError
from robot_agent.__main__ import main as agent_main
from robot_agent.config import AgentConfig
from robot_agent.config import load_config as load_robot

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "config"
CASES = [("robot", AgentConfig(), load_robot), ("server", ServerConfig(), load_server)]


def leaf_keys(obj: Any, prefix: str = "") -> set[str]:
    out = set()
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out |= leaf_keys(v, f"{prefix}{f.name}.")
        else:
            out.add(f"{prefix}{f.name}")
    return out


@pytest.mark.parametrize(("kind", "defaults", "load"), CASES, ids=[c[0] for c in CASES])
def test_shipped_example_is_generated_and_loads_to_the_defaults(
    kind: str, defaults: Any, load: Any, tmp_path: Path
) -> None:
    path = DEPLOY / f"{kind}.toml"
    assert path.read_text() == example(kind), (
        f"{path} is out of date: run `fleetmap config example {kind} > {path}`"
    )
    if kind == "robot":  # the hardware is a choice the file must make (never sim by default)
        with pytest.raises(ConfigError, match=r"\[lidar\] driver and \[motors\] backend not set"):
            load(path)
        chosen = tmp_path / "robot.toml"
        chosen.write_text(
            path.read_text()
            .replace("# driver =   # REQUIRED", 'driver = "sim"  # REQUIRED')
            .replace("# backend =   # REQUIRED", 'backend = "sim"  # REQUIRED')
        )
        path = chosen
    assert load(path) == defaults


def test_an_unedited_robot_toml_names_the_keys_to_set(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text((DEPLOY / "robot.toml").read_text())
    assert agent_main(["--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    for key in ("[lidar] driver", "[motors] backend", "[motors.gpio]", "[robot] id", "[zenoh]"):
        assert key in err, key
    # one of the two chosen is not enough; both (sim.toml) is a simulated robot
    cfg.write_text('[lidar]\ndriver = "rplidar"\n')
    with pytest.raises(ConfigError, match=r"\[motors\] backend not set"):
        load_robot(cfg)
    sim = load_robot(DEPLOY / "sim.toml")
    assert (sim.lidar.driver, sim.motors.backend, sim.robot.id) == ("sim", "sim", "sim1")
    assert load_robot(None).lidar.driver == "sim"  # no file at all: the built-in simulation


@pytest.mark.parametrize(("kind", "defaults", "load"), CASES, ids=[c[0] for c in CASES])
def test_every_option_is_in_the_example(kind: str, defaults: Any, load: Any) -> None:
    text = (DEPLOY / f"{kind}.toml").read_text()
    table = ""
    present = set()
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("[") and s.endswith("]"):
            table = s[1:-1] + "."
        elif "=" in s:
            key = s.lstrip("# ").split("=", 1)[0].strip()
            present.add(f"{table}{key}")
    assert leaf_keys(defaults) - present == set()
    tomllib.loads(text)  # and it is valid TOML


def test_config_check_reports_errors_and_effective_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = tmp_path / "robot.toml"
    good.write_text('[robot]\nid = "r7"\n[lidar]\ndriver = "sim"\n[motors]\nbackend = "sim"\n')
    assert main(["config", "check", "robot", str(good)]) == 0
    assert '"id": "r7"' in capsys.readouterr().out
    good.write_text(good.read_text() + "[drive]\nmax_wheel_rate = -3\n")
    assert main(["config", "check", "robot", str(good)]) == 2
    err = capsys.readouterr().err
    assert "robot.toml" in err and "[drive]" in err and "max_wheel_rate" in err
