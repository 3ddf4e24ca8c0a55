"""No decision reads a fault's words: with every fault's detail and reason replaced by noise,
the session does exactly what it did (states, outcomes, kinds, a lost reference, refusals)."""

from __future__ import annotations

import asyncio
import itertools
from dataclasses import dataclass, field

import pytest

from harvestd import clock
from harvestd.errors import Fault, FaultKind, HarvestdError
from tests.pick.pickrig import config_from, rig
from tests.pick.test_harvest import _approach_point


@dataclass(frozen=True)
class Seen:
    """What the session did after the fault, as a user would see it (no words)."""

    state: str
    kinds: tuple[str | None, ...]
    outcomes: tuple[str, ...]
    reference_lost: bool
    home_refused: bool
    after_reset: str
    words: str = field(compare=False)  # the last record's fault, as worded


async def _scenario(name: str) -> Seen:
    config = config_from(
        "pick:\n  timeouts:\n    approaching_s: 0.2\n" if name == "timeout" else ""
    )
    async with rig(config) as r:
        session, world = r.session, r.robot.world
        await session.home()
        pick = asyncio.create_task(session.pick_at(_approach_point()), name="test-pick")
        await asyncio.sleep(0.3)
        if name == "counter-loss":
            world.faults.inject("link-loss", board="counter")
        elif name == "stop":
            session.request_stop("halfway")
        elif name == "estop":
            session.request_estop("hand in the tree")
        with pytest.raises(Fault):
            await pick
        world.faults.clear("link-loss")
        await asyncio.sleep(0.3)
        state = session.state
        reference_lost = session.reference_lost is not None
        await session.reset()
        try:
            await session.home()
            home_refused = False
        except HarvestdError:
            home_refused = True
        return Seen(
            state,
            tuple(rec.fault_kind for rec in session.records),
            tuple(rec.outcome for rec in session.records),
            reference_lost,
            home_refused,
            session.state,
            session.records[-1].fault or "",
        )


SCENARIOS = ("counter-loss", "stop", "estop", "timeout")


@pytest.fixture
def noise(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every fault's detail and reason become words no rule could know."""
    words = (f"w{i:05d} zq" for i in itertools.count())
    original = Fault.__init__

    def scrambled(self: Fault, kind: FaultKind, detail: str, *, by: str = "") -> None:
        original(self, kind, next(words), by=next(words) if by else "")

    monkeypatch.setattr(Fault, "__init__", scrambled)
    monkeypatch.setattr(Fault, "reason", property(lambda self: f"{self.detail} {self.by}"))


def _run_all() -> dict[str, Seen]:
    return {name: clock.run(_scenario(name), realtime=False) for name in SCENARIOS}


def test_rewording_every_fault_changes_no_behaviour(noise: None) -> None:
    reworded = _run_all()
    with pytest.MonkeyPatch.context() as undo:
        undo.setattr(Fault, "__init__", _ORIGINAL_INIT)
        undo.setattr(Fault, "reason", _ORIGINAL_REASON)
        plain = _run_all()
    assert all("zq" in seen.words for seen in reworded.values())  # the noise was in force
    assert not any("zq" in seen.words for seen in plain.values())
    assert reworded == plain
    # And the behaviour is the one each kind decides.
    assert plain["counter-loss"].reference_lost
    assert plain["counter-loss"].home_refused
    assert (plain["stop"].state, plain["stop"].outcomes[-1]) == ("stopped", "stopped")
    assert (plain["estop"].state, plain["estop"].home_refused) == ("faulted", False)
    assert plain["timeout"].outcomes[-1] == "timeout"
    assert plain["timeout"].kinds[-1] == FaultKind.TIMEOUT


_ORIGINAL_INIT = Fault.__init__
_ORIGINAL_REASON = Fault.__dict__["reason"]
