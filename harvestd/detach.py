"""Taking the apple off the tree with the vacuum, once the tube mouth is on it.

``open_loop`` (the paper): vacuum on for ``hold_s``, then the return pulls the apple off.
``pressure``: vacuum on, wait for the seal, pull the carriage back, and judge from the pressure
trace whether the apple came with the tube.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Literal

from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.drivers import Robot
from harvestd.errors import Fault, FaultKind

DetachOutcome = Literal["detached", "no_seal", "slipped"]


@dataclass(frozen=True, slots=True)
class DetachResult:
    """How the detach ended, after how long (s), and where it left the carriage (metres: as
    measured when a transducer is fitted, else its last set-point)."""

    outcome: DetachOutcome
    duration_s: float
    carriage_m: float


async def _pressure(robot: Robot) -> float:
    return (await robot.vacuum.read_pressure()).vacuum_kpa


async def detach(config: HarvestdConfig, robot: Robot, carriage: Carriage) -> DetachResult:
    """Run the configured detach with the tube mouth at the apple; the vacuum is left ON on
    ``detached`` (it holds the apple for the return) and OFF otherwise. A pressure detach pulls
    the carriage back (``carriage`` owns that move)."""
    rules = config.pick.detach
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    period = config.control.period_s
    carriage_at_m = carriage.position_m if carriage.measured else carriage.setpoint_m
    await robot.vacuum.set(True)
    if rules.mode == "open_loop":
        await asyncio.sleep(rules.hold_s)
        await _check_running(config, robot)
        return DetachResult("detached", loop.time() - t0, carriage_at_m)

    async def result(outcome: DetachOutcome) -> DetachResult:
        await carriage.finish()
        at = carriage.position_m if carriage.measured else carriage.setpoint_m
        return DetachResult(outcome, loop.time() - t0, at)

    # 1. The seal: vacuum builds only once the mouth is closed by the apple.
    while await _pressure(robot) < rules.seal_kpa:
        if loop.time() - t0 > rules.seal_timeout_s:
            await _check_running(config, robot)
            await robot.vacuum.set(False)
            return await result("no_seal")
        await asyncio.sleep(period)
    # 2. Pull back along the carriage; an apple that stays on the mouth keeps the vacuum up.
    pull_to = max(config.arm.prismatic.min_m, carriage_at_m - rules.pull_back_m)
    await carriage.go(pull_to, loop.time())
    pull_until = loop.time() + max(rules.hold_s, 0.2 + rules.pull_back_m / 0.3)
    while loop.time() < pull_until:
        await asyncio.sleep(period)
        await carriage.tick(loop.time(), period)
        if await _pressure(robot) < rules.held_kpa:
            await robot.vacuum.set(False)
            return await result("slipped")
    return await result("detached")


async def _check_running(config: HarvestdConfig, robot: Robot) -> None:
    """Raise the fault ``vacuum_fail`` if the sensor shows the vacuum is not running."""
    if not (config.pick.vacuum.pressure_sensor_fitted and robot.vacuum.has_pressure_sensor):
        return
    kpa = await _pressure(robot)
    floor = config.pick.vacuum.min_running_kpa
    if kpa < floor:
        raise Fault(
            FaultKind.VACUUM_FAIL,
            f"{kpa:.2f} kPa with the vacuum on (running reads at least {floor})",
        )


async def holding(config: HarvestdConfig, robot: Robot) -> bool | None:
    """Whether the tube holds an apple, from the pressure sensor; None without one."""
    if not (config.pick.vacuum.pressure_sensor_fitted and robot.vacuum.has_pressure_sensor):
        return None
    return await _pressure(robot) >= config.pick.detach.held_kpa
