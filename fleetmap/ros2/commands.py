"""``fleetmap ros2 | record | replay``: the fleet in ROS 2, in a rosbag, and back.

    fleetmap ros2 --zenoh-config ros2-gateway.json5 --ros-connect tcp/127.0.0.1:7447
    fleetmap ros2 --bridge-keys --namespace fleet --ros-connect tcp/desktop:7447
    fleetmap record mission1 --duration 600
    fleetmap replay mission1 --connect tcp/127.0.0.1:7448 --robots-only

``fleetmap ros2`` holds two zenoh sessions: a client of the fleet's router (its own identity
and ACL role ``ros2``, see ``fleetmap acl --ros2``) and a client of the ROS side's router
(zenoh-bridge-ros2dds or rmw_zenohd), so the two networks never merge.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

from fleetmap.client import add_connection_arguments, connect, keys_from
from fleetmap.devtools.progress import Progress
from fleetmap.ros2.bag import BagError, BagWriter, read_bag
from fleetmap.ros2.gateway import Gateway, Recorder
from fleetmap.ros2.mcap import McapMessage
from fleetmap.ros2.msgs import DISTROS
from fleetmap.ros2.replayer import Replayer
from fleetmap.ros2.rosside import BridgePublisher, RmwPublisher, RosPublisher
from fleetmap.ros2.tap import FleetTap
from protocol.daemon import stop_on_signals
from protocol.errors import ProtocolError
from protocol.keys import DEFAULT_PREFIX, Keys, RosKeys
from protocol.session import SessionError, ZenohSettings, close_quietly, open_session

__all__ = ["RecordCommand", "ReplayCommand", "Ros2Command"]

DEFAULT_ROS_ENDPOINT = "tcp/127.0.0.1:7447"


def _fail(cmd: str, message: str, code: int = 1) -> int:
    print(f"fleetmap {cmd}: {message}", file=sys.stderr)
    return code


def _distro(value: str) -> str:
    if value not in DISTROS:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(DISTROS)}")
    return value


def _env_domain() -> int:
    value = os.environ.get("ROS_DOMAIN_ID", "").strip()
    try:
        return int(value) if value else 0
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID={value!r} is not a number") from None


class Ros2Command:
    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        add_connection_arguments(p)
        p.add_argument(
            "--ros-connect",
            action="append",
            metavar="ENDPOINT",
            help=f"the ROS side's zenoh router: zenoh-bridge-ros2dds or rmw_zenohd "
            f"(default {DEFAULT_ROS_ENDPOINT}); repeatable",
        )
        p.add_argument("--ros-zenoh-config", metavar="FILE", help="zenoh json5 for the ROS side")
        p.add_argument(
            "--bridge-keys",
            action="store_true",
            help="zenoh-bridge-ros2dds key layout (default: rmw_zenoh's)",
        )
        p.add_argument("--namespace", default="", help="ROS namespace of every topic (/lab)")
        p.add_argument(
            "--domain",
            type=int,
            help="ROS_DOMAIN_ID for rmw_zenoh keys (default $ROS_DOMAIN_ID or 0)",
        )
        p.add_argument(
            "--distro",
            type=_distro,
            default="jazzy",
            help=f"ROS 2 distro of the type hashes in rmw_zenoh keys ({', '.join(DISTROS)})",
        )
        p.add_argument("--robot-maps", action="store_true", help="also each robot's own map")
        p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds")

    @staticmethod
    def run(args: argparse.Namespace, stop: threading.Event | None = None) -> int:
        stop = stop or threading.Event()
        try:
            domain = args.domain if args.domain is not None else _env_domain()
            keys, names = keys_from(args), RosKeys(args.namespace, domain)
        except (ProtocolError, ValueError) as e:
            return _fail("ros2", str(e), 2)
        eps = tuple(args.ros_connect or ()) or (
            None if args.ros_zenoh_config else (DEFAULT_ROS_ENDPOINT,)
        )
        ros_settings = ZenohSettings(
            config_file=args.ros_zenoh_config,
            mode=None if args.ros_zenoh_config else "client",
            connect=eps,
            overrides={"connect/timeout_ms": 3000, "connect/exit_on_failure": True},
        )
        try:
            fleet = connect(args)
        except SessionError as e:
            return _fail("ros2", str(e))
        try:
            ros = open_session(ros_settings)
        except (SessionError, ProtocolError) as e:
            close_quietly(fleet)
            return _fail("ros2", f"cannot reach the ROS side at {', '.join(eps or ())}: {e}")
        tap: FleetTap | None = None
        pub: RosPublisher | None = None
        try:
            tap = FleetTap(fleet, keys, robot_maps=args.robot_maps)
            pub = (
                BridgePublisher(ros, names)
                if args.bridge_keys
                else RmwPublisher(ros, names, args.distro)
            )
            gw = Gateway(tap, pub)
            layout = "zenoh-bridge-ros2dds" if args.bridge_keys else f"rmw_zenoh ({args.distro})"
            print(f"fleetmap ros2: fleet {keys.prefix} -> ROS 2 via {layout}", file=sys.stderr)
            with stop_on_signals(stop):
                gw.run(stop, args.duration)
            print(f"fleetmap ros2: published {dict(gw.counters)}", file=sys.stderr)
        finally:
            if pub is not None:
                pub.close()
            if tap is not None:
                tap.close()
            close_quietly(ros)
            close_quietly(fleet)
        return 0


class RecordCommand:
    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("out", type=Path, help="the rosbag2 directory to create")
        add_connection_arguments(p)
        p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds")
        p.add_argument(
            "--distro", type=_distro, default="jazzy", help="ROS 2 distro named in the bag"
        )

    @staticmethod
    def run(args: argparse.Namespace, stop: threading.Event | None = None) -> int:
        stop = stop or threading.Event()
        keys = keys_from(args)
        out: Path = args.out
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            return _fail("record", f"{out}: already exists and is not an empty directory", 2)
        try:
            session = connect(args)
        except SessionError as e:
            return _fail("record", str(e))
        try:
            bag = BagWriter(out, args.distro)
        except BagError as e:
            close_quietly(session)
            return _fail("record", str(e), 2)
        tap = FleetTap(session, keys, everything=True)
        try:
            rec = Recorder(tap, bag)
            print(f"fleetmap record: {keys.everything()} -> {args.out}", file=sys.stderr)
            with stop_on_signals(stop):
                rec.run(stop, args.duration)
        finally:
            tap.close()
            close_quietly(session)
            bag.close()
        print(
            f"fleetmap record: {bag.raw_count} fleet samples, ROS topics {bag.topic_counts()}",
            file=sys.stderr,
        )
        png = out / "global_map.png"
        if rec.write_png(png):
            print(f"fleetmap record: last global map -> {png}", file=sys.stderr)
        return 0


class ReplayCommand:
    @staticmethod
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("bag", type=Path, help="a directory fleetmap record wrote")
        add_connection_arguments(p)
        p.add_argument(
            "--recorded-prefix",
            default=DEFAULT_PREFIX,
            help="the key prefix the recording was made with (default fleet)",
        )
        p.add_argument("--rate", type=float, default=1.0, help="speed factor; 0 = no pauses")
        p.add_argument(
            "--robots-only",
            action="store_true",
            help="replay only robot streams (for rerunning a merge server on a mission)",
        )

    @staticmethod
    def run(args: argparse.Namespace, stop: threading.Event | None = None) -> int:
        stop = stop or threading.Event()
        try:
            recorded, target = Keys(args.recorded_prefix), keys_from(args)
            messages = list(read_bag(args.bag, partial=True))
        except (BagError, ProtocolError) as e:
            return _fail("replay", str(e), 2)
        try:
            session = connect(args)
        except SessionError as e:
            return _fail("replay", str(e))
        rp = Replayer(session, recorded, target, args.rate, args.robots_only)
        try:
            with stop_on_signals(stop), Progress(len(messages), "replay") as bar:

                def counted() -> Iterator[McapMessage]:
                    for m in messages:
                        bar.update(1)
                        yield m

                sent = rp.replay(counted(), stop)
        finally:
            rp.close()
            close_quietly(session)
        print(f"fleetmap replay: {sent} samples published {dict(rp.counters)}", file=sys.stderr)
        return 0
