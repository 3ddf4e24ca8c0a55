"""The deadline ticker: exact deadlines on virtual time, the overrun policy, timerfd on Linux."""

from __future__ import annotations

import asyncio
import sys

import pytest

from harvestd import clock
from harvestd.control.loop import LoopCounts, Ticker
from harvestd.errors import Fault, FaultKind


def test_ticks_land_on_the_deadline_grid_on_virtual_time() -> None:
    async def main() -> list[float]:
        async with Ticker(0.005, 3) as ticker:
            start = asyncio.get_running_loop().time()
            wakes = []
            for _ in range(400):
                tick = await ticker.next()
                wakes.append(tick.now_s - start)
                await asyncio.sleep(0.001)  # some work that takes loop time
            return wakes

    wakes = clock.run(main(), realtime=False)
    assert wakes == pytest.approx([0.005 * (i + 1) for i in range(400)], abs=1e-9)


def test_overruns_are_counted_and_the_grid_keeps_its_phase() -> None:
    async def main() -> tuple[list[float], int]:
        async with Ticker(0.005, 3) as ticker:
            start = asyncio.get_running_loop().time()
            wakes = []
            for i in range(10):
                tick = await ticker.next()
                wakes.append(round(tick.now_s - start, 6))
                if i == 4:
                    await asyncio.sleep(0.012)  # misses two deadlines
            return wakes, ticker.stats.overruns

    wakes, overruns = clock.run(main(), realtime=False)
    assert overruns == 1
    assert wakes[:5] == [0.005, 0.01, 0.015, 0.02, 0.025]
    assert wakes[5] == 0.04  # 0.030 and 0.035 skipped, still on the 5 ms grid
    assert all(round(w / 0.005, 6).is_integer() for w in wakes)


def test_too_many_overruns_in_a_row_fault() -> None:
    async def main() -> int:
        async with Ticker(0.005, 3) as ticker:
            for _ in range(10):
                await ticker.next()
                await asyncio.sleep(0.006)  # every tick too slow
        return ticker.stats.overruns

    with pytest.raises(Fault, match="missed 4 deadlines in a row") as overrun:
        clock.run(main(), realtime=False)
    assert overrun.value.kind is FaultKind.OVERRUN  # a timing fault, not a bug


def test_counts_sum_over_tickers_and_keep_a_loop_an_overrun_fault_cut_short() -> None:
    counts = LoopCounts()

    async def good_loop() -> None:
        async with Ticker(0.005, 3, counts=counts) as ticker:
            for _ in range(5):
                await ticker.next()

    async def slow_loop() -> None:
        async with Ticker(0.005, 3, counts=counts) as ticker:
            for _ in range(10):
                await ticker.next()
                await asyncio.sleep(0.006)  # every tick too slow: the fault on the 4th in a row

    clock.run(good_loop(), realtime=False)
    with pytest.raises(Fault):
        clock.run(slow_loop(), realtime=False)
    # 5 ticks, then 1 good and 3 late ones before the 4th late call raised
    assert (counts.ticks, counts.overruns) == (5 + 4, 4)


def test_one_good_tick_resets_the_run() -> None:
    async def main() -> int:
        async with Ticker(0.005, 2) as ticker:
            for i in range(30):
                await ticker.next()
                if i % 3 != 2:
                    await asyncio.sleep(0.006)
        return ticker.stats.worst_overrun_run

    assert clock.run(main(), realtime=False) == 2


@pytest.mark.wallclock
@pytest.mark.skipif(sys.platform != "linux", reason="timerfd is Linux-only")
def test_real_time_uses_timerfd_and_never_wakes_early() -> None:
    async def main() -> tuple[bool, list[float]]:
        async with Ticker(0.002, 1000) as ticker:
            early = []
            for _ in range(100):
                tick = await ticker.next()
                early.append(tick.due_s - tick.now_s)
            return ticker.uses_timerfd, early

    uses_timerfd, early = clock.run(main(), realtime=True)
    assert uses_timerfd
    assert max(early) <= 0.0


def test_period_must_be_positive() -> None:
    with pytest.raises(ValueError, match="period_s"):
        Ticker(0.0, 1)


@pytest.mark.parametrize("samples", [0, 7])
def test_timing_samples_are_bounded_and_the_counts_still_cover_every_tick(samples: int) -> None:
    async def main() -> Ticker:
        async with Ticker(0.005, 3, timing_samples=samples) as ticker:
            for i in range(20):
                await ticker.next()
                if i == 10:
                    await asyncio.sleep(0.012)  # one overrun
        return ticker

    ticker = clock.run(main(), realtime=False)
    assert (ticker.stats.ticks, ticker.stats.overruns) == (20, 1)
    assert len(ticker.stats.lateness_s) == samples
    assert len(ticker.stats.compute_s) == samples
    assert ticker.stats.summary()["ticks"] == 20.0


def test_timing_samples_must_not_be_negative() -> None:
    with pytest.raises(ValueError, match="timing_samples"):
        Ticker(0.005, 3, timing_samples=-1)
