"""server.toml: one frozen dataclass per table, loaded strictly (errors name file and key).

Defaults -> file -> CLI flags. By default the server's zenoh session is itself the router
that robots connect to (mode router, listening on tcp/0.0.0.0:7447).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from merge_server.exploration.frontiers import MIN_GAIN
from merge_server.merging.config import MergeConfig
from protocol import tomlconfig
from protocol.keys import DEFAULT_PREFIX, validate_prefix, validate_robot_id
from protocol.session import ZenohSettings

__all__ = ["ServerConfig", "load_config"]


@dataclass(frozen=True)
class ServerSection:
    """[server]: identity of the fleet, where state lives, the loop rate."""

    prefix: str = DEFAULT_PREFIX
    reference: str = ""  # robot whose map frame is the fleet frame; "" = the first robot
    state_dir: str = "/var/lib/fleetmap"
    save_interval_s: float = 10.0
    output_dir: str = ""  # global map PGM/YAML/PNG on request and shutdown ("" = state_dir)
    loop_hz: float = 20.0

    def validate(self) -> None:
        validate_prefix(self.prefix)
        if self.reference:
            validate_robot_id(self.reference)
        if not self.state_dir:
            raise ValueError("state_dir must not be empty")
        if not self.save_interval_s > 0:
            raise ValueError("save_interval_s must be > 0")
        if not 1.0 <= self.loop_hz <= 200.0:
            raise ValueError("loop_hz must be within 1..200")

    @property
    def output_path(self) -> Path:
        return Path(self.output_dir or self.state_dir)


@dataclass(frozen=True)
class MergingSection:
    """``[merging]``: when to re-estimate, plus the engine's tuning."""

    interval_s: float = 0.5  # at most one merge (fuse, maybe re-estimate) per interval
    min_new_cells: int = 200  # merge a robot's map again after this many newly known cells
    reestimate_growth: float = 0.25  # re-estimate a placed robot's transform when its known
    # area grew by this fraction since the last estimate ...
    reestimate_interval_s: float = 10.0  # ... or this long after it (with new cells);
    # between estimates its newer maps are fused at the kept transform
    reverify_interval_s: float = 5.0  # a placed robot's fused-only map has its kept
    # transform re-verified this often (the engine re-estimates the pair when it no longer
    # passes), and a placed map that changed without growing (walls moved: its frame turned)
    # is merged this often anyway
    max_estimates: int = 1  # robots (re-)estimated per merge, unplaced and longest waiting
    # first; each costs a pair estimate against every other robot, so this bounds a merge's
    # time (and the global map's latency) as the fleet grows
    estimate_share: float = 0.5  # at most this share of the merge worker's time goes to
    # estimating merges (a robot never estimated yet is not held back); fuse-only merges
    # keep the global map current in between
    snapshot_retry_s: float = 2.0
    graph_budget: int = 4  # robots' new submaps matched per merge by the fleet graph (each
    # against the robots whose placed maps it can overlap, every robot while unplaced); the
    # rest wait for the next merge
    graph_grace_s: float = 30.0  # a robot publishing submaps is left to the fleet graph;
    # not placed by it this long after its first submap, whole-map placement is its fallback
    # known initial poses: {r2 = [x, y, theta]} is r2's map frame in the reference's (m, rad)
    initial_poses: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    engine: MergeConfig = field(default_factory=MergeConfig)

    def validate(self) -> None:
        if not self.interval_s > 0:
            raise ValueError("interval_s must be > 0")
        if self.min_new_cells < 0:
            raise ValueError("min_new_cells must be >= 0")
        if not self.reestimate_growth >= 0:
            raise ValueError("reestimate_growth must be >= 0")
        if not self.reestimate_interval_s > 0:
            raise ValueError("reestimate_interval_s must be > 0")
        if not self.reverify_interval_s > 0:
            raise ValueError("reverify_interval_s must be > 0")
        if self.max_estimates < 1:
            raise ValueError("max_estimates must be >= 1")
        if not self.graph_grace_s >= 0:
            raise ValueError("graph_grace_s must be >= 0")
        if self.graph_budget < 1:
            raise ValueError("graph_budget must be >= 1")
        if not 0.0 < self.estimate_share <= 1.0:
            raise ValueError("estimate_share must be in (0, 1]")
        for rid, pose in self.initial_poses.items():
            validate_robot_id(rid)
            if not all(math.isfinite(v) for v in pose):
                raise ValueError(f"initial_poses.{rid} must be finite [x, y, theta]")


@dataclass(frozen=True)
class PublishSection:
    """[publish]: how the global map and the fleet's transforms and status go out."""

    compression: str = "zlib"
    level: int = 6
    transform_hz: float = 1.0
    status_hz: float = 1.0

    def validate(self) -> None:
        if self.compression not in ("none", "zlib", "lzma"):
            raise ValueError("compression must be none, zlib or lzma")
        if not 0 <= self.level <= 9:
            raise ValueError("level must be within 0..9")
        if not (0 < self.transform_hz <= 50 and 0 < self.status_hz <= 50):
            raise ValueError("transform_hz and status_hz must be within (0, 50]")


@dataclass(frozen=True)
class ExploreSection:
    """[explore]: coordinated frontier exploration (``fleetmap explore start``)."""

    autostart: bool = False  # coordinate every robot from the moment it appears
    period_s: float = 2.0  # goals are re-assigned this often
    sensor_range: float = 8.0  # m, for a frontier's information gain (tuned, bookstore seeds 1-2)
    cost_weight: float = 1.0  # m^2 of gain a metre of path is worth
    discount_radius: float = 3.0  # m: only for frontiers without a view (see assignment)
    foreign_cost: float = 3.0  # a path step outside the robot's territory costs 1 + this; 0: off
    min_gain: float = MIN_GAIN  # m^2 of unknown a frontier must reveal to be worth a trip

    def validate(self) -> None:
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if name in ("foreign_cost", "min_gain"):
                if not v >= 0:
                    raise ValueError(f"{name} must be >= 0")
            elif not isinstance(v, bool) and not v > 0:
                raise ValueError(f"{name} must be > 0")


DEFAULT_LISTEN = ("tcp/0.0.0.0:7447",)


@dataclass(frozen=True)
class ServerConfig:
    server: ServerSection = field(default_factory=ServerSection)
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)

    @property
    def zenoh_settings(self) -> ZenohSettings:
        """Without a json5 file the server is the router, listening on tcp/0.0.0.0:7447."""
        return self.zenoh.with_defaults(mode="router", listen=DEFAULT_LISTEN)

    merging: MergingSection = field(default_factory=MergingSection)
    publish: PublishSection = field(default_factory=PublishSection)
    explore: ExploreSection = field(default_factory=ExploreSection)


def load_config(
    path: str | Path | None, overrides: dict[str, dict[str, Any]] | None = None
) -> ServerConfig:
    """Read server.toml (None: defaults only); raises ConfigError naming file and key."""
    return tomlconfig.load(ServerConfig, path, overrides)
