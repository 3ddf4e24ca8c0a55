"""No pick is acknowledged that the pick log has not taken: a record it cannot commit faults the
session (``picklog_failed``), is kept, and goes in once the log takes it again (at reset)."""

from __future__ import annotations

import sqlite3
from contextlib import closing
from pathlib import Path

import pytest

from harvestd import clock
from harvestd.errors import Fault, FaultKind, ResetRefused
from harvestd.picklog import PickLog
from tests.pick.pickrig import config_from, rig
from tests.pick.test_harvest import _approach_point


def test_a_pick_the_log_cannot_take_faults_and_is_written_at_reset(tmp_path: Path) -> None:
    path = tmp_path / "picks.db"
    config = config_from()

    async def main() -> tuple[FaultKind, str, int, str, list[str]]:
        with PickLog(path, busy_timeout_ms=10) as picklog:
            async with rig(config, log_writer=picklog) as r:
                session = r.session
                await session.home()
                holder = sqlite3.connect(path, isolation_level=None)
                with closing(holder):
                    holder.execute("BEGIN IMMEDIATE")  # another process holds the write lock
                    with pytest.raises(Fault) as info:
                        await session.pick_at(_approach_point())
                    unlogged = len(session.unlogged)
                    with pytest.raises(ResetRefused, match="the pick log still fails"):
                        await session.reset()
                    holder.execute("ROLLBACK")
                await session.reset()  # the log takes it now
                kept = [r.pick_id for r in session.records]
                return info.value.kind, session.state, unlogged, session.fault_reason or "", kept

    kind, state, unlogged, _, kept = clock.run(main(), realtime=False)
    assert kind is FaultKind.PICKLOG_FAILED
    assert unlogged == 1
    assert state == "unhomed"
    with PickLog(path, readonly=True) as reader:
        assert [r.pick_id for r in reader.picks()] == kept
