"""The ``firmware`` backend: the real serial code against the real firmware, in the loop.

The pulse board is the Uno's own image (``firmware/build/pulse_board.elf``) running on simavr at
16 MHz in ``firmware/build/avr_harness``, its UART0 on a pseudo-tty; the counter board is the
firmware's portable core built for the host, in the same process, behind a second pseudo-tty,
counting the step edges the simulated AVR produced. Neither is a Python model of the protocol.

The plant is the simulated ``World``: every ``drivers.firmware.tick_s`` it takes the step pulses
the AVR really made on each enabled axis (the ClearPath follows its step input), the valve
command the AVR wrote to its DAC and the vacuum relay's pin, and gives the AVR its ADC inputs
(the BTL6 and the pressure sensor, through the YAML scalings). Tests reach the HLFB and e-stop
inputs through ``FirmwareRobot.harness``.

Like the emulated boards, this needs the wall clock (``sim.realtime: true``): the harness paces
the AVR to it.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import tempfile
import tty
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path

import structlog

from harvestd.config import HarvestdConfig
from harvestd.drivers import wire
from harvestd.drivers.robot import open_devices, require_wall_clock
from harvestd.drivers.serial.backend import (
    BoardLinks,
    make_camera,
    start_boards,
)
from harvestd.drivers.sim.backend import SimRobot
from harvestd.drivers.sim.devices import SimPlatform
from harvestd.drivers.sim.world import World
from harvestd.errors import ConfigError
from harvestd.tasks import owned

log = structlog.get_logger(__name__)

_SOURCE_ROOT = Path(__file__).resolve().parents[3]


def firmware_path(name: str) -> Path:
    """``name`` from the working directory, else from the source tree."""
    path = Path(name)
    if path.is_absolute() or path.exists():
        return path
    return _SOURCE_ROOT / path


@dataclass(frozen=True, slots=True)
class PinState:
    """One report from the harness: AVR time and what its pins did."""

    t_us: int
    steps: tuple[int, int]  # pulses made so far, signed by the direction line
    enabled: tuple[bool, bool]
    valve_mv: int
    vacuum_on: bool


@dataclass(frozen=True, slots=True)
class StepStats:
    """Step edges of one axis since the last query, in AVR cycles (16 per microsecond)."""

    edges: int
    first_cycle: int
    last_cycle: int
    min_period: int
    max_period: int
    min_high: int
    max_high: int

    def rate_hz(self) -> float:
        if self.edges < 2 or self.last_cycle <= self.first_cycle:
            return 0.0
        return (self.edges - 1) * 16e6 / (self.last_cycle - self.first_cycle)


class AvrHarness:
    """The harness process: the simulated Uno and the counter core, each behind a pty."""

    def __init__(
        self, process: asyncio.subprocess.Process, pulse_path: Path, counter_path: Path
    ) -> None:
        self.process = process
        self.pulse_path = pulse_path
        self.counter_path = counter_path
        self.state: PinState | None = None
        self.reports = 0
        self._replies: asyncio.Queue[str] = asyncio.Queue()
        self._query = asyncio.Lock()

    def _send(self, line: str) -> None:
        stdin = self.process.stdin
        if stdin is not None and not stdin.is_closing():
            stdin.write(line.encode() + b"\n")

    async def read_reports(self) -> None:
        """Take the harness's lines until it ends."""
        stdout = self.process.stdout
        assert stdout is not None
        while line := (await stdout.readline()).decode():
            fields = line.split()
            if not fields:
                continue
            if fields[0] == "s" and len(fields) == 8:
                t, pan, tilt, pan_en, tilt_en, valve, vacuum = map(int, fields[1:])
                self.state = PinState(
                    t, (pan, tilt), (bool(pan_en), bool(tilt_en)), valve, bool(vacuum)
                )
                self.reports += 1
            else:
                self._replies.put_nowait(line.strip())

    # ------------------------------------------------------------ inputs

    def set_analog(self, btl6_mv: int, pressure_mv: int) -> None:
        self._send(f"a {btl6_mv} {pressure_mv}")

    def servo_fault(self, axis: int, on: bool) -> None:
        """That ClearPath drops out: its HLFB line deasserts (0 pan, 1 tilt)."""
        self._send(f"f {axis} {int(on)}")

    def estop(self, open_: bool) -> None:
        """The e-stop loop opened (True) or closed again."""
        self._send(f"e {int(open_)}")

    def press_reset(self) -> None:
        self._send("r")

    # ------------------------------------------------------------ measurements

    async def _ask(self, command: str, lines: int) -> list[str]:
        async with self._query:
            self._send(command)
            return [await asyncio.wait_for(self._replies.get(), 5.0) for _ in range(lines)]

    async def step_stats(self) -> tuple[StepStats, StepStats]:
        """Per axis, the step edges since the last call (and restart the count)."""
        out = []
        for line in await self._ask("m", 2):
            values = [int(v) for v in line.split()[2:]]
            out.append(StepStats(*values))
        return out[0], out[1]

    async def cpu(self) -> tuple[int, int, int, int]:
        """Since the last call: AVR cycles, of them those run with interrupts disabled (in an
        interrupt or a critical section), and the bytes into and out of its UART."""
        fields = (await self._ask("c", 1))[0].split()
        return int(fields[1]), int(fields[2]), int(fields[3]), int(fields[4])

    async def round_trip_cycles(self) -> int:
        """The last request's round trip on the AVR's UART, cycles."""
        return int((await self._ask("t", 1))[0].split()[1])

    async def stop(self) -> None:
        self._send("q")
        with contextlib.suppress(ProcessLookupError):
            try:
                await asyncio.wait_for(self.process.wait(), 2.0)
            except TimeoutError:
                self.process.kill()
                await self.process.wait()


@asynccontextmanager
async def open_harness(config: HarvestdConfig, *, fast: bool = False) -> AsyncIterator[AvrHarness]:
    """The harness running, its two ports behind ``<tmp>/pulse-board`` and ``<tmp>/counter-board``;
    stopped and removed on exit. ``fast``: the AVR runs as fast as it can (benchmarks)."""
    settings = config.drivers.firmware
    elf = firmware_path(settings.elf)
    binary = firmware_path(settings.harness)
    missing = [str(p) for p in (elf, binary) if not p.exists()]
    if missing:
        raise ConfigError(
            [f"drivers.firmware: {', '.join(missing)} not found (build it with `make firmware`)"]
        )
    args = [str(elf), "--boot-ms", str(round(settings.boot_s * 1000))]
    if fast:
        args.append("--fast")
    process = await asyncio.create_subprocess_exec(
        str(binary),
        *args,
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.DEVNULL,
    )
    folder = Path(tempfile.mkdtemp(prefix="harvestd-firmware-"))
    harness: AvrHarness | None = None
    try:
        assert process.stdout is not None
        ready = (await asyncio.wait_for(process.stdout.readline(), 10.0)).decode().split()
        if len(ready) != 3 or ready[0] != "ready":
            raise ConfigError([f"drivers.firmware: the harness did not start ({ready!r})"])
        pulse, counter = folder / "pulse-board", folder / "counter-board"
        pulse.symlink_to(ready[1])
        counter.symlink_to(ready[2])
        harness = AvrHarness(process, pulse, counter)
        async with owned(harness.read_reports(), name="firmware:harness"):
            yield harness
    finally:
        if harness is not None:
            await harness.stop()
        elif process.returncode is None:
            process.kill()
            await process.wait()
        shutil.rmtree(folder, ignore_errors=True)


class PlantCoupling:
    """What the AVR's pins do to the plant, and what the plant puts on its inputs."""

    def __init__(self, config: HarvestdConfig, world: World, harness: AvrHarness) -> None:
        self._config = config
        self._world = world
        self._harness = harness
        self._applied: tuple[int, int] | None = None
        self._valve_mv: int | None = None
        self._analog: tuple[int, int] | None = None

    def step(self) -> None:
        """The world is advanced to now: take the pins' news, give the inputs."""
        world = self._world
        state = self._harness.state
        if state is not None:
            if self._applied is None:
                self._applied = state.steps
            for index, axis in enumerate((world.pan, world.tilt)):
                delta = state.steps[index] - self._applied[index]
                if delta and state.enabled[index]:
                    # The ClearPath follows the pulses at its step input (none while disabled).
                    axis.generated += delta
                    axis.received += delta
                    axis.counted += delta
            self._applied = state.steps
            if state.valve_mv != self._valve_mv:
                self._valve_mv = state.valve_mv
                if self._config.arm.prismatic.mode == "s2_setpoint":
                    position = self._config.drivers.transducer.position_m(state.valve_mv)
                    world.carriage.set_setpoint(position)
                else:
                    world.carriage.set_volts(state.valve_mv / 1000.0)
            world.vacuum.on = state.vacuum_on
        drivers = self._config.drivers
        btl6 = round(drivers.transducer.millivolts(world.carriage.transducer_m()))
        pressure = round(drivers.pressure_sensor.millivolts(world.vacuum.read_kpa()))
        analog = (max(0, min(10000, btl6)), max(0, min(5000, pressure)))
        if analog != self._analog:
            self._analog = analog
            self._harness.set_analog(*analog)


async def _run_plant(world: World, coupling: PlantCoupling, tick_s: float) -> None:
    loop = asyncio.get_running_loop()
    while True:
        world.advance_to(loop.time())
        coupling.step()
        await asyncio.sleep(tick_s)


@dataclass(frozen=True, slots=True)
class FirmwareRobot(SimRobot):
    """The robot on the real firmware: the devices (real serial code), the world behind them,
    the harness (the AVR's inputs, measurements) and the host links (for their counters)."""

    harness: AvrHarness = field(kw_only=True)
    links: BoardLinks = field(kw_only=True)


@asynccontextmanager
async def open_firmware_robot(config: HarvestdConfig) -> AsyncIterator[FirmwareRobot]:
    """The harness, a world starting now coupled to its pins, and the serial backend's devices
    opened against its two ports (plus the simulated camera and platform)."""
    require_wall_clock("firmware", "the simulated AVR runs paced to it")
    async with AsyncExitStack() as stack:
        harness = await stack.enter_async_context(open_harness(config))
        world = World(config, start_s=asyncio.get_running_loop().time())
        coupling = PlantCoupling(config, world, harness)
        coupling.step()
        await stack.enter_async_context(
            owned(
                _run_plant(world, coupling, config.drivers.firmware.tick_s), name="firmware:plant"
            )
        )
        camera = make_camera(config, world)  # before the boards' links: see start_boards
        devices = await start_boards(
            stack,
            config,
            pulse_path=str(harness.pulse_path),
            counter_path=str(harness.counter_path),
        )
        robot = FirmwareRobot(
            **devices.robot_fields(),
            camera=camera,
            platform=SimPlatform(world, config),
            world=world,
            harness=harness,
            links=devices.links,
        )
        await open_devices(stack, robot)
        log.info("firmware.up", pulse=str(harness.pulse_path), counter=str(harness.counter_path))
        yield robot


class RawPort:
    """A board's port opened by hand, for tests and benchmarks that must own every byte on
    the line (no retries, no heartbeat, no re-arm behind their back)."""

    def __init__(self, path: Path) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.reader = wire.FrameReader()
        self.seq = 0

    def close(self) -> None:
        os.close(self.fd)

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)

    async def read_for(self, seconds: float) -> list[wire.Packet]:
        """Every valid frame that arrives within ``seconds``."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + seconds
        out: list[wire.Packet] = []
        while loop.time() < deadline:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                await asyncio.sleep(0.001)
                continue
            out += [p for p in self.reader.feed(data) if isinstance(p, wire.Packet)]
        return out

    async def request(self, message: wire.Message, timeout_s: float = 0.5) -> wire.Message:
        """Send ``message`` with the next seq; its reply (other frames are dropped)."""
        self.seq = (self.seq + 1) & 0xFF
        self.write(wire.encode(message, self.seq))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while loop.time() < deadline:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                await asyncio.sleep(0.0005)
                continue
            for item in self.reader.feed(data):
                if (
                    isinstance(item, wire.Packet)
                    and item.seq == self.seq
                    and wire.is_reply(item.message.TYPE)
                ):
                    return item.message
        raise TimeoutError(f"no reply to {message.NAME} within {timeout_s} s")

    async def wait_ready(self, timeout_s: float = 3.0) -> wire.Ready:
        """The READY of a board that has just reset."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while loop.time() < deadline:
            for packet in await self.read_for(0.01):
                if isinstance(packet.message, wire.Ready):
                    return packet.message
        raise TimeoutError("no READY")
