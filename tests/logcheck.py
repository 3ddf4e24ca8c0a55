"""What the logs say of background tasks, for the tests that check it (``harvestd.tasks``)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

CRASH_EVENT = "background task had failed"


def crashes(logs: Iterable[Mapping[str, Any]]) -> list[tuple[Any, Any]]:
    """The background tasks' failures logged, in order, as (task name, error)."""
    return [(e["task"], e["error"]) for e in logs if e["event"] == CRASH_EVENT]
