"""The serial code opens and closes ports (and the RealSense starts its pipeline) in the loop's
default executor; its idle worker threads live until the loop shuts it down. Shut it down at
the end of each async test here, inside the test's loop, so the leak check sees only threads
that are really left behind."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest


@pytest.fixture(autouse=True)
async def _shut_down_default_executor() -> AsyncIterator[None]:
    yield
    await asyncio.get_running_loop().shutdown_default_executor()
