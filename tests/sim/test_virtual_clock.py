"""The simulator's virtual-time loop: looptime's timelines, real I/O and threads still served."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import looptime
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvestd import clock


async def _timeline(delays: list[list[float]]) -> list[tuple[int, float]]:
    """Each list of ``delays`` slept through by its own task: (task, loop time) at each wake,
    in the order they woke; a task also waits on a timeout that never fires."""
    loop = asyncio.get_running_loop()
    woke: list[tuple[int, float]] = []

    async def sleeper(k: int, steps: list[float]) -> None:
        for step in steps:
            await asyncio.sleep(step)
            woke.append((k, loop.time()))
        async with asyncio.timeout(1.5):
            await asyncio.sleep(0.0)
        woke.append((k, loop.time()))

    await asyncio.gather(*(sleeper(k, steps) for k, steps in enumerate(delays)))
    return woke


def _on_looptime(delays: list[list[float]]) -> list[tuple[int, float]]:
    """The same run on looptime's loop, set up as the simulator ran on it before."""
    loop = looptime.new_event_loop(start=0.0, noop_cycles=0)
    try:
        return loop.run_until_complete(_timeline(delays))
    finally:
        loop.close()


delays = st.lists(
    st.lists(
        st.one_of(
            st.floats(0.0, 2e-6),  # below and about the clock's 1 us: each still moves it
            st.floats(0.0, 0.02),
            st.sampled_from([0.0, 0.005, 1.0 / 3.0]),
        ),
        max_size=30,
    ),
    min_size=1,
    max_size=4,
)


@settings(max_examples=60, deadline=None)
@given(delays)
def test_timers_wake_at_the_times_and_in_the_order_they_did_on_looptime(
    delays: list[list[float]],
) -> None:
    ours = clock.run(_timeline(delays), realtime=False)
    assert ours == _on_looptime(delays)


def test_a_whole_harvests_worth_of_ticks_keeps_to_the_microsecond() -> None:
    async def ticks() -> float:
        loop = asyncio.get_running_loop()
        due = 0.0
        for _ in range(200 * 60):  # a minute of a 200 Hz loop on deadlines
            due += 0.005
            await asyncio.sleep(due - loop.time())
        return loop.time()

    assert clock.run(ticks(), realtime=False) == 60.0


def test_io_between_tasks_is_served_and_takes_no_virtual_time() -> None:
    async def exchange() -> tuple[list[bytes], float]:
        loop = asyncio.get_running_loop()
        ours, theirs = socket.socketpair()
        _, writer = await asyncio.open_connection(sock=ours)
        peer_reader, peer_writer = await asyncio.open_connection(sock=theirs)
        got = []
        for i in range(50):
            writer.write(b"%d\n" % i)
            got.append(await peer_reader.readline())
        for w in (writer, peer_writer):
            w.close()
            await w.wait_closed()
        return got, loop.time()

    got, elapsed = clock.run(exchange(), realtime=False)
    assert got == [b"%d\n" % i for i in range(50)]
    assert elapsed == 0.0


def test_the_clock_does_not_jump_past_a_timer_while_a_thread_works() -> None:
    async def main() -> tuple[float, float]:
        loop = asyncio.get_running_loop()
        later = asyncio.ensure_future(asyncio.sleep(10.0))
        await asyncio.to_thread(time.sleep, 0.2)
        thread_done = loop.time()
        await later
        return thread_done, loop.time()

    wall0 = time.monotonic()
    thread_done, end = clock.run(main(), realtime=False)
    assert time.monotonic() - wall0 >= 0.2  # the thread's work was waited for
    assert thread_done < 10.0  # ...before the clock moved to the pending timer
    assert end == 10.0


def test_with_nothing_scheduled_the_loop_waits_for_a_thread_to_call_it() -> None:
    async def main() -> float:
        loop = asyncio.get_running_loop()
        called = asyncio.Event()
        threading.Timer(0.1, loop.call_soon_threadsafe, (called.set,)).start()
        await called.wait()
        return loop.time()

    assert clock.run(main(), realtime=False) == 0.0


def test_which_loops_are_virtual_and_which_jump() -> None:
    virtual = clock.new_loop(False)
    wall = clock.new_loop(True)
    try:
        assert clock.is_virtual(virtual)
        assert clock.time_jumps(virtual)
        assert not clock.is_virtual(wall)
        assert not clock.time_jumps(wall)
    finally:
        virtual.close()
        wall.close()


@pytest.mark.parametrize("compacted", [False, True])
async def test_a_test_loop_of_looptimes_jumps_only_while_its_plugin_compacts_time(
    compacted: bool,
) -> None:
    loop = asyncio.get_running_loop()
    assert isinstance(loop, looptime.LoopTimeEventLoop)  # the plugin patches every test loop
    assert clock.is_virtual(loop)
    if compacted:
        with loop.looptime_enabled():
            assert clock.time_jumps(loop)
    else:
        assert not clock.time_jumps(loop)
