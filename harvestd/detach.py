"""Taking the apple off the tree with the vacuum, once the tube mouth is on it.

``open_loop`` (the paper): vacuum on for ``hold_s``, then the return pulls the apple off.
``pressure``: vacuum on, wait for the seal, then hold still until the pressure shows the apple
come off (``separation.py``: the dip as it jumps into the mouth, the recovery as it seats), and
end there. Without that signature within ``hold_s``, pull the carriage back as the paper's
return would, and judge from the pressure whether the apple came with the tube. A held seal
lost is a slip, unless the pressure goes on down below a running vacuum's floor: the vacuum has
stopped (``vacuum_fail``). Seconds on the loop clock, kPa below ambient, metres.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Literal

from harvestd.carriage import Carriage
from harvestd.config import HarvestdConfig
from harvestd.drivers import Robot
from harvestd.errors import Fault, FaultKind
from harvestd.separation import SeparationDetector

DetachOutcome = Literal["detached", "no_seal", "slipped"]


@dataclass(frozen=True, slots=True)
class DetachResult:
    """How the detach ended, after how long (s), and where it left the carriage (metres: as
    measured when a transducer is fitted, else its last set-point). ``separated``: the pressure
    showed the apple come off (a pressure detach that ended on its signature)."""

    outcome: DetachOutcome
    duration_s: float
    carriage_m: float
    separated: bool = False


async def _pressure(robot: Robot) -> float:
    return (await robot.vacuum.read_pressure()).vacuum_kpa


async def detach(
    config: HarvestdConfig, robot: Robot, carriage: Carriage, vacuum_on_s: float | None = None
) -> DetachResult:
    """Run the configured detach with the tube mouth at the apple; the vacuum is left ON on
    ``detached`` (it holds the apple for the return) and OFF otherwise. ``vacuum_on_s``: when
    the vacuum went on before the detach (loop s), if it did; the wait for a seal counts from
    then (``seal_timeout_s``, at least ``seal_least_s``). A pressure detach that sees no
    separation within ``hold_s`` pulls the carriage back (``carriage`` owns that move;
    ``carriage_stalled`` if it does not arrive within ``control.prismatic_timeout_s``)."""
    rules = config.pick.detach
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    if vacuum_on_s is None:
        seal_by = t0 + rules.seal_timeout_s
    else:
        seal_by = max(vacuum_on_s + rules.seal_timeout_s, t0 + rules.seal_least_s)
    period = config.control.period_s
    carriage_at_m = carriage.position_m if carriage.measured else carriage.setpoint_m
    await robot.vacuum.set(True)
    if rules.mode == "open_loop":
        await asyncio.sleep(rules.hold_s)
        await _check_running(config, robot)
        return DetachResult("detached", loop.time() - t0, carriage_at_m)

    async def result(outcome: DetachOutcome, separated: bool = False) -> DetachResult:
        if outcome != "detached":
            await robot.vacuum.set(False)
        await carriage.finish()
        at = carriage.position_m if carriage.measured else carriage.setpoint_m
        return DetachResult(outcome, loop.time() - t0, at, separated)

    async def lost() -> DetachResult:
        """A held seal lost: a slip (the apple left the mouth, the tube is open), unless the
        pressure goes on falling below a running vacuum's floor within ``loss_judge_s``: then
        the vacuum has stopped (the fault ``vacuum_fail``). The carriage is left at once as a
        slip leaves it (a host PI stops driving the valve)."""
        await carriage.finish()
        until = loop.time() + rules.loss_judge_s
        while loop.time() < until:
            await asyncio.sleep(period)
            await _check_running(config, robot)
        return await result("slipped")

    watch = SeparationDetector(
        rules.separation_dip_kpa, rules.separation_rise_kpa, rules.separation_hold_s, rules.held_kpa
    )

    async def sample() -> tuple[float, bool]:
        """One pressure reading (kPa), and whether the separation has been seen."""
        reading = await robot.vacuum.read_pressure()
        return reading.vacuum_kpa, watch.update(reading.stamp_s, reading.vacuum_kpa)

    # 1. The seal (vacuum builds only once the apple closes the mouth), then the stem: hold
    # still until the apple is seen to come off, or a held seal is lost, or hold_s runs out.
    sealed = False
    while True:
        kpa, separated = await sample()
        if not sealed:
            sealed = kpa >= rules.seal_kpa
            if not sealed and loop.time() > seal_by:
                await _check_running(config, robot)
                return await result("no_seal")
        if sealed:
            if separated:
                return await result("detached", separated=True)
            if kpa < rules.held_kpa:
                return await lost()
            if loop.time() - t0 >= rules.hold_s:
                break
        await asyncio.sleep(period)
    # 2. The stem still holds: pull back along the carriage. An apple that stays on the mouth
    # keeps the vacuum up; one pulled out of it lets the vacuum fall to the open tube's.
    pull_to = max(config.arm.prismatic.min_m, carriage_at_m - rules.pull_back_m)
    await carriage.go(pull_to, loop.time())
    pull_s = config.control.prismatic_timeout_s
    pull_until = loop.time() + pull_s
    while True:
        await asyncio.sleep(period)
        arrived = await carriage.tick(loop.time(), period)
        kpa, separated = await sample()
        if separated:
            return await result("detached", separated=True)
        if kpa < rules.held_kpa:
            return await lost()
        if arrived:
            return await result("detached")
        if loop.time() > pull_until:
            await carriage.finish()
            raise carriage.stalled(pull_s)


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
