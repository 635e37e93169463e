"""rmw_zenoh's wire conventions that are not key expressions: the per-sample attachment,
the QoS string in liveliness tokens and publisher GIDs.

Checked against ros2/rmw_zenoh's rolling branch: ``docs/design.md`` (2feea92) and
``rmw_zenoh_cpp/src/detail/{attachment_helpers,liveliness_utils}.cpp``; the jazzy and kilted
branches were not compared file by file. rmw_zenoh's maintainers do not promise this format
to third parties: README.md keeps the whole layout in one table with the distro it was
checked against.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from typing import Literal

__all__ = ["ATTACHMENT_SIZE", "Attachment", "AttachmentError", "RmwQos", "gid_for"]

ATTACHMENT_SIZE = 33
_ATTACHMENT = struct.Struct("<qqB16s")
GID_SIZE = 16


class AttachmentError(ValueError):
    """An rmw_zenoh attachment that is not 33 well-formed bytes."""


@dataclass(frozen=True)
class Attachment:
    """Sent with every sample: ``int64 seq, int64 source timestamp (ns since the epoch),
    uint8 16, 16-byte publisher GID``, little-endian (zenoh-ext serialisation of
    ``(int64, int64, std::array<uint8_t, 16>)``: the array is a sequence, so its length is
    written as one LEB128 byte). Subscribers drop samples without one."""

    sequence_number: int
    source_timestamp: int
    gid: bytes

    def __post_init__(self) -> None:
        if len(self.gid) != GID_SIZE:
            raise AttachmentError(f"GID must be {GID_SIZE} bytes, got {len(self.gid)}")
        for name in ("sequence_number", "source_timestamp"):
            v = getattr(self, name)
            if not -(2**63) <= v < 2**63:
                raise AttachmentError(f"{name} {v} does not fit an int64")

    def encode(self) -> bytes:
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp, GID_SIZE, self.gid)

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        if len(data) != ATTACHMENT_SIZE:
            raise AttachmentError(
                f"rmw_zenoh attachment must be {ATTACHMENT_SIZE} bytes, got {len(data)}"
            )
        seq, ts, n, gid = _ATTACHMENT.unpack(data)
        if n != GID_SIZE:
            raise AttachmentError(f"byte 16: GID length {n}, expected {GID_SIZE}")
        return cls(seq, ts, gid)


Reliability = Literal["reliable", "best_effort"]
Durability = Literal["transient_local", "volatile"]
History = Literal["keep_last", "keep_all"]
# rmw enum values (rmw/types.h)
_RELIABILITY_BY: dict[str, Reliability] = {"1": "reliable", "2": "best_effort"}
_DURABILITY_BY: dict[str, Durability] = {"1": "transient_local", "2": "volatile"}
_HISTORY_BY: dict[str, History] = {"1": "keep_last", "2": "keep_all"}
_RELIABILITY = {v: int(k) for k, v in _RELIABILITY_BY.items()}
_DURABILITY = {v: int(k) for k, v in _DURABILITY_BY.items()}
_HISTORY = {v: int(k) for k, v in _HISTORY_BY.items()}


@dataclass(frozen=True)
class RmwQos:
    """The QoS fields fleetmap sets. :meth:`keyexpr` is rmw_zenoh's ``qos_to_keyexpr``:
    ``<rel>:<dur>:<hist>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,
    <ns>`` where every field equal to rmw_zenoh's default (reliable, volatile, keep_last,
    depth 42, infinite durations, automatic liveliness) is left empty."""

    reliability: Reliability = "reliable"
    durability: Durability = "volatile"
    history: History = "keep_last"
    depth: int = 42

    def keyexpr(self) -> str:
        default = RmwQos()

        def field(mine: object, theirs: object, value: int) -> str:
            return "" if mine == theirs else str(value)

        rel = field(self.reliability, default.reliability, _RELIABILITY[self.reliability])
        dur = field(self.durability, default.durability, _DURABILITY[self.durability])
        hist = field(self.history, default.history, _HISTORY[self.history])
        depth = field(self.depth, default.depth, self.depth)
        return f"{rel}:{dur}:{hist},{depth}:,:,:,,"

    @classmethod
    def parse(cls, text: str) -> RmwQos:
        """Back from a token's QoS chunk (rmw_zenoh's ``keyexpr_to_qos``) for the fields
        fleetmap sets; deadline, lifespan and liveliness must be rmw_zenoh's defaults."""
        parts = text.split(":")
        if len(parts) != 6 or parts[3:] != [",", ",", ",,"]:
            raise ValueError(
                f"QoS {text!r}: expected '<rel>:<dur>:<hist>,<depth>:,:,:,,' (default deadline, "
                "lifespan and liveliness)"
            )
        hist, _, depth = parts[2].partition(",")
        default = cls()
        try:
            return cls(
                reliability=_RELIABILITY_BY[parts[0]] if parts[0] else default.reliability,
                durability=_DURABILITY_BY[parts[1]] if parts[1] else default.durability,
                history=_HISTORY_BY[hist] if hist else default.history,
                depth=int(depth) if depth else default.depth,
            )
        except (KeyError, ValueError) as e:
            raise ValueError(f"QoS {text!r}: bad value {e}") from None


def gid_for(token: str) -> bytes:
    """A publisher's 16-byte GID from its liveliness token. rmw_zenoh uses XXH3-128 of the
    token; subscribers only copy it into ``message_info.publisher_gid``, so any stable 16
    bytes derived from the token serve (BLAKE2b-128 here: no extra dependency)."""
    return hashlib.blake2b(token.encode("utf-8"), digest_size=GID_SIZE).digest()
