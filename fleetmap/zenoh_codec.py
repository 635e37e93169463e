"""A decoder plugin for the ``zenoh-cli`` package (PyPI ``zenoh-cli``): with fleetmap
installed, ``zenoh subscribe -k 'fleet/**' --decoder fleetmap`` prints every fleet stream as
JSON (maps summarised: size, sequence, tiles). Registered under the entry point group
``zenoh_cli.codecs.decoders`` in pyproject.toml."""

from __future__ import annotations

import re

from fleetmap.client import decode_sample, dumps
from protocol.errors import ProtocolError
from protocol.keys import Keys

__all__ = ["decode"]

_SPLIT = re.compile(r"^(?P<prefix>.+?)/(?:robot|global)/")


def decode(key: object, value: bytes) -> str:
    """``zenoh-cli`` decoder signature: (key expression, payload bytes) -> printable text.
    zenoh-cli passes the sample's ``zenoh.KeyExpr`` (not a ``str``): its text is the key."""
    text = str(key)
    m = _SPLIT.match(text)
    if m is None:
        return dumps({"key": text, "error": "not a fleet key", "bytes": len(value)})
    try:
        keys = Keys(m.group("prefix"))
    except ProtocolError:
        return dumps({"key": text, "error": "not a fleet key", "bytes": len(value)})
    return dumps(decode_sample(keys, text, bytes(value)))
