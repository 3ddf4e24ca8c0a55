"""Helpers for tests over the emulated boards (real time, pseudo-ttys).

``emulated_config`` is a short-boot, wall-clock configuration; ``pulse_link_rig`` is one host link
to the emulated pulse board without the devices on top; ``unplug_when`` and
``pulses_stopped_since`` make an unplug-in-the-middle test a few lines, also for pick-cycle tests:

    async with open_emulated_robot(emulated_config()) as robot:
        ...start an approach...
        t_cut = await unplug_when(robot, "pulse", lambda: robot.world.pan.pulse_hz != 0)
        ...expect LinkLost / faulted...
        assert pulses_stopped_since(robot.world, t_cut) <= watchdog_s + tick
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

from harvestd.config import HarvestdConfig, parse_config
from harvestd.drivers import wire
from harvestd.drivers.serial.backend import make_links
from harvestd.drivers.serial.link import SerialLink
from harvestd.drivers.sim.emulated import (
    BoardName,
    EmulatedBoard,
    EmulatedRobot,
    open_emulated_boards,
)
from harvestd.drivers.sim.world import World
from harvestd.errors import LinkLost

BASE_YAML = """
drivers:
  kind: emulated
  emulator: {boot_s: 0.05}
  link: {reply_timeout_ms: 40, watchdog_ms: 100, heartbeat_ms: 20, backoff_initial_s: 0.05,
         backoff_max_s: 0.2}
sim:
  realtime: true
"""


def merge_sections(data: dict[str, Any], overlay: dict[str, Any]) -> None:
    """``overlay`` over ``data`` in place, two levels deep (a section's sub-sections merge, the
    values in them are replaced)."""
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            merged = dict(data[key])
            for sub, subvalue in value.items():
                if isinstance(subvalue, dict) and isinstance(merged.get(sub), dict):
                    merged[sub] = {**merged[sub], **subvalue}
                else:
                    merged[sub] = subvalue
            data[key] = merged
        else:
            data[key] = value


def emulated_config(extra: str = "") -> HarvestdConfig:
    """The emulated robot on the wall clock, booting in 50 ms; ``extra`` YAML is merged over
    the top-level sections given (a section in ``extra`` replaces the one here)."""
    import yaml

    data = yaml.safe_load(BASE_YAML)
    merge_sections(data, yaml.safe_load(extra) or {})
    return parse_config(yaml.safe_dump(data), "<test>")


@dataclass
class LinkRig:
    world: World
    board: EmulatedBoard
    link: SerialLink


@asynccontextmanager
async def pulse_link_rig(config: HarvestdConfig, open_link: bool = True) -> AsyncIterator[LinkRig]:
    """The emulated boards and one host link to the pulse board (opened unless told not to)."""
    world = World(config, start_s=asyncio.get_running_loop().time())
    async with open_emulated_boards(config, world) as (pulse, _counter):
        link = make_links(config, pulse_path=str(pulse.path)).pulse
        try:
            if open_link:
                await link.open()
            yield LinkRig(world, pulse, link)
        finally:
            await link.close()


async def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``condition`` every millisecond; AssertionError after ``timeout_s``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not condition():
        if loop.time() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.001)


async def call_until_link_lost(
    call: Callable[[], Awaitable[object]], timeout_s: float = 2.0
) -> LinkLost:
    """Keep calling a device (as a control loop would, every 2 ms) until it raises
    ``LinkLost``; that error. AssertionError if it never comes."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        try:
            await call()
        except LinkLost as exc:
            return exc
        await asyncio.sleep(0.002)
    raise AssertionError(f"no LinkLost within {timeout_s} s")


async def unplug_when(
    robot: EmulatedRobot, board: BoardName, condition: Callable[[], bool], timeout_s: float = 5.0
) -> float:
    """Unplug ``board`` as soon as ``condition()`` holds; the loop time of the cut."""
    await wait_for(condition, timeout_s, f"the moment to unplug the {board} board")
    robot.board(board).unplug()
    return asyncio.get_running_loop().time()


def pulses_stopped_since(world: World, since_s: float) -> float:
    """Seconds from ``since_s`` until the plant's trace shows no pulses on either axis (and
    none again after); ``inf`` if they never stopped."""
    stopped_at = math.inf
    for sample in world.trace:
        if sample.t_s < since_s:
            continue
        moving = sample.pan_pulse_hz != 0.0 or sample.tilt_pulse_hz != 0.0
        if moving:
            stopped_at = math.inf
        elif stopped_at == math.inf:
            stopped_at = sample.t_s
    return stopped_at - since_s


async def arm_and_move(link: SerialLink, pan_sps: int, tilt_sps: int) -> None:
    """Enable both axes and set rates, straight over the link."""
    await link.request(wire.Enable(0b11), wire.Ack)
    await link.request(wire.SetRates(pan_sps, tilt_sps), wire.Ack)
