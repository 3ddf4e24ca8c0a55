"""Faults by name, on a schedule from the YAML (``sim.faults``) or injected at run time.

Times are seconds since the world started. A fault is active on ``[start_s, start_s +
duration_s)``, or from ``start_s`` until cleared. The world reads the set at every change and
puts each active fault into its plant models (see ``World._apply_faults``); devices ask
``link_lost(board)``; the camera asks ``active("camera-timeout")``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from pydantic import TypeAdapter

from harvestd.config.sim import FAULT_NAMES, FaultConfig

_ADAPTER: TypeAdapter[FaultConfig] = TypeAdapter(FaultConfig)
# An edge this close to now is now, for ``get`` and ``next_change_after`` alike: the substep
# clock (k * dt) and a start + duration sum differ in the last bits, and a fault whose end is
# "not yet" to one and "past" to the other would never end.
_EPS_S = 1e-9


@dataclass(frozen=True, slots=True)
class _Entry:
    fault: FaultConfig
    start_s: float
    end_s: float


class FaultSet:
    """The faults of one world. ``clock()`` is the world's time since its start, seconds."""

    def __init__(
        self,
        scheduled: Iterable[FaultConfig],
        clock: Callable[[], float],
        on_change: Callable[[], None],
    ) -> None:
        self._clock = clock
        self._on_change = on_change
        self._entries: list[_Entry] = [self._entry(f) for f in scheduled]

    @staticmethod
    def _entry(fault: FaultConfig) -> _Entry:
        end = math.inf if fault.duration_s is None else fault.start_s + fault.duration_s
        return _Entry(fault, fault.start_s, end)

    def inject(self, name: str, **params: Any) -> FaultConfig:
        """Start fault ``name`` now (or at ``start_s=`` given); params as in the YAML.

        Raises ``ValueError`` for an unknown name or a bad parameter."""
        if name not in FAULT_NAMES:
            raise ValueError(f"unknown fault {name!r} (known: {', '.join(FAULT_NAMES)})")
        now = self._clock()
        params.setdefault("start_s", now)
        fault = _ADAPTER.validate_python({"name": name, **params})
        # Ended faults never act again: drop them, so a long run's set stays its live faults.
        self._entries = [e for e in self._entries if e.end_s - _EPS_S > now]
        self._entries.append(self._entry(fault))
        self._on_change()
        return fault

    def clear(self, name: str) -> None:
        """End every fault called ``name``, active or scheduled."""
        self._entries = [e for e in self._entries if e.fault.name != name]
        self._on_change()

    def get(self, name: str) -> FaultConfig | None:
        """The newest active fault called ``name``, with its parameters, or None."""
        now = self._clock()
        found: FaultConfig | None = None
        for entry in self._entries:
            if entry.fault.name == name and entry.start_s - _EPS_S <= now < entry.end_s - _EPS_S:
                found = entry.fault
        return found

    def active(self, name: str) -> bool:
        return self.get(name) is not None

    def active_names(self) -> list[str]:
        """Active faults, in the order they were declared or injected, each name once."""
        names = [e.fault.name for e in self._entries if self.get(e.fault.name) is e.fault]
        return list(dict.fromkeys(names))

    def link_lost(self, board: str) -> bool:
        """Whether ``board`` (``pulse`` or ``counter``) is cut off by a ``link-loss``."""
        fault = self.get("link-loss")
        return fault is not None and getattr(fault, "board", "both") in (board, "both")

    def next_change_after(self, t_s: float) -> float:
        """The first start or end later than ``t_s`` (inf if none)."""
        edges = (edge for e in self._entries for edge in (e.start_s, e.end_s))
        return min((edge for edge in edges if edge > t_s + _EPS_S), default=math.inf)
