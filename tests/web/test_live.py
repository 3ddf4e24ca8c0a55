"""The dashboard's live streams: bounded queues that drop the oldest, a bounded state rate, a
bounded number of streams, and an end when the feed closes."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import pytest

from harvestd.events import PhaseEvent, StateEvent
from harvestd.web.live import LiveFeed, TooManyStreams


def parsed(chunk: bytes) -> list[tuple[str, dict[str, Any]]]:
    """The server-sent events in ``chunk``: (event name, data)."""
    out = []
    for block in chunk.decode().split("\n\n"):
        if not block:
            continue
        name, data = block.split("\n")
        assert name.startswith("event: ")
        assert data.startswith("data: ")
        out.append((name[7:], json.loads(data[6:])))
    return out


async def test_a_stream_gets_the_state_first_then_events_as_they_come() -> None:
    feed = LiveFeed(lambda: {"n": 1}, rate_hz=0.5, max_streams=4)
    stream = feed.stream()
    assert parsed(await anext(stream)) == [("state", {"n": 1})]
    waiting = asyncio.ensure_future(anext(stream))
    await asyncio.sleep(0.01)
    assert not waiting.done()  # nothing to tell, and the next state is 2 s away
    feed.publish(StateEvent("approaching"))
    got = parsed(await asyncio.wait_for(waiting, 1.0))
    assert got == [
        ("session", {"event": "state", "state": "approaching", "fault": None, "fault_kind": None})
    ]
    feed.close()
    with pytest.raises(StopAsyncIteration):
        await asyncio.wait_for(anext(stream), 1.0)
    assert feed.streams == 0


async def test_a_stream_that_is_not_read_keeps_only_the_newest_events() -> None:
    feed = LiveFeed(lambda: {}, rate_hz=0.5, max_streams=4, queue_max=5)
    stream = feed.stream()
    await anext(stream)  # the first state
    for k in range(100):  # nobody reads meanwhile: publish never waits
        feed.publish(PhaseEvent(f"phase-{k}", "start"))
    got = parsed(await anext(stream))
    assert [data["phase"] for _, data in got] == [f"phase-{k}" for k in range(95, 100)]
    await stream.aclose()
    assert feed.streams == 0


async def test_the_state_is_sent_at_most_at_its_rate() -> None:
    calls = 0

    def state() -> dict[str, int]:
        nonlocal calls
        calls += 1
        return {"n": calls}

    feed = LiveFeed(state, rate_hz=20.0, max_streams=4)
    stream = feed.stream()
    loop = asyncio.get_running_loop()
    start = loop.time()
    states = 0
    async for chunk in stream:
        states += sum(1 for name, _ in parsed(chunk) if name == "state")
        feed.publish(PhaseEvent("approach", "start"))  # events do not hurry the state
        if loop.time() - start >= 0.5:
            break
    await stream.aclose()
    assert 8 <= states <= 12  # 20 Hz over 0.5 s, give or take a tick of a loaded machine


async def test_streams_past_the_limit_are_refused_and_a_closed_feed_ends_them_all() -> None:
    feed = LiveFeed(lambda: {}, rate_hz=1.0, max_streams=2)
    first, second = feed.stream(), feed.stream()
    await anext(first)
    await anext(second)
    with pytest.raises(TooManyStreams, match="2 live streams already open"):
        await anext(feed.stream())
    await first.aclose()
    third = feed.stream()
    await anext(third)  # a slot came free
    feed.close()
    for stream in (second, third):
        with pytest.raises(StopAsyncIteration):
            await anext(stream)
    with pytest.raises(StopAsyncIteration):  # closed: none opens
        await anext(feed.stream())


def test_faults_and_stops_are_kept_for_the_page_newest_last() -> None:
    feed = LiveFeed(lambda: {}, rate_hz=1.0, max_streams=1)
    feed.publish(StateEvent("faulted", "estop: person", "estop"))
    feed.publish(StateEvent("unhomed"))
    feed.publish(StateEvent("stopped", "stop: operator stop", "stop"))
    assert [(f["state"], f["fault"], f["fault_kind"]) for f in feed.faults] == [
        ("faulted", "estop: person", "estop"),
        ("stopped", "stop: operator stop", "stop"),
    ]
