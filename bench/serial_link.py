"""The wire protocol's round trips over a pseudo-tty pair, and the control rates they allow.

The real serial link (pyserial-asyncio-fast) talks to the emulated boards over pseudo-ttys,
in one process on the wall clock. Measured: the round trip of single requests (p50/p99), and of
one control tick's device calls in each mode:

- S2 set-point: ``servos.set_velocity`` and ``counter.read`` (streamed counts), concurrently;
- host PI: the same, plus ``prismatic.read_position`` (streamed) and ``prismatic.set_valve``.

A pty moves bytes without a line rate, so those times are the processing (host and emulated
board, both Python: an upper bound for firmware that answers in microseconds). The wire time at
a baud rate is added from the bytes each tick puts on the line (``wire.wire_size``, 10 bits a
byte): the highest control rate is 1 / (wire time + measured p99 tick).

    .venv/bin/python bench/serial_link.py [--ticks 2000]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, show

from harvestd import clock
from harvestd.config import parse_config
from harvestd.drivers import wire
from harvestd.drivers.sim.emulated import EmulatedRobot, open_emulated_robot

BAUDS = (115200, 1_000_000)
TARGETS_HZ = {115200: 200.0, 1_000_000: 500.0}

CONFIG = """
drivers:
  kind: emulated
  emulator: {boot_s: 0.05}
  pulse_board: {stream_hz: 200.0}
  counter_board: {stream_hz: 500.0}
camera: {kind: sim}
sim: {realtime: true, trace_len: 0}
"""

# Bytes on the line per tick: (round trips: [(request, reply)], streamed frames per tick that
# share the board-to-host direction and may sit ahead of a reply).
PROFILES: dict[str, tuple[list[tuple[type[wire.Message], type[wire.Message]]], int]] = {
    "s2_setpoint": ([(wire.SetRates, wire.Ack)], wire.wire_size(wire.AnalogSample)),
    "host_pi": (
        [(wire.SetRates, wire.Ack), (wire.ValveVolts, wire.Ack)],
        wire.wire_size(wire.AnalogSample),
    ),
}


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


async def timed(call: Callable[[], Awaitable[Any]], n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        await call()
        out.append(time.perf_counter() - t0)
        await asyncio.sleep(0)
    return out


async def measure(ticks: int) -> dict[str, Any]:
    config = parse_config(CONFIG, "<bench>")
    async with open_emulated_robot(config) as robot:
        assert isinstance(robot, EmulatedRobot)
        pulse, counter = robot.links.pulse, robot.links.counter
        await asyncio.sleep(0.1)  # streams running
        requests = {
            "PING": await timed(lambda: pulse.request(wire.Ping(), wire.Ack), ticks),
            "SET_RATES": await timed(
                lambda: pulse.request(wire.SetRates(100, -100), wire.Ack), ticks
            ),
            "VALVE_VOLTS": await timed(
                lambda: pulse.request(wire.ValveVolts(5000), wire.Ack), ticks
            ),
            "READ_ANALOG": await timed(
                lambda: pulse.request(wire.ReadAnalog(), wire.Analog), ticks
            ),
            "READ_COUNTS": await timed(
                lambda: counter.request(wire.ReadCounts(), wire.Counts), ticks
            ),
        }

        async def s2_tick() -> None:
            await asyncio.gather(robot.servos.set_velocity(0.01, 0.0), robot.counter.read())

        async def host_pi_tick() -> None:
            async def carriage() -> None:
                await robot.prismatic.read_position()
                await robot.prismatic.set_valve(5.0)

            await asyncio.gather(
                robot.servos.set_velocity(0.01, 0.0), robot.counter.read(), carriage()
            )

        ticks_s = {
            "s2_setpoint": await timed(s2_tick, ticks),
            "host_pi": await timed(host_pi_tick, ticks),
        }
        await robot.servos.stop()
        stats = {"pulse": vars(pulse.stats).copy(), "counter": vars(counter.stats).copy()}
    return {"requests": requests, "ticks": ticks_s, "stats": stats}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000, help="samples per measurement")
    args = parser.parse_args()
    raw = clock.run(measure(args.ticks), realtime=True)

    rows = []
    requests_out = {}
    for name, samples in raw["requests"].items():
        p50, p99 = percentile(samples, 0.5) * 1e3, percentile(samples, 0.99) * 1e3
        requests_out[name] = {"p50_ms": p50, "p99_ms": p99, "n": len(samples)}
        rows.append([name, f"{p50:.3f}", f"{p99:.3f}", f"{statistics.fmean(samples) * 1e3:.3f}"])
    show(
        f"Request round trip over a pty (host + emulated board processing), {args.ticks} each",
        ["request", "p50 ms", "p99 ms", "mean ms"],
        rows,
    )

    profiles_out: dict[str, Any] = {}
    rows = []
    for profile, (trips, stream_bytes) in PROFILES.items():
        up = sum(wire.wire_size(req) for req, _ in trips)
        down = sum(wire.wire_size(rep) for _, rep in trips) + stream_bytes
        samples = raw["ticks"][profile]
        p50, p99 = percentile(samples, 0.5), percentile(samples, 0.99)
        entry: dict[str, Any] = {
            "host_to_board_bytes": up,
            "board_to_host_bytes": down,
            "tick_p50_ms": p50 * 1e3,
            "tick_p99_ms": p99 * 1e3,
        }
        for baud in BAUDS:
            # The round trips run one after another; a streamed frame may be ahead of a reply.
            wire_s = (up + down) * 10.0 / baud
            max_hz = 1.0 / (wire_s + p99)
            typical_hz = 1.0 / (wire_s + p50)
            fits = max_hz >= TARGETS_HZ[baud]
            entry[str(baud)] = {
                "wire_ms": wire_s * 1e3,
                "max_rate_hz": max_hz,
                "max_rate_hz_at_p50": typical_hz,
                "target_hz": TARGETS_HZ[baud],
                "fits": fits,
            }
            rows.append(
                [
                    profile,
                    f"{up} / {down}",
                    baud,
                    f"{wire_s * 1e3:.2f}",
                    f"{p50 * 1e3:.3f} / {p99 * 1e3:.3f}",
                    f"{typical_hz:.0f} / {max_hz:.0f}",
                    f"{TARGETS_HZ[baud]:.0f} {'yes' if fits else 'NO'}",
                ]
            )
        profiles_out[profile] = entry
    print()
    show(
        "Per control tick (bytes host->board / board->host; processing p50 / p99 over the pty; "
        "max Hz = 1 / (wire + processing), at the p50 and at the p99; the target must fit at "
        "the p99)",
        ["profile", "bytes", "baud", "wire ms", "proc ms", "max Hz", "target fits"],
        rows,
    )
    print(f"\nlink counters: {raw['stats']}")
    path = save(
        "serial_link",
        {"requests": requests_out, "profiles": profiles_out, "link_stats": raw["stats"]},
    )
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
