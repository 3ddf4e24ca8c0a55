"""``harvestd run --http`` on the simulated robot: the dashboard announced, its token file,
commands refused without the token (nothing moves), a pick over HTTP counted in ``/metrics``,
its record and trace, the frame of a survey, and a taken port refused before bring-up."""

from __future__ import annotations

import io
import socket
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest
from PIL import Image

from harvestd.config import HarvestdConfig
from tests.service.test_daemon import REACHABLE, DaemonProcess, status
from tests.web.metrics_text import samples
from tests.web.served import HttpDaemon

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[HttpDaemon]:
    with HttpDaemon(tmp_path_factory.mktemp("hw")) as d:
        yield d


@pytest.fixture
def idle(daemon: HttpDaemon) -> HttpDaemon:
    """The shared daemon, idle (a test before may have left it faulted or stopped)."""
    if status(daemon)["state"] != "idle":
        reply = daemon.command({"request": "reset"})
        assert (reply.status, reply.json()["state"]) == (200, "idle"), reply.json()
    return daemon


def metrics(d: HttpDaemon) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    reply = d.get("metrics")
    assert reply.status == 200
    assert reply.headers["Content-Type"].startswith("text/plain; version=")
    return samples(reply.body.decode())


def test_the_dashboard_is_announced_and_its_token_file_is_the_owners_alone(
    daemon: HttpDaemon,
) -> None:
    assert daemon.url.startswith("http://127.0.0.1:")
    [announced] = [e for e in daemon.log() if e["event"] == "dashboard listening"]
    assert announced["url"] == daemon.url
    assert announced["token_file"] == str(daemon.token_path)
    assert stat.S_IMODE(daemon.token_path.stat().st_mode) == 0o600
    assert daemon.token not in daemon.log_path.read_text()  # the log never shows it
    page = daemon.get("")
    assert page.status == 200
    assert b"not the hardware e-stop" in page.body


def test_a_command_without_the_token_is_refused_and_nothing_moves(idle: HttpDaemon) -> None:
    before = status(idle)
    refused = [
        idle.command({"request": "pick", "at": list(REACHABLE)}, token=None),
        idle.command({"request": "home"}, token="guessed"),
        idle.command({"request": "estop"}, token=None),
    ]
    after = status(idle)
    assert [r.status for r in refused] == [401, 403, 401]
    assert [r.json()["error"]["code"] for r in refused] == [
        "unauthorized",
        "forbidden",
        "unauthorized",
    ]
    assert (after["state"], after["counts"], after["busy"]) == ("idle", before["counts"], None)
    for joint in ("pan_deg", "tilt_deg"):  # counted: exact
        assert after["joints"][joint] == pytest.approx(before["joints"][joint], abs=1e-9)
    # The BTL6 reading: its noise may flip it by a step of its resolution.
    step = HarvestdConfig().sim.carriage.transducer_resolution_m
    assert after["joints"]["prismatic_m"] == pytest.approx(
        before["joints"]["prismatic_m"], abs=step + 1e-9
    )


def test_a_pick_over_http_is_counted_by_outcome_with_its_record_and_trace(
    idle: HttpDaemon,
) -> None:
    before = metrics(idle)
    reply = idle.command({"request": "pick", "at": list(REACHABLE), "id": "web-1"})
    assert reply.status == 200, reply.json()
    body = reply.json()
    [record] = body["records"]
    assert (body["ok"], body["id"], body["state"]) == (True, "web-1", "idle")
    after = metrics(idle)
    outcome = (("outcome", record["outcome"]),)
    assert after[("harvestd_picks_total", outcome)] == before[("harvestd_picks_total", outcome)] + 1
    total = sum(v for (name, _), v in after.items() if name == "harvestd_picks_total")
    assert total == status(idle)["counts"]["attempts"]
    cycles = ("harvestd_pick_cycle_seconds_count", ())
    assert after[cycles] == before[cycles] + 1
    cycle_sum = ("harvestd_pick_cycle_seconds_sum", ())
    assert after[cycle_sum] - before[cycle_sum] == pytest.approx(record["cycle_s"])
    commits = ("harvestd_picklog_commit_seconds_count", ())
    assert after[commits] >= before[commits] + 1
    assert after[("harvestd_control_loop_ticks_total", ())] > before.get(
        ("harvestd_control_loop_ticks_total", ()), 0.0
    )
    assert after[("harvestd_state", (("state", "idle"),))] == 1.0

    listed = idle.get("api/picks?limit=1").json()["picks"]
    assert [p["pick_id"] for p in listed] == [record["pick_id"]]
    assert "trace" not in listed[0]
    full = idle.get("api/picks/" + record["pick_id"]).json()
    trace = full["trace"]
    lengths = {len(series) for series in trace.values()}
    assert len(lengths) == 1
    assert lengths.pop() > 100  # 1.5 s at 200 Hz
    assert trace["y_ref_m"][-1] == pytest.approx(REACHABLE[1], abs=1e-3)  # where it was sent
    assert trace["z_ref_m"][-1] == pytest.approx(REACHABLE[2], abs=1e-3)
    assert idle.get("api/picks/nope").status == 404


def test_a_survey_leaves_its_frame_with_the_apples_it_found(idle: HttpDaemon) -> None:
    reply = idle.command({"request": "pick"})
    assert reply.status == 200, reply.json()
    state = idle.get("api/state").json()
    frame = state["frame"]
    assert frame is not None
    assert (frame["width_px"], frame["height_px"]) == (1280, 720)
    assert frame["seconds_ago"] >= 0.0
    for seen in frame["sightings"]:
        x0, y0, x1, y1 = seen["box_px"]
        assert 0 <= x0 < x1 <= 1280
        assert 0 <= y0 < y1 <= 720
    assert len(frame["sightings"]) >= len(reply.json()["records"])
    jpeg = idle.get("api/frame.jpg")
    assert (jpeg.status, jpeg.headers["Content-Type"]) == (200, "image/jpeg")
    assert Image.open(io.BytesIO(jpeg.body)).size == (640, 360)
    age = metrics(idle)[("harvestd_camera_frame_age_seconds", ())]
    assert 0.0 <= age < 30.0


def test_a_port_already_taken_is_refused_before_the_robot_is_brought_up(
    tmp_path: Path,
) -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        d = DaemonProcess(tmp_path, "", args=("--http", f"127.0.0.1:{port}"))
        try:
            code = d.wait_exit()
        finally:
            d.close()
    assert code == 2
    [error] = [e for e in d.log() if e["event"] == "cannot start"]
    assert error["error"].startswith(f"--http 127.0.0.1:{port}: cannot listen:")
    events = {e["event"] for e in d.log()}
    assert "starting" in events
    assert not events & {"state", "ready", "dashboard listening"}  # nothing was brought up
    assert not (tmp_path / "http.token").exists()
