"""The daemon's ``Service`` in-process, on the simulated robot and virtual time: what a stop or
an e-stop commands when the work does not end or the session is faulted already, what
``status`` says of a supervisor that crashed, and the records a pick of what is in view returns.
``test_daemon.py`` drives the same service as a subprocess, over its socket."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import structlog

from harvestd import clock
from harvestd.api import EstopRequest, PickRequest, StopRequest
from harvestd.config import HarvestdConfig, parse_config
from harvestd.control.kinematics import Joints, Point
from harvestd.daemon import Service
from harvestd.drivers import Frame
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.errors import ApiError, ReplyCode
from harvestd.notify import Notifier
from harvestd.picklog import PickLog
from harvestd.planner import Plan, Sighting, Target
from tests.logcheck import crashes

from .test_daemon import CONFIG as DAEMON_CONFIG
from .test_daemon import OUT_OF_REACH

CONFIG = parse_config(DAEMON_CONFIG + "daemon: {stop_timeout_s: 0.5}\n", "<test>")
DRIFT_RAD_S = math.radians(2.0)  # pan driven by something the service did not start


async def no_apples(frame: Frame) -> list[Sighting]:
    return []


@contextlib.asynccontextmanager
async def service_on(tmp_path: Path, config: HarvestdConfig = CONFIG) -> AsyncIterator[Service]:
    """A ``Service`` over the simulated robot (an empty camera view), logging to a pick log in
    ``tmp_path``; no socket. The session is entered: its supervisor runs."""
    async with open_sim_robot(config) as robot:
        with PickLog(tmp_path / "picks.db") as picklog:
            service = Service(
                config,
                robot,
                no_apples,
                picklog,
                notifier=Notifier({}),
                config_source="<test>",
                socket_path=tmp_path / "h.sock",
                db_path=tmp_path / "picks.db",
            )
            try:
                async with service.session:
                    yield service
            finally:
                await service.close()


async def pan_moving(robot: SimRobot) -> bool:
    """Whether the pan step count changes over 0.1 s, once a command sent has reached the
    board."""
    await asyncio.sleep(0.05)
    first = await robot.counter.read()
    await asyncio.sleep(0.1)
    last = await robot.counter.read()
    return last.pan_counts != first.pan_counts


def test_a_stop_whose_motion_does_not_end_makes_the_robot_safe_beside_it(tmp_path: Path) -> None:
    async def main() -> tuple[bool, ApiError, list[str]]:
        async with service_on(tmp_path) as service:
            robot = service.robot
            release = asyncio.Event()

            async def deaf() -> None:  # work that does not heed the stop
                await robot.servos.set_velocity(DRIFT_RAD_S, 0.0)
                await release.wait()

            await service.session.home()
            motion = asyncio.create_task(
                service.session.exclusive("pick", deaf), name="test-deaf-work"
            )
            await asyncio.sleep(0.1)
            assert await pan_moving(robot)
            with structlog.testing.capture_logs() as logs:
                try:
                    await service.handle(StopRequest())
                except ApiError as exc:
                    refused = exc
                else:
                    pytest.fail("a stop that timed out replied ok")
            moving = await pan_moving(robot)
            release.set()
            await motion
        return moving, refused, [e["event"] for e in logs if e["log_level"] == "error"]

    moving, refused, errors = clock.run(main(), realtime=False)
    assert (refused.code, refused.message) == (ReplyCode.NOT_READY, "the pick did not stop in time")
    assert errors == ["the work did not end in time; making safe beside it"]
    assert not moving


def test_an_estop_while_faulted_commands_the_safe_state_again(tmp_path: Path) -> None:
    async def main() -> tuple[dict[str, Any], bool, bool]:
        async with service_on(tmp_path) as service:
            robot = service.robot
            first = await service.handle(EstopRequest(reason="person near the tree"))
            assert first["state"] == "faulted"
            # The pan drifts after the fault (a safe state that did not get through, say).
            await robot.servos.set_velocity(DRIFT_RAD_S, 0.0)
            drifting = await pan_moving(robot)
            again = dict(await service.handle(EstopRequest(reason="again")))
            return again, drifting, await pan_moving(robot)

    again, drifting, moving = clock.run(main(), realtime=False)
    assert drifting
    assert (again["state"], again["was_moving"]) == ("faulted", False)
    assert again["fault"] == "estop: person near the tree"  # the first cause is kept
    assert not moving


def test_a_crashed_supervisor_is_logged_at_once_and_status_says_not_ok(tmp_path: Path) -> None:
    """Real readings for five rounds, then a bug in reading the feedback (an exception no
    driver raises): the supervisor's crash is logged as it happens, once, and ``status`` says
    the feedback is not ok."""

    async def main() -> tuple[bool, bool, list[dict[str, Any]], list[dict[str, Any]], str]:
        async with service_on(tmp_path) as service:
            feedback = service.session.feedback
            real_read = feedback.read
            good = 5

            async def read(now_s: float) -> Joints:
                nonlocal good
                if good == 0:
                    raise ZeroDivisionError("tilt gain")
                good -= 1
                return await real_read(now_s)

            with structlog.testing.capture_logs() as logs:
                await asyncio.sleep(0.1)
                ok_before = service.status()["feedback"]["ok"]
                feedback.read = read  # type: ignore[method-assign]
                await asyncio.sleep(0.2)  # the 6th round crashes it
                ok_after = service.status()["feedback"]["ok"]
                at_once = list(logs)
                state = service.session.state
            return ok_before, ok_after, at_once, logs, state

    ok_before, ok_after, at_once, logs, state = clock.run(main(), realtime=False)
    assert (ok_before, ok_after, state) == (True, False, "faulted")
    assert crashes(at_once) == [("harvestd-supervisor", "ZeroDivisionError: tilt gain")]
    assert crashes(logs) == crashes(at_once)  # once


BEYOND_THE_CARRIAGE = (2.5, 0.0, 0.0)  # base frame, m: past the carriage's travel


def test_pick_of_what_is_in_view_returns_the_records_of_targets_refused(tmp_path: Path) -> None:
    def target(at: tuple[float, float, float]) -> Target:
        return Target(Sighting(at, at, 0.9), Point(*at), Joints(0.0, 0.0, 0.0))

    async def main() -> dict[str, Any]:
        async with service_on(tmp_path) as service:

            async def survey() -> Plan:  # a queue of targets the arm cannot reach after all
                return Plan([target(OUT_OF_REACH), target(BEYOND_THE_CARRIAGE)], [])

            service.session.cycle.survey = survey  # type: ignore[method-assign]
            return dict(await service.handle(PickRequest()))

    reply = clock.run(main(), realtime=False)
    records = reply["records"]
    assert [tuple(r["target_base_m"]) for r in records] == [OUT_OF_REACH, BEYOND_THE_CARRIAGE]
    assert [r["outcome"] for r in records] == ["unreachable", "unreachable"]
    assert "pan: target is out of reach" in records[0]["fault"]
    assert "prismatic" in records[1]["fault"]
    assert reply["state"] == "unhomed"  # refused before anything moved, homing included
    with PickLog(tmp_path / "picks.db", readonly=True) as picklog:
        assert [r.pick_id for r in picklog.picks()] == [r["pick_id"] for r in records]
