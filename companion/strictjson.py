"""Strict JSON objects from peers: a size cap, UTF-8, no NaN or Infinity, an object at the top.

The control socket and the swarm's MQTT payloads (states, commands, results) are parsed here,
so a value Python's json would let through (NaN, a bare number, a nested bomb) is refused the
same way on every path.
"""

from __future__ import annotations

import json
from typing import Any, Literal

from companion.errors import CompanionError

__all__ = ["JsonRejected", "json_object"]


def _no_constants(name: str) -> Any:
    # json accepts NaN/Infinity by default; a peer sending them is broken or hostile.
    raise ValueError(f"{name} is not JSON")


class JsonRejected(CompanionError):
    """What ``json_object`` refused: reason too_large, not_json or bad_schema, and a detail."""

    def __init__(self, reason: Literal["too_large", "not_json", "bad_schema"], detail: str) -> None:
        self.reason: Literal["too_large", "not_json", "bad_schema"] = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


def json_object(payload: bytes, max_bytes: int) -> dict[str, Any]:
    """A payload of at most ``max_bytes`` as a strict JSON object (no NaN); JsonRejected."""
    if len(payload) > max_bytes:
        raise JsonRejected("too_large", f"{len(payload)} bytes > {max_bytes}")
    try:
        doc = json.loads(payload.decode("utf-8"), parse_constant=_no_constants)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise JsonRejected("not_json", str(exc)[:120]) from None
    if not isinstance(doc, dict):
        raise JsonRejected("bad_schema", f"expected an object, got {type(doc).__name__}")
    return doc
