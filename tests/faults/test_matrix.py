"""Every named fault of the simulator, and stop and e-stop, at each point of the pick cycle:
the plant's own trace shows the servos stopped and the vacuum safe within two control periods
of the fault being detectable, the state and the last record carry its kind, and a reset
recovers once the cause has cleared. Faults a harvest can live with are not fatal: the harvest
goes on. Every oracle is a fault's kind (``FaultKind``), never a message's text."""

from __future__ import annotations

import asyncio
import math

import pytest

from harvestd import clock
from harvestd.config.sim import FAULT_NAMES
from harvestd.errors import FaultKind
from tests.faults.matrix import CaseResult, run_case, scenario_config
from tests.faults.specs import FAULTS, FAULTS_BY_KEY, FaultSpec, cases, kind_matches

CASES = cases()
CONFIG = scenario_config()
PERIOD_S = CONFIG.control.period_s


def _ids(case: tuple[str, str]) -> str:
    return f"{case[0]}@{case[1]}"


def _home_tolerance_m() -> float:
    """How far from its true home the tube mouth may be after homing: the approach's (y, z)
    tolerance, the gearboxes' backlash at the tube's length, and the carriage's most lenient
    arrival (3 x its tolerance)."""
    control = CONFIG.control
    backlash = math.radians(
        math.hypot(CONFIG.sim.servos.pan_backlash_deg, CONFIG.sim.servos.tilt_backlash_deg)
    )
    return control.tolerance_m + backlash * CONFIG.arm.d3_m + 3.0 * control.prismatic_tolerance_m


def _pulse_board_host_bound_s(result: CaseResult) -> float:
    """When the host must be in ``faulted`` after losing the pulse board: a request already on
    the link when it went (the approach's carriage read, the servos' stop after it) waits out
    the reply budget ahead of the supervisor's next transducer read, which times out too (all
    retries), then each of the safe state's three steps waits out the budget on the dead
    link."""
    link = CONFIG.drivers.link
    budget = link.reply_timeout_ms / 1000.0 * (1 + link.retries)
    ahead = budget
    return result.inject_s + result.supervisor_period_s + ahead + budget + 3 * budget + 2 * PERIOD_S


def test_the_matrix_covers_every_named_fault_of_the_simulator() -> None:
    covered = {spec.sim_name for spec in FAULTS if spec.sim_name is not None}
    assert covered == set(FAULT_NAMES)
    assert {"stop", "e-stop"} <= {spec.key for spec in FAULTS}
    points = {point for _, point in CASES}
    assert {"detect", "approach", "detach", "return"} <= points


def test_each_row_names_its_kinds_and_they_agree_on_the_reference() -> None:
    for spec in FAULTS:
        if spec.kind in ("fatal", "stop"):
            assert spec.kinds, f"{spec.key}: no fault kind may end it"
        else:
            assert not spec.kinds, f"{spec.key}: a {spec.kind} fault ends nothing"
        spec.loses_reference  # noqa: B018  (raises if its kinds disagree)


def _assert_safe_in_time(result: CaseResult) -> None:
    assert result.detectable_s is not None, "the fault never became detectable in this run"
    deadline = result.detectable_s + 2 * PERIOD_S
    if result.last_pulse_s is not None:
        assert result.last_pulse_s <= deadline, (
            f"step pulses {(result.last_pulse_s - result.detectable_s) * 1e3:.1f} ms after the "
            f"fault was detectable (limit {2 * PERIOD_S * 1e3:.0f} ms)"
        )
    if result.last_unsafe_vacuum_s is not None:
        late_ms = (result.last_unsafe_vacuum_s - result.detectable_s) * 1e3
        assert result.last_unsafe_vacuum_s <= deadline, (
            f"vacuum not in its safe state {late_ms:.1f} ms after the fault was detectable"
        )
    assert result.vacuum_safe_at_end
    assert result.valve_holding_at_end, "the carriage's valve was not left holding"


def _assert_recovered(result: CaseResult) -> None:
    assert result.recovered_outcome == "picked", result.recovered_outcome
    assert result.home_error_m is not None
    assert result.home_error_m <= _home_tolerance_m(), (
        f"after reset and home the tube mouth is {result.home_error_m * 1e3:.0f} mm from its "
        f"true home (tolerance {_home_tolerance_m() * 1e3:.0f} mm): the pan/tilt reference was "
        "lost and homing did not notice"
    )
    assert not result.notes, result.notes


@pytest.mark.parametrize("case", CASES, ids=_ids)
def test_fault_case(case: tuple[str, str]) -> None:
    result = run_case(*case)
    spec = FAULTS_BY_KEY[result.key]
    if spec.kind == "fatal":
        _check_fatal(result, spec)
    elif spec.kind == "stop":
        _check_stop(result, spec)
    elif spec.kind == "tolerable":
        _check_tolerable(result)
    else:
        _check_undetected(result)


def _check_fatal(result: CaseResult, spec: FaultSpec) -> None:
    assert result.state == "faulted"
    assert kind_matches(spec, result.fault_kind), (result.fault_kind, result.fault_reason)
    _assert_safe_in_time(result)
    assert result.ended_s is not None
    assert result.detectable_s is not None
    if spec.rule_key == "link-loss(pulse)":
        assert result.ended_s <= _pulse_board_host_bound_s(result)
    else:
        assert result.ended_s <= result.detectable_s + 2 * PERIOD_S
    # The session answers status, and its last record names the fault: one fault, one record.
    assert result.records, "no pick record was written for the fault"
    faults = [r for r in result.records if r[0] in ("fault", "timeout", "stopped")]
    assert len(faults) == 1, f"{len(faults)} fault records for one fault: {faults}"
    outcome, fault_kind, fault = result.records[-1]
    assert outcome == "fault"
    # The record says what the state says: the same kind.
    assert fault_kind == result.fault_kind, (fault_kind, fault, result.fault_reason)
    if spec.sim_name == "link-loss":
        # The link is still down: reset is refused, and the check that refused it still
        # finds a fault of the row's kinds.
        assert result.reset_while_active == "refused", result.reset_refusal
        assert kind_matches(spec, result.persisting_kind), (
            result.persisting_kind,
            result.reset_refusal,
        )
    _assert_reference(result, spec)
    _assert_recovered(result)


def _assert_reference(result: CaseResult, spec: FaultSpec) -> None:
    """A fault that may have cost counts makes homing refuse until home is declared."""
    if spec.loses_reference:
        assert result.home_refused is not None, "homing trusted counts the fault may have cost"
        # Refused because of the reference this very fault lost.
        assert kind_matches(spec, result.reference_lost_kind), result.reference_lost_kind
        assert FaultKind(result.reference_lost_kind).loses_reference
        # Refused before it moved: driving "home" on counts the fault may have cost puts the
        # arm somewhere else.
        assert result.home_refused_pulses == 0, (
            f"the refused homing sent step pulses for {result.home_refused_pulses} ms first"
        )
    else:
        assert result.home_refused is None, result.home_refused


def _check_stop(result: CaseResult, spec: FaultSpec) -> None:
    assert result.state == "stopped"
    assert kind_matches(spec, result.fault_kind), (result.fault_kind, result.fault_reason)
    _assert_safe_in_time(result)
    assert result.records, "no pick record was written for the stop"
    stops = [r for r in result.records if r[0] in ("fault", "timeout", "stopped")]
    assert len(stops) == 1, f"{len(stops)} records for one stop: {stops}"
    outcome, fault_kind, fault = result.records[-1]
    assert outcome == "stopped"
    assert kind_matches(spec, fault_kind), (fault_kind, fault)
    _assert_reference(result, spec)
    _assert_recovered(result)


def _check_tolerable(result: CaseResult) -> None:
    assert result.state == "idle"
    assert result.fault_kind is None, result.fault_reason
    outcomes = [outcome for outcome, _, _ in result.records]
    assert outcomes, "the fault cost no pick: the case did not exercise it"
    assert outcomes[0] in ("picked", "slipped", "no_seal")
    # The harvest went on after the pick the fault hit, and picked.
    assert "picked" in outcomes[1:], outcomes
    assert result.vacuum_safe_at_end
    assert result.home_refused is None
    _assert_recovered(result)


def _check_undetected(result: CaseResult) -> None:
    # Never seen: no fault, no record says fault...
    assert result.state == "idle"
    assert result.fault_kind is None, result.fault_reason
    outcomes = [outcome for outcome, _, _ in result.records]
    assert "fault" not in outcomes
    # ...but real: the arm was off its counted pose by more than the seal tolerates, and a
    # pick missed because of it.
    assert result.pose_error_m > CONFIG.sim.vacuum.capture_m
    assert any(outcome != "picked" for outcome in outcomes), outcomes
    assert result.vacuum_safe_at_end


def test_an_estop_while_idle_faults_with_a_record_and_a_reset_recovers() -> None:
    async def main() -> tuple[str, str, tuple[str, str | None], bool, str, str]:
        from harvestd.drivers.sim.backend import open_sim_robot
        from harvestd.session import PickSession

        async def no_detection(frame: object) -> list[object]:
            raise AssertionError("nothing detects here")

        async with open_sim_robot(CONFIG) as robot:
            session = PickSession(CONFIG, robot, no_detection)  # type: ignore[arg-type]
            async with session:
                await session.home()
                await robot.vacuum.set(True)  # as if an apple were held at home
                await session.estop("hand in the tree")
                await asyncio.sleep(0.05)
                robot.world.advance_to(asyncio.get_running_loop().time())
                vacuum_on = robot.world.trace[-1].vacuum_on
                assert session.fault is not None
                state, kind = session.state, str(session.fault.kind)
                last = session.records[-1]
                await session.reset()
                cleared = session.state
                await session.home()
                return (
                    state,
                    kind,
                    (last.outcome, last.fault_kind),
                    vacuum_on,
                    cleared,
                    session.state,
                )

    state, kind, record, vacuum_on, cleared, after = clock.run(main(), realtime=False)
    assert (state, kind) == ("faulted", FaultKind.ESTOP)
    assert record == ("fault", FaultKind.ESTOP)
    assert not vacuum_on
    assert cleared == "unhomed"  # a reset clears to unhomed: home before anything moves
    assert after == "idle"
