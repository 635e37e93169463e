"""The errors merge_server raises on purpose, under one base, so that ``__main__`` and the
CLI catch exactly these (plus the protocol's errors and OSError)."""

from __future__ import annotations

__all__ = ["InputError", "MergeServerError"]


class MergeServerError(Exception):
    """Base of every error the merge server raises on purpose."""


class InputError(MergeServerError):
    """Input the user gave (maps, initial poses) that cannot be used; the message names the
    file and the key."""
