"""Helpers for tests on the real firmware in the loop (``drivers.kind: firmware``).

``firmware_config`` is the wall-clock configuration of ``configs/firmware.yaml`` with a short
boot; ``RawPort`` is a bare client on a board's pseudo-tty, for the tests that must put exact
bytes on the line (no retries, no heartbeat, no re-arm behind their back).
"""

from __future__ import annotations

import asyncio
import os
import tty
from pathlib import Path

import yaml

from harvestd.config import HarvestdConfig, parse_config
from harvestd.drivers import wire

REPO = Path(__file__).resolve().parents[2]

# A shared CI machine runs the AVR, the host and the perception workers on two cores: the
# watchdog and the loop's overrun limit leave room for the host's scheduling stalls.
BASE_YAML = """
drivers:
  kind: firmware
  firmware: {boot_s: 0.05}
  link: {reply_timeout_ms: 50, watchdog_ms: 300, heartbeat_ms: 25, backoff_initial_s: 0.05,
         backoff_max_s: 0.2}
control:
  max_overruns_in_row: 60
pick:
  timeouts: {detecting_s: 60.0}
sim:
  realtime: true
"""


def firmware_config(extra: str = "") -> HarvestdConfig:
    """``configs/firmware.yaml`` with the settings above, then ``extra`` merged per section."""
    data = yaml.safe_load((REPO / "configs" / "firmware.yaml").read_text())
    for overlay in (yaml.safe_load(BASE_YAML), yaml.safe_load(extra) or {}):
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
    return parse_config(yaml.safe_dump(data), "<test>")


class RawPort:
    """One board's port opened by hand: frames out, every decoded frame (or error) in."""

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
        raise AssertionError(f"no reply to {message.NAME} within {timeout_s} s")

    async def wait_ready(self, timeout_s: float = 3.0) -> wire.Ready:
        """The READY of a board that has just reset."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while loop.time() < deadline:
            for packet in await self.read_for(0.01):
                if isinstance(packet.message, wire.Ready):
                    return packet.message
        raise AssertionError("no READY")
