"""What a serial link keeps for the people who read its log: its counters and the last frames
it saw (a ring the fault log prints)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass
class LinkStats:
    """What the link counted since it was created."""

    frames_tx: int = 0
    frames_rx: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    garbage_bytes: int = 0
    timeouts: int = 0
    retries: int = 0
    stale_replies: int = 0
    samples: int = 0
    samples_missed: int = 0
    connects: int = 0
    losses: int = 0
    board_resets: int = 0
    watchdog_trips: int = 0


@dataclass(frozen=True, slots=True)
class RingEntry:
    """One frame seen on the link, for the fault log: ``frame`` is its bytes between the
    delimiters, ``raw`` the same in hex."""

    t_s: float
    direction: Literal["tx", "rx", "bad"]
    seq: int
    what: str
    frame: bytes

    @property
    def raw(self) -> str:
        return self.frame.hex()

    def as_log(self) -> dict[str, object]:
        return {
            "t_s": self.t_s,
            "direction": self.direction,
            "seq": self.seq,
            "what": self.what,
            "raw": self.raw,
        }
