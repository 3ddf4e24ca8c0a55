"""The ``emulated`` backend: the real serial code against emulated boards over pseudo-ttys.

Each board is a pseudo-tty pair (``os.openpty``): the emulator keeps the master end, the serial
link opens the slave through a stable symlink (as ``/dev/serial/by-id/`` names a real board), so
an unplug and replug keep the path. The firmware (``firmware.py``) moves the same simulated
``World`` the ``sim`` backend uses; one owned task advances it every ``drivers.emulator.tick_s``
and runs the boards' watchdogs and streams. The camera is ``SimCamera`` on the same world.

Pseudo-tty I/O happens on the wall clock, so this backend needs ``sim.realtime: true``: on
virtual time the loop jumps ahead to the next timer while bytes are still in the kernel, and
every reply times out.

``EmulatedBoard`` takes faults for tests: ``unplug``/``replug`` (the master closed; a new pty
behind the same path), ``send_garbage``, ``drop_replies``, ``corrupt_replies``,
``delay_replies``, ``answer_as`` (the wrong board) and ``reset``. The world's ``link-loss``
fault silences a board the same way (bytes in and out dropped).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import shutil
import tempfile
import tty
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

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
from harvestd.drivers.sim.firmware import (
    BoardFirmware,
    CounterBoardFirmware,
    PulseBoardFirmware,
    garbage,
)
from harvestd.drivers.sim.world import World
from harvestd.tasks import owned

log = structlog.get_logger(__name__)

BoardName = Literal["pulse", "counter"]


class EmulatedBoard:
    """One emulated board behind a pseudo-tty whose slave is reached at ``path``."""

    def __init__(
        self,
        name: BoardName,
        firmware: BoardFirmware,
        world: World,
        path: Path,
        *,
        resets_on_open: bool,
        boot_s: float,
        seed: int,
    ) -> None:
        self.name = name
        self.firmware = firmware
        self.path = path
        self.resets_on_open = resets_on_open
        self.boot_s = boot_s
        self.bytes_in = 0
        self.bytes_out = 0
        self.host_opens = 0
        self._world = world
        self._rng = random.Random(seed)
        self._master: int | None = None
        self._host_open = False
        self._booting_until: float | None = None
        self._drop = 0
        self._corrupt = 0
        self._delay_s = 0.0
        self._delayed: list[asyncio.TimerHandle] = []
        self._ready_frame = b""

    # ------------------------------------------------------------ the cable

    @property
    def plugged(self) -> bool:
        return self._master is not None

    @property
    def host_open(self) -> bool:
        """Whether the host has the port open (seen from this end)."""
        return self._host_open

    def plug(self) -> None:
        """A new pty behind ``path``: raw (8-bit clean from the first byte), waiting for the
        host to open it."""
        if self._master is not None:
            return
        master, slave = os.openpty()
        tty.setraw(slave)
        slave_path = os.ttyname(slave)
        os.close(slave)  # the host opens it by path; until then the master reads EIO
        os.set_blocking(master, False)
        self._master = master
        self._host_open = False
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        self.path.symlink_to(slave_path)

    def unplug(self) -> None:
        """Pull the cable: the host's port reads end-of-file, the path disappears. The board
        keeps running on its own supply (its watchdog then makes it safe)."""
        master, self._master = self._master, None
        self._host_open = False
        self._booting_until = None
        for handle in self._delayed:
            handle.cancel()
        self._delayed.clear()
        if master is None:
            return
        with contextlib.suppress(ValueError, OSError):
            asyncio.get_running_loop().remove_reader(master)
        os.close(master)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def replug(self) -> None:
        self.unplug()
        self.plug()

    # ------------------------------------------------------------ faults

    def reset(self) -> None:
        """Press the reset button: the board reboots and, after ``boot_s``, says READY."""
        self._boot()

    def answer_as(self, kind: wire.BoardKind | None) -> None:
        """Answer HELLO (and READY) as ``kind``; None: as itself."""
        self.firmware.answer_as = kind

    def send_garbage(self, n: int) -> None:
        """``n`` random bytes on the line now."""
        self._write(garbage(self._rng, n))

    def drop_replies(self, n: int) -> None:
        """Run the next ``n`` requests but lose their replies."""
        self._drop += n

    def corrupt_replies(self, n: int) -> None:
        """Flip a bit in the next ``n`` replies (their CRC fails at the host)."""
        self._corrupt += n

    def delay_replies(self, delay_s: float) -> None:
        """Hold every reply ``delay_s`` before sending it (0: no delay)."""
        self._delay_s = max(0.0, delay_s)

    # ------------------------------------------------------------ bytes

    def _silenced(self) -> bool:
        return self._world.faults.link_lost(self.name)

    def _boot(self) -> None:
        ready = self.firmware.reset()
        self._booting_until = asyncio.get_running_loop().time() + self.boot_s
        self._ready_frame = ready

    def _on_host_open(self) -> None:
        loop = asyncio.get_running_loop()
        assert self._master is not None
        self._host_open = True
        self.host_opens += 1
        loop.add_reader(self._master, self._on_readable)
        if self.resets_on_open:
            self._boot()  # DTR toggles on open: the Uno resets

    def _on_host_close(self) -> None:
        self._host_open = False
        if self._master is not None:
            asyncio.get_running_loop().remove_reader(self._master)

    def _read(self) -> bytes | None:
        """Bytes from the host, b"" if none, None if the host has the port closed."""
        if self._master is None:
            return None
        try:
            return os.read(self._master, 4096)
        except BlockingIOError:
            return b""
        except OSError:  # EIO: no process has the slave open
            return None

    def _on_readable(self) -> None:
        data = self._read()
        if data is None:
            self._on_host_close()
            return
        self._handle(data)

    def _handle(self, data: bytes) -> None:
        if not data:
            return
        self.bytes_in += len(data)
        if self._booting_until is not None or self._silenced():
            return  # the bootloader, or a dead line, eats it
        self._world.advance_to(asyncio.get_running_loop().time())
        reply = self.firmware.receive(data)
        if not reply:
            return
        if self._drop:
            self._drop -= 1
            return
        if self._corrupt:
            self._corrupt -= 1
            reply = _flip_bit(reply)
        if self._delay_s > 0.0:
            loop = asyncio.get_running_loop()
            now = loop.time()
            self._delayed = [h for h in self._delayed if h.when() > now]
            self._delayed.append(loop.call_later(self._delay_s, self._write, reply))
        else:
            self._write(reply)

    def _write(self, data: bytes) -> None:
        if self._master is None or not self._host_open or not data:
            return
        try:
            written = os.write(self._master, data)
        except (BlockingIOError, OSError):
            return  # a full or hung-up line loses bytes, as a UART would
        self.bytes_out += written

    def poll(self, now: float) -> None:
        """The board's main loop, once per emulator tick (the world is advanced to ``now``). It
        runs whether or not a host is connected: unplugged, the watchdog still trips and the
        stream goes nowhere."""
        if self._master is not None and not self._host_open:
            data = self._read()
            if data is not None:
                self._on_host_open()
                self._handle(data)
        if self._booting_until is not None:
            if now < self._booting_until:
                return
            self._booting_until = None
            if not self._silenced():
                self._write(self._ready_frame)
        out = self.firmware.tick()
        if out and not self._silenced():
            self._write(out)


def _flip_bit(frames: bytes) -> bytes:
    """The first frame of ``frames`` with one bit flipped inside it (never into a 0x00)."""
    data = bytearray(frames)
    index = max(0, min(len(data) - 2, len(data) // 2))
    flipped = data[index] ^ 0x01
    data[index] = flipped if flipped else data[index] ^ 0x02
    return bytes(data)


@dataclass(frozen=True, slots=True)
class EmulatedRobot(SimRobot):
    """The robot on the emulated boards: the devices (real serial code), the world behind
    them, the two boards (for faults) and the host links (for their counters)."""

    pulse_board: EmulatedBoard = field(kw_only=True)
    counter_board: EmulatedBoard = field(kw_only=True)
    links: BoardLinks = field(kw_only=True)

    def board(self, name: BoardName) -> EmulatedBoard:
        return self.pulse_board if name == "pulse" else self.counter_board


async def _run_boards(world: World, boards: tuple[EmulatedBoard, ...], tick_s: float) -> None:
    loop = asyncio.get_running_loop()
    while True:
        now = loop.time()
        world.advance_to(now)
        for board in boards:
            board.poll(now)
        await asyncio.sleep(tick_s)


@asynccontextmanager
async def open_emulated_boards(
    config: HarvestdConfig, world: World
) -> AsyncIterator[tuple[EmulatedBoard, EmulatedBoard]]:
    """Both boards plugged in behind ``<tmp>/pulse-board`` and ``<tmp>/counter-board``, and the
    task that runs them; unplugged, stopped and removed on exit."""
    emulator = config.drivers.emulator
    folder = Path(tempfile.mkdtemp(prefix="harvestd-emulated-"))
    pulse = EmulatedBoard(
        "pulse",
        PulseBoardFirmware(world, config),
        world,
        folder / "pulse-board",
        resets_on_open=config.drivers.pulse_board.wait_ready,
        boot_s=emulator.boot_s,
        seed=config.sim.seed,
    )
    counter = EmulatedBoard(
        "counter",
        CounterBoardFirmware(world, config),
        world,
        folder / "counter-board",
        resets_on_open=config.drivers.counter_board.wait_ready,
        boot_s=emulator.boot_s,
        seed=config.sim.seed + 1,
    )
    try:
        pulse.plug()
        counter.plug()
        async with owned(
            _run_boards(world, (pulse, counter), emulator.tick_s), name="emulated:boards"
        ):
            yield pulse, counter
    finally:
        pulse.unplug()
        counter.unplug()
        shutil.rmtree(folder, ignore_errors=True)


@asynccontextmanager
async def open_emulated_robot(config: HarvestdConfig) -> AsyncIterator[EmulatedRobot]:
    """A world starting now, both boards emulated on it, and the serial backend's devices
    opened against their pseudo-ttys (plus the simulated camera and platform)."""
    require_wall_clock("emulated")
    world = World(config, start_s=asyncio.get_running_loop().time())
    # Made before the boards run: the simulated camera's set-up holds the loop ~0.1 s, as long
    # as the boards' watchdog, which would trip between a link coming up and its first command.
    camera = make_camera(config, world)
    async with AsyncExitStack() as stack:
        pulse, counter = await stack.enter_async_context(open_emulated_boards(config, world))
        devices = await start_boards(
            stack, config, pulse_path=str(pulse.path), counter_path=str(counter.path)
        )
        robot = EmulatedRobot(
            **devices.robot_fields(),
            camera=camera,
            platform=SimPlatform(world, config),
            world=world,
            pulse_board=pulse,
            counter_board=counter,
            links=devices.links,
        )
        await open_devices(stack, robot)
        log.info("emulated.up", pulse=str(pulse.path), counter=str(counter.path))
        yield robot
