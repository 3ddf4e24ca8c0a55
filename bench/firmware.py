"""The firmware measured on its own pins: the Uno's image under simavr (``firmware/``).

- step-rate accuracy and quantisation per axis: the rate the simulated AVR's step pin really
  made (edges counted over a window, in AVR cycles) against the requested rate and against the
  rate the axis's timer can make (its quantisation);
- the highest clean step rate per axis (an image with the ceiling lifted; clean: the measured
  rate within 0.5 % of the timer's and no period longer than 1.5 nominal ones), and the share of
  the CPU spent with interrupts off (in the step interrupts, mostly) at the highest rates;
- the request round trip on the AVR's UART at 115200 and 1,000,000 baud (AVR cycles from the
  first byte of the request into the UART to the reply's delimiter out of it);
- the bytes per control tick on the pulse board's line with harvestd's own serial code at
  200 Hz (S2 set-point mode, streams on), against docs/protocol.md section 9.

    make firmware && .venv/bin/python bench/firmware.py
"""

from __future__ import annotations

import argparse
import asyncio
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, say, show

from harvestd import clock
from harvestd.config import HarvestdConfig, parse_config
from harvestd.drivers import wire
from harvestd.drivers.sim.avr import AvrHarness, RawPort, open_firmware_robot, open_harness
from harvestd.drivers.sim.servo import PAN_TIMER, TILT_TIMER

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "firmware" / "build"
RATES = (1, 10, 61, 100, 245, 1000, 3000, 7000, 10000, 20000, 30000, 40000, 50000)
CLEAN_RATES = (50000, 60000, 80000, 100000, 125000, 150000, 200000, 250000)
F_CPU = 16e6


def config(elf: Path | None = None) -> HarvestdConfig:
    firmware = {"boot_s": 0.05}
    if elf is not None:
        firmware["elf"] = str(elf)  # type: ignore[assignment]
    text = f"""
drivers:
  kind: firmware
  firmware: {firmware}
  link: {{watchdog_ms: 300, heartbeat_ms: 25}}
sim:
  realtime: true
"""
    return parse_config(text, "<bench>")


def producible(rate: int, axis: int) -> float:
    """The rate the firmware's timer set-up makes for ``rate`` (the plant's own model of it)."""
    return (PAN_TIMER if axis == 0 else TILT_TIMER).rate(rate)


async def _armed(harness: AvrHarness) -> RawPort:
    port = RawPort(harness.pulse_path)
    await port.wait_ready()
    await port.request(wire.Hello())
    await port.request(wire.Configure(10000, 0, 0))
    await port.request(wire.Enable(0b11))
    return port


async def rates() -> list[dict[str, Any]]:
    out = []
    async with open_harness(config()) as harness:
        port = await _armed(harness)
        for rate in RATES:
            await port.request(wire.SetRates(rate, rate))
            await asyncio.sleep(max(0.05, 2.0 / rate))
            await harness.step_stats()
            await asyncio.sleep(min(2.0, max(0.2, 40.0 / rate)))
            for axis, stats in enumerate(await harness.step_stats()):
                made = stats.rate_hz()
                nominal = F_CPU / producible(rate, axis)
                out.append(
                    {
                        "axis": "pan" if axis == 0 else "tilt",
                        "requested_sps": rate,
                        "timer_sps": producible(rate, axis),
                        "measured_sps": made,
                        "quantisation_pct": 100.0 * (producible(rate, axis) - rate) / rate,
                        "error_vs_timer_pct": (
                            100.0 * (made - producible(rate, axis)) / producible(rate, axis)
                            if made
                            else None
                        ),
                        "edges": stats.edges,
                        "period_min_max_pct": [
                            100.0 * stats.min_period / nominal if stats.edges > 1 else None,
                            100.0 * stats.max_period / nominal if stats.edges > 1 else None,
                        ],
                        "pulse_high_us": stats.min_high / 16.0,
                    }
                )
        port.close()
    return out


async def _clean_case(
    harness: AvrHarness, port: RawPort, pan_sps: int, tilt_sps: int, label: str
) -> list[dict[str, Any]]:
    """One setting of the rates; [] when the board stopped answering (its CPU saturated)."""
    try:
        await port.request(wire.SetRates(pan_sps, tilt_sps))
    except TimeoutError:
        return []
    await asyncio.sleep(0.05)
    await harness.step_stats()
    await harness.cpu()
    await asyncio.sleep(0.2)
    stats = await harness.step_stats()
    cycles, masked, _, _ = await harness.cpu()
    rows = []
    for axis, rate in ((0, pan_sps), (1, tilt_sps)):
        if rate == 0:
            continue
        want = producible(rate, axis)
        made = stats[axis].rate_hz()
        nominal = F_CPU / want
        rows.append(
            {
                "axes": label,
                "axis": "pan" if axis == 0 else "tilt",
                "requested_sps": rate,
                "timer_sps": want,
                "measured_sps": made,
                "max_period_pct": 100.0 * stats[axis].max_period / nominal,
                "clean": bool(made)
                and abs(made - want) / want < 0.005
                and stats[axis].max_period <= 1.5 * nominal,
                "cpu_interrupts_pct": 100.0 * masked / cycles,
            }
        )
    return rows


async def clean() -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    elf = BUILD / "bench" / "pulse_board_unlimited.elf"
    for label in ("pan alone", "tilt alone", "both"):
        async with open_harness(config(elf)) as harness:
            port = await _armed(harness)
            for rate in CLEAN_RATES:
                pan = rate if label != "tilt alone" else 0
                tilt = rate if label != "pan alone" else 0
                rows = await _clean_case(harness, port, pan, tilt, label)
                if not rows:
                    out.append({"axes": label, "requested_sps": rate, "answered": False})
                    break
                out += rows
                if not all(r["clean"] for r in rows):
                    break
            port.close()
    return out


async def round_trips(samples: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    images = {
        115200: BUILD / "pulse_board.elf",
        1_000_000: BUILD / "bench" / "pulse_board_1000000.elf",
    }
    for baud, elf in images.items():
        async with open_harness(config(elf)) as harness:
            port = await _armed(harness)
            entry = {}
            for message in (wire.Ping(), wire.SetRates(1000, -1000), wire.ReadAnalog()):
                cycles = []
                for _ in range(samples):
                    await port.request(message)
                    await asyncio.sleep(0.002)
                    cycles.append(await harness.round_trip_cycles())
                ms = sorted(c / 16e3 for c in cycles)
                up, down = wire.wire_size(type(message)), 0
                reply = wire.Analog if isinstance(message, wire.ReadAnalog) else wire.Ack
                down = wire.wire_size(reply)
                entry[message.NAME] = {
                    "p50_ms": ms[len(ms) // 2],
                    "p99_ms": ms[min(len(ms) - 1, int(0.99 * len(ms)))],
                    "line_ms": (up + down) * 10 / baud * 1e3,
                }
            await port.request(wire.SetRates(0, 0))
            port.close()
            out[str(baud)] = entry
    return out


async def bytes_per_tick(ticks: int) -> dict[str, Any]:
    cfg = config()
    async with open_firmware_robot(cfg) as robot:
        harness = robot.harness
        loop = asyncio.get_running_loop()
        period = cfg.control.period_s
        await asyncio.sleep(0.2)
        await harness.cpu()
        start = loop.time()
        for k in range(ticks):
            await robot.servos.set_velocity(0.05 * (1 if k % 2 else -1), 0.02)
            await robot.counter.read()
            await asyncio.sleep(max(0.0, start + (k + 1) * period - loop.time()))
        elapsed = loop.time() - start
        _, _, into, out_of = await harness.cpu()
        await robot.servos.stop()
    return {
        "ticks": ticks,
        "tick_hz": ticks / elapsed,
        "host_to_board_bytes_per_tick": into / ticks,
        "board_to_host_bytes_per_tick": out_of / ticks,
        "protocol_md_s2_setpoint": {"up": 14, "down": "8 + at most one ANALOG_STREAM 16"},
    }


async def measure(samples: int, ticks: int) -> dict[str, Any]:
    return {
        "rates": await rates(),
        "clean": await clean(),
        "round_trip": await round_trips(samples),
        "bytes_per_tick": await bytes_per_tick(ticks),
    }


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:+.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=200, help="round trips per request")
    parser.add_argument("--ticks", type=int, default=400, help="control ticks for the bytes")
    args = parser.parse_args()
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "all", "bench-elfs"], check=True)
    raw = clock.run(measure(args.samples, args.ticks), realtime=True)

    rows = [
        [
            r["axis"],
            r["requested_sps"],
            f"{r['timer_sps']:.2f}",
            f"{r['measured_sps']:.2f}",
            _pct(r["quantisation_pct"]),
            _pct(r["error_vs_timer_pct"]),
            "/".join("-" if v is None else f"{v:.0f}" for v in r["period_min_max_pct"]),
        ]
        for r in raw["rates"]
    ]
    show(
        "Step rate per axis, from the simulated AVR's pins (quant: the timer's rate against the "
        "asked one; err: measured against the timer's; period: shortest / longest edge-to-edge "
        "period, % of nominal)",
        ["axis", "asked", "timer", "measured", "quant %", "err %", "period %"],
        rows,
    )
    print()
    rows = [
        [
            r["axes"],
            r["axis"],
            r["requested_sps"],
            f"{r['measured_sps']:.0f}",
            f"{r['max_period_pct']:.0f}",
            "yes" if r["clean"] else "no",
            f"{r['cpu_interrupts_pct']:.1f}",
        ]
        if "clean" in r
        else [r["axes"], "-", r["requested_sps"], "no reply", "-", "no", "-"]
        for r in raw["clean"]
    ]
    show(
        "Highest clean rate (a bench image with the ceiling lifted; clean: within 0.5 % of the "
        "timer's rate, no period over 1.5 nominal; irq cpu: cycles with interrupts off)",
        ["axes", "axis", "asked", "measured", "max period %", "clean", "irq cpu %"],
        rows,
    )
    print()
    rows = [
        [baud, name, f"{v['p50_ms']:.3f}", f"{v['p99_ms']:.3f}", f"{v['line_ms']:.3f}"]
        for baud, entry in raw["round_trip"].items()
        for name, v in entry.items()
    ]
    show(
        f"Round trip on the AVR's UART, {args.samples} samples (first byte of the request in to "
        "the reply's delimiter out)",
        ["baud", "request", "p50 ms", "p99 ms", "bytes on the line ms"],
        rows,
    )
    b = raw["bytes_per_tick"]
    print()
    say(
        f"Bytes per control tick at {b['tick_hz']:.0f} Hz, harvestd's serial code in S2 "
        f"set-point mode: {b['host_to_board_bytes_per_tick']:.1f} up, "
        f"{b['board_to_host_bytes_per_tick']:.1f} down (docs/protocol.md 9: 14 up, 8 + <=16 "
        "down)."
    )
    print(f"\nwrote {save('firmware', raw)}")


if __name__ == "__main__":
    main()
