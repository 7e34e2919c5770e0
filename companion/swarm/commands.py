"""Re-tasking over MQTT, sans-IO: a command topic's payload in, the answer to publish out.

In swarm mode an operator publishes to ``<prefix>/<swarm>/vehicle/<sysid>/command`` the same
JSON request the control socket takes (``{"command": "goto", "east_m": ..., ...}``), plus an
optional ``"id"`` string of its own choosing; the daemon that flies ``<sysid>`` answers on
``.../vehicle/<sysid>/result`` with the control socket's answer (``{"ok": true, "result":
...}`` or ``{"ok": false, "error": REASON}``) and the same ``"id"``. The vehicle is the
topic's: a payload ``"vehicle"`` that names another is refused. Every command reaches its
handler through ``companion.control.dispatch``, exactly as on the control socket.

A payload that is not a command (too large, not JSON, a bad ``id``, a retained message) is
refused, counted by reason and answered with the reason, and changes nothing. A command
for a vehicle this daemon does not fly is counted and ignored: several daemons share the
broker, and only the one that flies the vehicle answers (it subscribes to its own vehicles'
command topics only, and the ACL lets it write only their result topics).

Commands are QoS 1, so the broker may deliver one twice (after a reconnect): a repeated
``id`` within ``DUPLICATE_WINDOW_S`` gets the first answer again and is not carried out twice.
"""

from __future__ import annotations

import json
from collections import Counter, OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

from companion.control import MAX_REQUEST_BYTES, Handler, dispatch, refusal
from companion.errors import CompanionError
from companion.strictjson import JsonRejected, json_object
from companion.swarm.codec import PayloadRejected, Topics

# QoS 1 both ways, never retained: a retained command would be delivered again to the
# daemon on every (re)subscribe and so re-task the vehicle on every restart or reconnect.
COMMAND_QOS = 1
RESULT_QOS = 1
MAX_COMMAND_BYTES = MAX_REQUEST_BYTES  # the control socket's cap: a long route fits
MAX_ID_CHARS = 64  # the client's "id", echoed back
DUPLICATE_WINDOW_S = 60.0  # a repeated "id" within this long is answered, not carried out again
MAX_REMEMBERED_IDS = 256  # answers kept for duplicates (oldest forgotten first)

CommandReason = Literal[
    "bad_topic",  # not <prefix>/<swarm>/vehicle/<sysid>/command
    "not_ours",  # a vehicle this daemon does not fly: ignored, not answered
    "empty",  # an empty payload (what clears a retained message): ignored, not answered
    "retained",  # delivered as retained: an old command, not carried out
    "too_large",  # over MAX_COMMAND_BYTES
    "not_json",  # not UTF-8 JSON (NaN and Infinity literals included)
    "bad_schema",  # not an object
    "bad_id",  # "id" not a string of 1..MAX_ID_CHARS characters
    "vehicle_mismatch",  # payload "vehicle" differs from the topic's system id
]
COMMAND_REASONS: tuple[str, ...] = get_args(CommandReason)


class CommandRejected(CompanionError):
    """A command payload that is not carried out: reason (COMMAND_REASONS), detail, the id."""

    def __init__(self, reason: CommandReason, detail: str, ident: str | None = None) -> None:
        self.reason: CommandReason = reason
        self.detail = detail
        self.ident = ident
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True)
class Reply:
    """What a command payload came to: the answer to publish (on ``topic``), or nothing."""

    sysid: int
    topic: str  # the vehicle's result topic ("" when nothing is published)
    payload: bytes  # b"" when nothing is published
    command: str  # the command's name ("" if it had none)
    ident: str | None
    ok: bool
    reason: CommandReason | None  # set when the payload was refused (and counted)
    detail: str  # the answer's result or error, for the log
    duplicate: bool = False


def decode_command(payload: bytes, sysid: int) -> tuple[dict[str, Any], str | None]:
    """The request of a command payload for ``sysid`` (``vehicle`` set to it) and its id.

    CommandRejected (too_large, not_json, bad_schema, bad_id, vehicle_mismatch) otherwise;
    a request with an unknown command or bad arguments is for ``dispatch`` to refuse.
    """
    try:
        doc = json_object(payload, MAX_COMMAND_BYTES)
    except JsonRejected as exc:
        raise CommandRejected(exc.reason, exc.detail) from None
    ident = doc.pop("id", None)
    if ident is not None and (not isinstance(ident, str) or not 0 < len(ident) <= MAX_ID_CHARS):
        raise CommandRejected("bad_id", f'"id" must be a string of 1 to {MAX_ID_CHARS} characters')
    if "vehicle" in doc:
        v = doc["vehicle"]
        if not isinstance(v, int) or isinstance(v, bool) or v != sysid:
            raise CommandRejected("vehicle_mismatch",
                                  f"payload names vehicle {str(v)[:20]} on the command topic of "
                                  f"{sysid}", ident)
    doc["vehicle"] = sysid
    return doc, ident


def encode_result(answer: Mapping[str, Any], ident: str | None) -> bytes:
    """The result payload: the control socket's answer, with the command's id if it had one."""
    doc = dict(answer) if ident is None else {"id": ident, **answer}
    try:
        return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
    except (TypeError, ValueError):  # a handler's result JSON cannot carry
        bad = refusal("internal error: the answer is not JSON (see the daemon's log)")
        return json.dumps(bad if ident is None else {"id": ident, **bad},
                          separators=(",", ":")).encode()


def decode_result(payload: bytes, ident: str) -> dict[str, Any] | None:
    """The answer in a result payload if it answers the command ``ident``; None otherwise."""
    try:
        doc = json_object(payload, MAX_COMMAND_BYTES)
    except JsonRejected:
        return None
    if doc.get("id") != ident or not isinstance(doc.get("ok"), bool):
        return None
    doc.pop("id")
    return doc


class CommandCore:
    """The command topics of one daemon's vehicles: ``receive`` -> a Reply to publish, or None."""

    def __init__(self, topics: Topics, own_ids: Sequence[int],
                 handlers: Mapping[str, Handler]) -> None:
        self.topics = topics
        self.own_ids = frozenset(own_ids)
        self.handlers = handlers
        self.rejected: Counter[str] = Counter()
        self.answered = 0
        self.duplicates = 0
        self._seen: OrderedDict[tuple[int, str], tuple[float, Reply]] = OrderedDict()

    def receive(self, topic: str, payload: bytes, retained: bool, now_s: float) -> Reply | None:
        """Handle one message on a command topic at ``now_s``; None if nothing is to be answered."""
        try:
            sysid = self.topics.parse_command(topic)
        except PayloadRejected:
            self.rejected["bad_topic"] += 1
            return None
        if sysid not in self.own_ids:
            self.rejected["not_ours"] += 1
            return None
        if not payload:
            self.rejected["empty"] += 1
            return None
        try:
            req, ident = decode_command(payload, sysid)
            if retained:
                raise CommandRejected("retained", "a retained command is old: publish commands "
                                      "without retain (clear it with an empty retained message)",
                                      ident)
        except CommandRejected as exc:
            self.rejected[exc.reason] += 1
            return self._reply(sysid, "", exc.ident, refusal(f"{exc.reason}: {exc.detail}"),
                               exc.reason)
        if ident is not None:
            self._forget(now_s)
            seen = self._seen.get((sysid, ident))
            if seen is not None:
                self.duplicates += 1
                first = seen[1]
                return Reply(first.sysid, first.topic, first.payload, first.command, first.ident,
                             first.ok, None, first.detail, duplicate=True)
        name = req.get("command")
        reply = self._reply(sysid, name if isinstance(name, str) else "", ident,
                            dispatch(self.handlers, req), None)
        if ident is not None:
            self._seen[(sysid, ident)] = (now_s, reply)
            while len(self._seen) > MAX_REMEMBERED_IDS:
                self._seen.popitem(last=False)
        return reply

    def _reply(self, sysid: int, command: str, ident: str | None, answer: Mapping[str, Any],
               reason: CommandReason | None) -> Reply:
        self.answered += 1
        ok = bool(answer.get("ok"))
        detail = str(answer.get("result") if ok else answer.get("error"))
        return Reply(sysid, self.topics.result(sysid), encode_result(answer, ident), command,
                     ident, ok, reason, detail)

    def _forget(self, now_s: float) -> None:
        while self._seen:
            t, _ = next(iter(self._seen.values()))
            if now_s - t <= DUPLICATE_WINDOW_S:
                break
            self._seen.popitem(last=False)

    def summary(self) -> str:
        """One line: commands answered and payloads refused by reason."""
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())) or "none"
        return f"commands answered {self.answered}, refused: {rej}"
