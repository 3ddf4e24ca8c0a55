"""Fuzzing the control socket: mutated valid request lines parse to a request or a typed
error, never an exception; and a burst of malformed lines through the real server, in front of
a session on the simulated robot, moves nothing and leaves ``status`` answering.

(Random bytes and random JSON objects into the parser are in ``tests/service/test_api_parser.py``.)
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import random
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from harvestd.api import (
    REQUEST_NAMES,
    ControlClient,
    ControlServer,
    EstopRequest,
    HomeRequest,
    PickRequest,
    Request,
    ResetRequest,
    StopRequest,
    parse_request,
)
from harvestd.config import parse_config
from harvestd.control.kinematics import Point
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.errors import ApiError, ReplyCode
from harvestd.session import PickSession
from harvestd.vision import PerceptionRunner
from tests.fuzz.mutations import EDITS, apply_edits, random_edits

VALID_LINES = (
    b'{"request": "pick", "at": [0.95, 0.1, 0.05], "id": 1}',
    b'{"request": "pick"}',
    b'{"request": "status", "id": "cli-7"}',
    b'{"request": "home", "id": 2}',
    b'{"request": "stop"}',
    b'{"request": "estop", "reason": "hand in the tree", "id": 3}',
    b'{"request": "reset", "id": 4}',
    b'{"request": "watch"}',
)


@settings(max_examples=500, deadline=None)
@given(st.sampled_from(VALID_LINES), EDITS)
def test_a_mutated_request_is_a_request_or_a_typed_error(line: bytes, edits: list[Any]) -> None:
    mutated = apply_edits(line, edits)
    parsed = parse_request(mutated)
    if isinstance(parsed, tuple):
        error, request_id = parsed
        assert isinstance(error, ApiError)
        assert error.code in (ReplyCode.BAD_REQUEST, ReplyCode.UNKNOWN_REQUEST)
        assert request_id is None or isinstance(request_id, int | str)
        return
    # The edits left a valid request: it is one of the known kinds, and says what it parsed.
    assert parsed.request in REQUEST_NAMES
    assert parse_request(parsed.model_dump_json(exclude_none=True).encode()) == parsed


class SessionDesk:
    """The requests, straight onto a pick session (no daemon): what each kind was asked."""

    def __init__(self, session: PickSession) -> None:
        self.session = session
        self.asked: Counter[str] = Counter()

    async def handle(self, request: Request) -> Mapping[str, Any]:
        self.asked[request.request] += 1
        s = self.session
        if isinstance(request, PickRequest) and request.at is not None:
            record = await s.pick_at(Point(*request.at))
            return {"outcome": record.outcome}
        if isinstance(request, PickRequest | HomeRequest):
            await s.home()
        elif isinstance(request, StopRequest):
            s.request_stop()
        elif isinstance(request, EstopRequest):
            await s.estop(request.reason or "e-stop")
        elif isinstance(request, ResetRequest):
            await s.reset()
        return {"state": s.state, "fault": s.fault_reason}


def malformed_batch(n: int, seed: int) -> list[bytes]:
    """``n`` mutated request lines that the parser refuses (seeded); blank lines are allowed
    between requests and get no reply, so none is blank."""
    rng = random.Random(seed)
    out: list[bytes] = []
    while len(out) < n:
        line = apply_edits(rng.choice(VALID_LINES), random_edits(rng)).replace(b"\n", b" ")
        if line.strip() and isinstance(parse_request(line), tuple):
            out.append(line)
    return out


async def test_malformed_requests_through_the_server_move_nothing(tmp_path: Path) -> None:
    config = parse_config("sim:\n  seed: 5\n", "<fuzz>")
    lines = malformed_batch(300, seed=7)
    async with open_sim_robot(config) as robot, PerceptionRunner(config) as locate:
        session = PickSession(config, robot, locate)
        desk = SessionDesk(session)
        server = ControlServer(tmp_path / "run" / "control.sock", desk)
        async with server:
            reader, writer = await asyncio.open_unix_connection(server.path)
            codes: Counter[str] = Counter()
            try:
                for i, line in enumerate(lines):
                    writer.write(line + b"\n")
                    reply = json.loads(await asyncio.wait_for(reader.readline(), 2.0))
                    assert reply["ok"] is False, (line, reply)
                    codes[reply["error"]["code"]] += 1
                    if i % 50 == 0:  # the server still serves the session between them
                        writer.write(b'{"request": "status", "id": "probe"}\n')
                        probe = json.loads(await asyncio.wait_for(reader.readline(), 2.0))
                        assert probe == {
                            "ok": True,
                            "id": "probe",
                            "state": "unhomed",
                            "fault": None,
                        }
            finally:
                writer.close()
                with contextlib.suppress(OSError):
                    await writer.wait_closed()
            async with await ControlClient.connect(server.path) as client:
                status = await client.status()
        robot.world.advance_to(asyncio.get_running_loop().time())
        trace = list(robot.world.trace)
    assert status["state"] == "unhomed"  # nothing homed it: nothing moved
    assert set(codes) <= {str(ReplyCode.BAD_REQUEST), str(ReplyCode.UNKNOWN_REQUEST)}
    assert sum(codes.values()) == len(lines)
    assert server.error_counts[ReplyCode.BAD_REQUEST] + server.error_counts[
        ReplyCode.UNKNOWN_REQUEST
    ] == len(lines)
    # Only the status probes reached the session; the plant never moved.
    assert set(desk.asked) == {"status"}
    assert trace, "the plant was never advanced"
    assert all(s.pan_pulse_hz == 0.0 and s.tilt_pulse_hz == 0.0 for s in trace)
    assert not any(s.vacuum_on for s in trace)
    assert {round(s.carriage_m, 6) for s in trace} == {config.arm.home.prismatic_m}
