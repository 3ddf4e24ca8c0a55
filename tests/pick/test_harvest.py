"""The pick cycle end to end on the simulated robot, through the state machine."""

from __future__ import annotations

import asyncio
import math

import pytest

from harvestd import clock
from harvestd.control.kinematics import Point
from harvestd.errors import Fault, FaultKind, UnreachableError
from harvestd.events import Event, RecordEvent, StateEvent
from harvestd.fsm import INITIAL, STATES, TRANSITIONS, Transition, check_table, mermaid
from harvestd.session import PickSession
from tests.pick.pickrig import config_from, rig


def test_a_harvest_runs_every_phase_and_writes_a_record_per_attempt() -> None:
    config = config_from("sim:\n  seed: 3\n")

    async def main() -> tuple[list[str], int, int, list[str], str]:
        async with rig(config) as r:
            summary = await r.session.harvest(6)
            mouths = [a.state.value for a in r.robot.world.scene.apples]
            return r.states(), len(summary.records), summary.session.picked, mouths, r.session.state

    states, records, picked, apples, final = clock.run(main(), realtime=False)
    assert records == 6
    assert final == "idle"
    for state in (
        "homing",
        "detecting",
        "planning",
        "approaching",
        "detaching",
        "returning",
        "releasing",
    ):
        assert state in states
    # What the robot counted as picked is what the plant put in the bin.
    assert apples.count("harvested") == picked
    assert picked >= 5


def test_unreachable_target_is_refused_before_anything_moves() -> None:
    config = config_from()

    async def main() -> tuple[str, float, int]:
        async with rig(config) as r:
            await r.session.home()
            world = r.robot.world
            before = (world.pan.joint_rad, world.tilt.joint_rad, len(world.trace))
            with pytest.raises(UnreachableError) as info:
                await r.session.pick_at(Point(0.9, 0.6, 0.0))
            await asyncio.sleep(0.1)
            moved = max(
                abs(s.pan_pulse_hz) + abs(s.tilt_pulse_hz) for s in list(world.trace)[before[2] :]
            )
            return str(info.value), moved, [rec.outcome for rec in r.session.records]

    message, moved_hz, outcomes = clock.run(main(), realtime=False)
    assert message.startswith("pan needs")
    assert moved_hz == 0.0
    assert outcomes == ["unreachable"]


def _approach_point() -> Point:
    from harvestd.config import HarvestdConfig
    from harvestd.control.kinematics import ArmModel, Joints, forward

    model = ArmModel.from_config(HarvestdConfig().arm)
    return forward(model.links, Joints(math.radians(15.0), math.radians(-12.0), 0.25))


def test_counter_link_loss_during_approach_stops_the_servos_within_two_periods() -> None:
    config = config_from()
    period = config.control.period_s

    async def main() -> tuple[str, float, float, str]:
        async with rig(config) as r:
            await r.session.home()
            world = r.robot.world
            task = asyncio.create_task(r.session.pick_at(_approach_point()), name="test-pick")
            await asyncio.sleep(0.4)  # mid-approach
            world.faults.inject("link-loss", board="counter")
            injected = world.now_s
            with pytest.raises(Fault) as info:
                await task
            trace = [s for s in world.trace if s.t_s >= injected]
            # The loop learns of the loss when no reading has come for the staleness bound
            # (feedback_timeout_periods), not only when the link's retries run out.
            stale = config.control.feedback_timeout_periods * period
            detectable = injected + period + stale
            moving_after = [s.t_s for s in trace if abs(s.pan_pulse_hz) + abs(s.tilt_pulse_hz) > 0]
            last_pulse = max(moving_after, default=injected)
            record = r.session.records[-1]
            return info.value.kind, last_pulse, detectable, f"{r.session.state}/{record.outcome}"

    reason, last_pulse, detectable, state = clock.run(main(), realtime=False)
    assert reason is FaultKind.STALE_FEEDBACK
    assert state == "faulted/fault"
    assert last_pulse <= detectable + 2 * period


def test_state_timeout_faults_and_the_robot_is_made_safe() -> None:
    config = config_from("pick:\n  timeouts:\n    approaching_s: 0.2\n")

    async def main() -> tuple[str, str, bool, float]:
        async with rig(config) as r:
            await r.session.home()
            with pytest.raises(Fault) as info:
                await r.session.pick_at(_approach_point())
            await asyncio.sleep(0.05)
            last = r.robot.world.trace[-1]
            return info.value.kind, r.session.state, last.vacuum_on, abs(last.pan_pulse_hz)

    reason, state, vacuum_on, pulses = clock.run(main(), realtime=False)
    assert reason is FaultKind.TIMEOUT
    assert state == "faulted"
    assert not vacuum_on
    assert pulses == 0.0


def test_reset_after_a_fault_rehomes_and_picks_again() -> None:
    config = config_from("pick:\n  timeouts:\n    approaching_s: 0.2\n")

    async def main() -> tuple[str, str]:
        async with rig(config) as r:
            await r.session.home()
            with pytest.raises(Fault):
                await r.session.pick_at(_approach_point())
            await r.session.reset()
            after_reset = r.session.state
            await r.session.home()
            return after_reset, r.session.state

    assert clock.run(main(), realtime=False) == ("unhomed", "idle")


def test_the_transition_table_is_checked() -> None:
    check_table(STATES, TRANSITIONS, INITIAL, ("homing",))
    with pytest.raises(ValueError, match=f"unreachable from {INITIAL}: orphan"):
        check_table((*STATES, "orphan"), TRANSITIONS, INITIAL, ())
    others = tuple(t for t in TRANSITIONS if t.trigger != "fault")
    homing_cannot_fault = (*others, Transition("fault", ("idle", "approaching"), "faulted"))
    with pytest.raises(ValueError, match="no path to faulted from: homing"):
        check_table(STATES, homing_cannot_fault, INITIAL, ("homing", "approaching"))


def test_mermaid_names_every_transition_and_its_guard() -> None:
    text = mermaid()
    assert text.startswith("stateDiagram-v2")
    for t in TRANSITIONS:
        label = f"{t.trigger} [{t.guard}]" if t.guard else t.trigger
        for src in t.sources:
            assert f"{src} --> {t.dest}: {label}" in text
    assert "idle --> homing: go_home [reference_kept]" in text


@pytest.mark.parametrize("between", ["planned", "picked"])
def test_a_fault_between_two_steps_ends_the_harvest_with_its_record(between: str) -> None:
    """A fault entered while nothing moves (here an e-stop, as the survey ends or as the first
    pick is recorded) ends the harvest like any fault: no step after it starts, no error
    escapes, and the fault has exactly one record."""
    config = config_from("sim:\n  seed: 3\n")
    struck: list[asyncio.Task[None]] = []
    states: list[str] = []

    def strike_once(event: Event, session: PickSession) -> None:
        if isinstance(event, StateEvent):
            states.append(event.state)
        survey_done = states[-2:] == ["planning", "idle"]
        pick_done = isinstance(event, RecordEvent)
        if not struck and (survey_done if between == "planned" else pick_done):
            struck.append(asyncio.create_task(session.estop("between steps")))

    async def main() -> tuple[str, list[str], str | None, list[str], FaultKind | None]:
        async with rig(config, on_event=lambda e: strike_once(e, r.session)) as r:
            await r.session.home()
            summary = await r.session.harvest(4)
            await asyncio.gather(*struck)
            return (
                r.session.state,
                [rec.outcome for rec in r.session.records],
                r.session.fault_reason,
                [rec.outcome for rec in summary.records],
                r.session.fault.kind if r.session.fault else None,
            )

    state, outcomes, reason, harvested, state_kind = clock.run(main(), realtime=False)
    assert struck, "the e-stop never came"
    assert state == "faulted"
    assert reason == "estop: between steps"
    assert state_kind is FaultKind.ESTOP
    assert outcomes[-1] == "fault"
    assert outcomes.count("fault") == 1  # one record for the one fault
    # The harvest's records are every record it wrote: the pick log's, the fault's included.
    assert harvested == outcomes


def test_a_target_refused_inside_a_motion_faults_with_a_record() -> None:
    """Targets are checked before anything moves; should a motion still refuse one (here a
    homing motion that raises ``UnreachableError``, standing in for a target the check missed),
    the machine must not stay in an active state: it faults, safe, with its record."""
    config = config_from()

    async def main() -> tuple[str, str | None, list[str]]:
        async with rig(config) as r:
            session = r.session
            await session.home()

            async def refused() -> None:
                raise UnreachableError("pan", 30.0, "[-25, 25] deg", unit="deg")

            async def homing_that_refuses() -> None:
                async with session.ends_work():
                    await session.fire("go_home")
                    await session.run_motion("home", refused())

            with pytest.raises(Fault):
                await homing_that_refuses()
            return session.state, session.fault_reason, [x.outcome for x in session.records]

    state, reason, outcomes = clock.run(main(), realtime=False)
    assert state == "faulted"
    assert reason is not None
    assert reason.startswith("unreachable: pan needs 30.000 deg")
    assert outcomes[-1] == "fault"
