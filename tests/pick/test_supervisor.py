"""The supervisor trips on what the state machine alone cannot see, in every state."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import pytest
import structlog

from harvestd import clock
from harvestd.control.kinematics import Point
from harvestd.errors import Fault, FaultKind, HarvestdError, NotReady
from harvestd.events import Event, StateEvent
from tests.logcheck import crashes
from tests.pick.pickrig import config_from, rig


@dataclass
class Tripped:
    state: str  # when the supervisor had seen the fault
    record_fault: str | None
    record_kind: str | None
    reference_lost: str | None
    vacuum_on: bool
    pulses_hz: float
    state_after_reset: str  # once the cause was cleared


def _fault_while_still(fault: dict[str, object], *, stopped_first: bool = False) -> Tripped:
    """Inject ``fault`` with the arm at rest: idle after homing, or ``stopped_first`` (an
    approach stopped halfway); then refuse a reset while it lasts, clear it, reset."""
    config = config_from()

    async def main() -> Tripped:
        approaching = asyncio.Event()

        def on_event(event: Event) -> None:
            if isinstance(event, StateEvent) and event.state == "approaching":
                approaching.set()

        async with rig(config, on_event=on_event) as r:
            session, world = r.session, r.robot.world
            await session.home()
            if stopped_first:
                pick = asyncio.create_task(session.pick_at(Point(0.9, 0.05, 0.05)))
                await approaching.wait()
                await asyncio.sleep(0.3)
                session.request_stop("halfway")
                with pytest.raises(Fault) as stopped:
                    await pick
                assert stopped.value.kind is FaultKind.STOP
                assert session.state == "stopped"
            await asyncio.sleep(1.5)  # let the carriage settle
            world.faults.inject(**fault)
            await asyncio.sleep(3.0)
            last = world.trace[-1]
            state = session.state
            reference_lost = session.reference_lost.reason if session.reference_lost else None
            record = session.records[-1] if session.records else None
            with pytest.raises(HarvestdError, match="cannot reset: the fault persists"):
                await session.reset()
            world.faults.clear(str(fault["name"]))
            await asyncio.sleep(0.2)
            await session.reset()
            return Tripped(
                state,
                record.fault if record else None,
                record.fault_kind if record else None,
                reference_lost,
                last.vacuum_on,
                abs(last.pan_pulse_hz) + abs(last.tilt_pulse_hz),
                session.state,
            )

    return clock.run(main(), realtime=False)


@pytest.mark.parametrize("stopped_first", [False, True], ids=["idle", "stopped"])
def test_link_loss_at_rest_faults_with_a_record_and_recovers_after_reset(
    stopped_first: bool,
) -> None:
    seen = _fault_while_still(
        {"name": "link-loss", "board": "counter"}, stopped_first=stopped_first
    )
    assert seen.state == "faulted"  # from stopped too: the counts may have been missed
    assert seen.record_fault is not None
    assert seen.record_kind in (FaultKind.COUNTER_LOST, FaultKind.STALE_FEEDBACK)
    assert seen.record_fault.startswith("supervisor: ")
    assert seen.reference_lost == seen.record_fault
    assert not seen.vacuum_on
    assert seen.pulses_hz == 0.0
    assert seen.state_after_reset == "unhomed"


def test_air_loss_while_holding_is_carriage_drift_and_homing_shows_it_persists() -> None:
    # Home with the carriage out on its stroke, where losing air lets it drift.
    config = config_from("arm:\n  home:\n    prismatic_m: 0.3\n")

    async def main() -> tuple[str | None, bool, FaultKind, str]:
        async with rig(config) as r:
            await r.session.home()
            world = r.robot.world
            world.faults.inject("air-loss")
            await asyncio.sleep(3.0)
            record = r.session.records[-1]
            vacuum_on = world.trace[-1].vacuum_on
            await r.session.reset()  # the drift itself is gone once the arm is re-homed...
            with pytest.raises(Fault) as info:
                await r.session.home()  # ...but without air the carriage cannot get home
            world.faults.clear("air-loss")
            await r.session.reset()
            await r.session.home()
            return record.fault_kind, vacuum_on, info.value.kind, r.session.state

    record_fault, vacuum_on, homing_fault, state = clock.run(main(), realtime=False)
    assert record_fault == FaultKind.CARRIAGE_DRIFT
    assert not vacuum_on
    assert homing_fault is FaultKind.CARRIAGE_STALLED
    assert state == "idle"


def test_supervisor_trip_during_a_motion_names_the_fault_in_the_pick_record() -> None:
    config = config_from()

    async def main() -> tuple[str, str | None, str]:
        from tests.pick.test_harvest import _approach_point

        async with rig(config) as r:
            await r.session.home()
            task = asyncio.create_task(r.session.pick_at(_approach_point()), name="test-pick")
            await asyncio.sleep(0.3)
            r.robot.world.faults.inject("link-loss", board="counter")
            with pytest.raises(Fault):
                await task
            record = r.session.records[-1]
            return record.outcome, record.fault_kind, r.session.state

    outcome, fault, state = clock.run(main(), realtime=False)
    assert (outcome, state) == ("fault", "faulted")
    assert fault == FaultKind.STALE_FEEDBACK  # a control tick sees it before the supervisor


def test_a_supervisor_that_breaks_faults_the_session_safe() -> None:
    """A defect in a check must not leave the robot running unwatched: the session faults, is
    made safe and cannot be reset, and the failure is logged when the supervisor is stopped."""
    config = config_from()

    async def broken_check() -> str | None:
        raise RuntimeError("a check broke")

    async def main() -> tuple[str, FaultKind | None, bool, float]:
        async with rig(config) as r:
            await r.session.home()
            await r.robot.vacuum.set(True)
            supervisor = r.session.supervisor
            assert supervisor is not None
            supervisor.check = broken_check  # type: ignore[method-assign]
            await asyncio.sleep(0.5)
            last = r.robot.world.trace[-1]
            with pytest.raises(NotReady, match="the supervisor is not running"):
                await r.session.reset()  # unwatched, it stays faulted
            return (
                r.session.state,
                r.session.fault.kind if r.session.fault else None,
                last.vacuum_on,
                abs(last.pan_pulse_hz) + abs(last.tilt_pulse_hz),
            )

    with structlog.testing.capture_logs() as logs:
        state, reason, vacuum_on, pulses = clock.run(main(), realtime=False)
    assert state == "faulted"
    assert reason is FaultKind.SUPERVISOR_FAILED
    assert not vacuum_on
    assert pulses == 0.0
    assert crashes(logs) == [("harvestd-supervisor", "RuntimeError: a check broke")]
