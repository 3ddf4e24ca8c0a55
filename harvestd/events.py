"""What the pick session tells as it works: state changes, phase starts and ends, records.

The session emits these; the control socket encodes them (``to_dict``) and the CLI decodes them
(``from_dict``) through the same types. On the wire each is an object with an ``event`` key.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, ClassVar, Literal

PhaseStatus = Literal["start", "end"]


@dataclass(frozen=True, slots=True)
class StateEvent:
    """The session entered ``state``; in a halted state, the fault (or stop) that holds it."""

    kind: ClassVar[str] = "state"
    state: str
    fault: str | None = None
    fault_kind: str | None = None


@dataclass(frozen=True, slots=True)
class PhaseEvent:
    """A phase of the work (``home``, ``detect``, ``approach``, ...) started or ended."""

    kind: ClassVar[str] = "phase"
    phase: str
    status: PhaseStatus


@dataclass(frozen=True, slots=True)
class RecordEvent:
    """A pick record was written."""

    kind: ClassVar[str] = "record"
    pick_id: str
    outcome: str
    fault_kind: str | None = None


Event = StateEvent | PhaseEvent | RecordEvent
_TYPES: dict[str, type[StateEvent] | type[PhaseEvent] | type[RecordEvent]] = {
    t.kind: t for t in (StateEvent, PhaseEvent, RecordEvent)
}


def to_dict(event: Event) -> dict[str, Any]:
    return {"event": event.kind, **asdict(event)}


def from_dict(message: dict[str, Any]) -> Event:
    """The event a decoded message holds; ``ValueError`` naming what is wrong otherwise."""
    kind = message.get("event")
    cls = _TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ValueError(f"unknown event {kind!r}")
    fields = {k: v for k, v in message.items() if k != "event"}
    try:
        event = cls(**fields)
    except TypeError as exc:
        raise ValueError(f"{kind} event: {exc}") from None
    if isinstance(event, PhaseEvent) and event.status not in ("start", "end"):
        raise ValueError(f"phase event: status {event.status!r}")
    return event


__all__ = ["Event", "PhaseEvent", "RecordEvent", "StateEvent", "from_dict", "to_dict"]
