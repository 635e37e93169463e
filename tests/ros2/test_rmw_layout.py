"""rmw_zenoh's layout, against fixtures from its own documentation (ros2/rmw_zenoh
docs/design.md, rolling, 2025: the key, liveliness-token and attachment examples quoted
verbatim below) and zenoh's own serializer (what rmw_zenoh builds the attachment with).
Also zenoh-bridge-ros2dds keys (eclipse-zenoh/zenoh-plugin-ros2dds README: the ROS name
without its leading '/', under the bridge's namespace)."""

from __future__ import annotations

import struct

import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore
from zenoh import ext

from fleetmap.ros2.msgs import TYPES, OccupancyGridMsg, type_hash
from fleetmap.ros2.rmw import ATTACHMENT_SIZE, Attachment, AttachmentError, RmwQos, gid_for
from protocol.errors import KeyExprError
from protocol.keys import RosKeys

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
ADD_TWO_INTS_HASH = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
STRING = "std_msgs::msg::dds_::String_"
ADD_TWO_INTS = "example_interfaces::srv::dds_::AddTwoInts_"

# design.md, "Topic and Service name mapping to Zenoh key expressions"
DESIGN_KEYS = [
    (0, "", "chatter", STRING, STRING_HASH, f"0/chatter/{STRING}/{STRING_HASH}"),
    (0, "/robot1", "chatter", STRING, STRING_HASH, f"0/robot1/chatter/{STRING}/{STRING_HASH}"),
    (
        2,
        "",
        "add_two_ints",
        ADD_TWO_INTS,
        ADD_TWO_INTS_HASH,
        f"2/add_two_ints/{ADD_TWO_INTS}/{ADD_TWO_INTS_HASH}",
    ),
]
# design.md, "Graph Cache": (kind, zid, entity id, node, topic, type, hash, qos, token)
LISTENER_ZID = "aac3178e146ba6f1fc6e6a4085e77f21"
DESIGN_TOKENS = [
    (
        "MS",
        LISTENER_ZID,
        10,
        "listener",
        "chatter",
        STRING,
        STRING_HASH,
        RmwQos(depth=10),
        f"@ros2_lv/2/{LISTENER_ZID}/0/10/MS/%/%/listener/%chatter/{STRING}/{STRING_HASH}"
        "/::,10:,:,:,,",
    ),
    (
        "MP",
        "8b20917502ee955ac4476e0266340d5c",
        10,
        "talker",
        "chatter",
        STRING,
        STRING_HASH,
        RmwQos(depth=7),
        f"@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/{STRING}/"
        f"{STRING_HASH}/::,7:,:,:,,",
    ),
    (
        "SS",
        "f9980ee0495eaafb3e38f0d19e2eae12",
        10,
        "add_two_ints_server",
        "add_two_ints",
        ADD_TWO_INTS,
        ADD_TWO_INTS_HASH,
        RmwQos(depth=10),
        "@ros2_lv/2/f9980ee0495eaafb3e38f0d19e2eae12/0/10/SS/%/%/add_two_ints_server/"
        f"%add_two_ints/{ADD_TWO_INTS}/{ADD_TWO_INTS_HASH}/::,10:,:,:,,",
    ),
    (
        "SC",
        "e1dc8d1b45ae8717fce78689cc655685",
        10,
        "add_two_ints_client",
        "add_two_ints",
        ADD_TWO_INTS,
        ADD_TWO_INTS_HASH,
        RmwQos(depth=10),
        "@ros2_lv/2/e1dc8d1b45ae8717fce78689cc655685/0/10/SC/%/%/add_two_ints_client/"
        f"%add_two_ints/{ADD_TWO_INTS}/{ADD_TWO_INTS_HASH}/::,10:,:,:,,",
    ),
]


def test_the_design_doc_string_hash_is_rosbags_hash() -> None:
    """The documented example hash is what rosbags computes: both sides hash the same way."""
    assert get_typestore(Stores.ROS2_JAZZY).hash_rihs01("std_msgs/msg/String") == STRING_HASH


@pytest.mark.parametrize(("domain", "ns", "topic", "dds", "thash", "expected"), DESIGN_KEYS)
def test_data_keys_match_design_doc(
    domain: int, ns: str, topic: str, dds: str, thash: str, expected: str
) -> None:
    assert RosKeys(ns, domain).rmw(topic, dds, thash) == expected


def test_node_token_matches_design_doc() -> None:
    token = RosKeys(domain=2).rmw_node_token(LISTENER_ZID, 0, "listener")
    assert token == f"@ros2_lv/2/{LISTENER_ZID}/0/0/NN/%/%/listener"
    assert len(token.split("/")) == 9  # rmw_zenoh rejects a node token with fewer parts


@pytest.mark.parametrize(
    ("kind", "zid", "eid", "node", "topic", "dds", "thash", "qos", "expected"), DESIGN_TOKENS
)
def test_entity_tokens_match_design_doc(
    kind: str,
    zid: str,
    eid: int,
    node: str,
    topic: str,
    dds: str,
    thash: str,
    qos: RmwQos,
    expected: str,
) -> None:
    token = RosKeys(domain=2).rmw_entity_token(
        kind, zid, 0, eid, node, topic, dds, thash, qos.keyexpr()
    )
    assert token == expected
    assert len(token.split("/")) == 13


def test_namespaced_names_are_mangled() -> None:
    keys = RosKeys("/lab/floor2", 0)
    token = keys.rmw_entity_token("MP", "ab", 0, 1, "fleetmap", "map", "T", "H", "q")
    assert token == "@ros2_lv/0/ab/0/1/MP/%/%lab%floor2/fleetmap/%lab%floor2%map/T/H/q"
    assert keys.rmw("map", "T", "H") == "0/lab/floor2/map/T/H"


def test_map_key_of_the_fleet() -> None:
    t = OccupancyGridMsg.TYPE
    key = RosKeys().rmw("map", TYPES[t].dds_name, type_hash(t, "jazzy"))
    assert key == (
        "0/map/nav_msgs::msg::dds_::OccupancyGrid_/"
        "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"
    )
    assert (
        RosKeys()
        .rmw("map", TYPES[t].dds_name, type_hash(t, "humble"))
        .endswith("/TypeHashNotSupported")
    )


@pytest.mark.parametrize(
    ("qos", "expected"),
    [
        (RmwQos(), "::,:,:,:,,"),
        (RmwQos(depth=10), "::,10:,:,:,,"),
        (RmwQos(durability="transient_local", depth=1), ":1:,1:,:,:,,"),
        (RmwQos(reliability="best_effort", depth=5), "2::,5:,:,:,,"),  # sensor data
        (RmwQos(history="keep_all"), "::2,:,:,:,,"),
    ],
)
def test_qos_keyexpr(qos: RmwQos, expected: str) -> None:
    assert qos.keyexpr() == expected


def test_bridge_keys_are_ros_names_without_the_slash() -> None:
    assert RosKeys().bridge("map") == "map"
    assert RosKeys("/botX").bridge("map") == "botX/map"
    assert RosKeys("fleet").bridge("r1/pose") == "fleet/r1/pose"
    assert RosKeys("fleet").ros_name("tf") == "/fleet/tf"


@pytest.mark.parametrize("bad", ["a-b", "1abc", "a b", "a/*"])
def test_bad_ros_names_are_refused(bad: str) -> None:
    with pytest.raises(KeyExprError, match="invalid ROS 2"):
        RosKeys(bad)
    with pytest.raises(KeyExprError, match="invalid ROS 2 topic"):
        RosKeys().bridge(bad)


def test_bad_domain_and_kind() -> None:
    with pytest.raises(KeyExprError, match="ROS_DOMAIN_ID"):
        RosKeys(domain=233)
    with pytest.raises(KeyExprError, match="entity kind"):
        RosKeys().rmw_entity_token("XX", "ab", 0, 1, "n", "t", "T", "H", "q")
    with pytest.raises(KeyExprError, match="zenoh id"):
        RosKeys().rmw_node_token("not hex", 0, "n")


@pytest.mark.parametrize(
    ("seq", "ts"), [(1, 1797153984765291714), (2**63 - 1, -(2**63)), (0, 0), (-1, 17)]
)
def test_attachment_is_zenoh_ext_serialization_and_round_trips(seq: int, ts: int) -> None:
    gid = gid_for("@ros2_lv/0/ab/0/1/MP/%/%/fleetmap/%map/T/H/q")
    raw = Attachment(seq, ts, gid).encode()
    assert len(raw) == ATTACHMENT_SIZE == 33
    # what rmw_zenoh's zenoh::ext::Serializer writes for (int64, int64, array<uint8, 16>)
    assert raw == ext.z_serialize((ext.Int64(seq), ext.Int64(ts), gid)).to_bytes()
    # design.md: 8 bytes seq LE, 8 bytes timestamp LE, 1 byte GID length (16), 16 bytes GID
    assert raw[:8] == struct.pack("<q", seq) and raw[8:16] == struct.pack("<q", ts)
    assert raw[16] == 16 and raw[17:] == gid
    assert Attachment.decode(raw) == Attachment(seq, ts, gid)
    s, t, g = ext.z_deserialize(tuple[ext.Int64, ext.Int64, bytes], zenoh.ZBytes(raw))
    assert (int(s), int(t), g) == (seq, ts, gid)


def test_bad_attachments_are_refused() -> None:
    good = Attachment(1, 2, b"\x07" * 16).encode()
    with pytest.raises(AttachmentError, match="must be 33 bytes, got 32"):
        Attachment.decode(good[:-1])
    with pytest.raises(AttachmentError, match="byte 16: GID length 15"):
        Attachment.decode(good[:16] + b"\x0f" + good[17:])
    with pytest.raises(AttachmentError, match="GID must be 16 bytes"):
        Attachment(1, 2, b"\x00" * 15)
    with pytest.raises(AttachmentError, match="int64"):
        Attachment(2**63, 0, b"\x00" * 16)


def test_gids_are_stable_and_distinct() -> None:
    assert gid_for("a") == gid_for("a") != gid_for("b")
    assert len(gid_for("a")) == 16


@pytest.mark.parametrize("reliability", ["reliable", "best_effort"])
@pytest.mark.parametrize("durability", ["transient_local", "volatile"])
@pytest.mark.parametrize("history", ["keep_last", "keep_all"])
@pytest.mark.parametrize("depth", [1, 10, 42, 1000])
def test_qos_keyexpr_round_trips_over_every_value(
    reliability: str, durability: str, history: str, depth: int
) -> None:
    """rmw_zenoh's test_liveliness_utils KeyexprToQosRoundTrip, over every enum value."""
    qos = RmwQos(reliability, durability, history, depth)  # type: ignore[arg-type]
    assert RmwQos.parse(qos.keyexpr()) == qos


@pytest.mark.parametrize("bad", ["", "1:2", "::,10:1,:,:,,", "9::,1:,:,:,,", "::,x:,:,:,,"])
def test_bad_qos_keyexprs(bad: str) -> None:
    with pytest.raises(ValueError, match="QoS"):
        RmwQos.parse(bad)


# Bytes a real ROS 2 Jazzy talker (rmw_zenoh_cpp 0.2.13, ROS_DOMAIN_ID=87) put on the wire,
# as quoted in a public third-party project's interop tests (xblick, tests of its ROS side):
# the talker's /chatter publisher token and the attachment of its third sample.
JAZZY_ZID = "78cf7f7f723020cd89f943acf3eb2710"
JAZZY_TALKER_TOKEN = (
    f"@ros2_lv/87/{JAZZY_ZID}/0/11/MP/%/%/talker/%chatter/{STRING}/{STRING_HASH}/::,7:,:,:,,"
)
JAZZY_ATTACHMENT = "0300000000000000dca5f02d39ace8181031b1bb10e2fda68e3b7018e216540748"


def test_a_real_jazzy_talkers_token_is_what_we_build() -> None:
    token = RosKeys(domain=87).rmw_entity_token(
        "MP", JAZZY_ZID, 0, 11, "talker", "chatter", STRING, STRING_HASH, RmwQos(depth=7).keyexpr()
    )
    assert token == JAZZY_TALKER_TOKEN
    assert RmwQos.parse(token.split("/")[-1]) == RmwQos(depth=7)


def test_a_real_jazzy_attachment_decodes_and_re_encodes() -> None:
    raw = bytes.fromhex(JAZZY_ATTACHMENT)
    att = Attachment.decode(raw)
    assert att.sequence_number == 3
    assert 1.7e18 < att.source_timestamp < 1.9e18  # ns since the epoch (2023..2030)
    assert att.encode() == raw
