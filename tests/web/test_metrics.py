"""The service's Prometheus metrics from events, records and what the daemon keeps."""

from __future__ import annotations

import asyncio
import contextlib

import numpy as np

from harvestd.drivers import Frame, Intrinsics
from harvestd.drivers.serial.diagnostics import LinkStats
from harvestd.errors import FaultKind, PickLogError
from harvestd.events import PhaseEvent, RecordEvent, StateEvent
from harvestd.metrics import LiveReadings, ServiceMetrics
from harvestd.records import OPTIONAL_PHASES, OUTCOMES, PHASES, PickRecord, SessionRecord
from harvestd.vision import LastSight
from tests.service.conftest import make_record
from tests.web.metrics_text import families, samples

NO_LABELS: tuple[tuple[str, str], ...] = ()


def readings(**changes: object) -> LiveReadings:
    base: dict[str, object] = {
        "now_s": 100.0,
        "state": "idle",
        "loop_ticks": 0,
        "loop_overruns": 0,
        "loop_timing": {},
        "link_stats": {},
        "last_sight": None,
    }
    base.update(changes)
    return LiveReadings(**base)  # type: ignore[arg-type]


def text(metrics: ServiceMetrics) -> str:
    return metrics.exposition().decode()


def test_every_outcome_and_fault_kind_has_a_series_from_the_start() -> None:
    s = samples(text(ServiceMetrics(readings)))
    for outcome in OUTCOMES:
        assert s[("harvestd_picks_total", (("outcome", outcome),))] == 0.0
    for kind in FaultKind:
        assert s[("harvestd_faults_total", (("kind", str(kind)),))] == 0.0
    assert s[("harvestd_pick_cycle_seconds_count", NO_LABELS)] == 0.0
    for phase in (*PHASES, *OPTIONAL_PHASES):  # the marker's phases too, run or not yet
        assert s[("harvestd_pick_phase_seconds_count", (("phase", phase),))] == 0.0
    assert ("harvestd_camera_frame_age_seconds", NO_LABELS) not in s  # no frame yet


def test_records_count_by_outcome_and_feed_the_cycle_and_phase_histograms() -> None:
    metrics = ServiceMetrics(readings)
    phases = {"detect": 0.3, "plan": 0.01, "approach": 2.0, "detach": 1.0, "return": 1.9}
    picked = make_record("s1-0001", "picked", phases={**phases, "release": 0.2})
    slipped = make_record("s1-0002", "slipped", phases={**phases, "detach": 0.5})
    refused = make_record("s1-0003", "unreachable", phases={})  # nothing moved
    for record in (picked, slipped, refused):
        metrics.observe(RecordEvent(record.pick_id, record.outcome), record)
    metrics.observe(PhaseEvent("approach", "start"), None)  # not counted anywhere
    s = samples(text(metrics))
    assert s[("harvestd_picks_total", (("outcome", "picked"),))] == 1.0
    assert s[("harvestd_picks_total", (("outcome", "slipped"),))] == 1.0
    assert s[("harvestd_picks_total", (("outcome", "unreachable"),))] == 1.0
    assert s[("harvestd_pick_cycle_seconds_count", NO_LABELS)] == 2.0  # those that moved
    assert s[("harvestd_pick_cycle_seconds_sum", NO_LABELS)] == picked.cycle_s + slipped.cycle_s
    assert s[("harvestd_pick_cycle_seconds_bucket", (("le", "5.0"),))] == 1.0  # 4.71 s, 5.41 s
    assert s[("harvestd_pick_cycle_seconds_bucket", (("le", "6.0"),))] == 2.0
    assert s[("harvestd_pick_phase_seconds_count", (("phase", "approach"),))] == 2.0
    assert s[("harvestd_pick_phase_seconds_sum", (("phase", "approach"),))] == 4.0
    assert s[("harvestd_pick_phase_seconds_count", (("phase", "release"),))] == 1.0


def test_faults_and_stops_are_counted_once_as_each_is_entered() -> None:
    metrics = ServiceMetrics(readings)
    metrics.observe(StateEvent("approaching"), None)
    metrics.observe(StateEvent("faulted", "estop: person", "estop"), None)
    metrics.observe(StateEvent("unhomed"), None)
    metrics.observe(StateEvent("stopped", "stop: operator stop", "stop"), None)
    s = samples(text(metrics))
    assert s[("harvestd_faults_total", (("kind", "estop"),))] == 1.0
    assert s[("harvestd_faults_total", (("kind", "stop"),))] == 1.0
    assert sum(v for (name, _), v in s.items() if name == "harvestd_faults_total") == 2.0


def test_pick_log_commits_are_timed_and_a_failed_one_is_not() -> None:
    class Log:
        def __init__(self) -> None:
            self.sessions: list[SessionRecord] = []

        async def commit_pick(self, record: PickRecord) -> None:
            await asyncio.sleep(0.02)
            if record.outcome == "fault":
                raise PickLogError("disk full")

        def write_session(self, record: SessionRecord) -> None:
            self.sessions.append(record)

    async def main() -> None:
        inner = Log()
        timed = metrics.timed(inner)
        await timed.commit_pick(make_record("s1-0001"))
        with contextlib.suppress(PickLogError):
            await timed.commit_pick(make_record("s1-0002", "fault"))
        session = SessionRecord("s1", 0.0, "<test>", "lyapunov")
        timed.write_session(session)
        assert inner.sessions == [session]

    metrics = ServiceMetrics(readings)
    asyncio.run(main())
    s = samples(text(metrics))
    assert s[("harvestd_picklog_commit_seconds_count", NO_LABELS)] == 1.0
    assert 0.02 <= s[("harvestd_picklog_commit_seconds_sum", NO_LABELS)] < 1.0


def test_the_scrape_reads_the_state_loop_links_and_last_frame() -> None:
    pulse = LinkStats(frames_tx=120, frames_rx=118, crc_errors=2, garbage_bytes=31, retries=1)
    counter = LinkStats(frames_rx=400, framing_errors=1, losses=1)
    frame = Frame(
        rgb=np.zeros((4, 4, 3), dtype=np.uint8),
        depth_m=np.zeros((4, 4), dtype=np.float32),
        intrinsics=Intrinsics(4, 4, 4.0, 4.0, 2.0, 2.0),
        stamp_s=99.5,
    )
    live = readings(
        state="approaching",
        loop_ticks=1200,
        loop_overruns=3,
        loop_timing={
            "period_error_p50_ms": 0.1,
            "period_error_p99_ms": 0.9,
            "period_error_max_ms": 2.5,
        },
        link_stats={"pulse board": pulse, "counter board": counter},
        last_sight=LastSight(frame, (), taken_s=99.75),
    )
    exposition = text(ServiceMetrics(lambda: live))
    s = samples(exposition)
    assert s[("harvestd_state", (("state", "approaching"),))] == 1.0
    assert sum(v for (name, _), v in s.items() if name == "harvestd_state") == 1.0
    assert s[("harvestd_control_loop_ticks_total", NO_LABELS)] == 1200.0
    assert s[("harvestd_control_loop_overruns_total", NO_LABELS)] == 3.0
    assert s[("harvestd_control_loop_period_error_seconds", (("stat", "p99"),))] == 0.9e-3
    assert s[("harvestd_control_loop_period_error_seconds", (("stat", "max"),))] == 2.5e-3
    assert s[("harvestd_link_crc_errors_total", (("link", "pulse_board"),))] == 2.0
    assert s[("harvestd_link_garbage_bytes_total", (("link", "pulse_board"),))] == 31.0
    assert s[("harvestd_link_framing_errors_total", (("link", "counter_board"),))] == 1.0
    assert s[("harvestd_link_losses_total", (("link", "counter_board"),))] == 1.0
    assert s[("harvestd_camera_frame_age_seconds", NO_LABELS)] == 0.25
    kinds = families(exposition)
    assert kinds["harvestd_link_crc_errors"] == "counter"
    assert kinds["harvestd_pick_cycle_seconds"] == "histogram"
    assert kinds["harvestd_camera_frame_age_seconds"] == "gauge"


def test_registries_are_per_service_not_the_process_wide_one() -> None:
    first, second = ServiceMetrics(readings), ServiceMetrics(readings)
    first.observe(RecordEvent("s1-0001", "picked"), None)
    assert samples(text(first))[("harvestd_picks_total", (("outcome", "picked"),))] == 1.0
    assert samples(text(second))[("harvestd_picks_total", (("outcome", "picked"),))] == 0.0
