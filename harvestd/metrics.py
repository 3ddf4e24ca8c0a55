"""The daemon's Prometheus metrics (``/metrics`` on the dashboard's address).

One ``CollectorRegistry`` per service, never the process-wide one. Counters and histograms are
fed by the session's events and records as they happen (a few increments per pick); the rest
is read at scrape time from what the daemon keeps anyway: the state, the control loop's tick
counts, the serial links' counters, the last camera frame. Nothing here runs on the control
path.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Histogram,
    generate_latest,
)
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.metrics_core import Metric
from prometheus_client.registry import Collector

from harvestd.errors import FaultKind
from harvestd.events import Event, RecordEvent, StateEvent
from harvestd.fsm import HALTED_STATES, STATES
from harvestd.ports import PickLogWriter
from harvestd.records import OPTIONAL_PHASES, OUTCOMES, PHASES, PickRecord, SessionRecord
from harvestd.report import moved

if TYPE_CHECKING:
    from harvestd.vision import LastSight

CONTENT_TYPE = CONTENT_TYPE_LATEST  # of what ``exposition()`` returns

CYCLE_BUCKETS_S = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 15.0, 20.0, 30.0, 60.0)
PHASE_BUCKETS_S = (0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0)
COMMIT_BUCKETS_S = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0)

# A serial link's counters (``LinkStats`` fields), as harvestd_link_<name>_total{link}.
LINK_COUNTERS: Mapping[str, str] = {
    "frames_tx": "frames sent",
    "frames_rx": "frames received whole",
    "crc_errors": "frames whose CRC failed (the reader resynchronised at the next delimiter)",
    "framing_errors": "frames that could not be decoded (resynchronised at the next delimiter)",
    "garbage_bytes": "bytes dropped while resynchronising",
    "timeouts": "requests the board did not answer in time",
    "retries": "requests sent again",
    "losses": "times the link was lost",
}
# ``LoopStats.summary`` keys of the last move, as harvestd_control_loop_period_error_seconds.
PERIOD_ERROR_STATS: Mapping[str, str] = {
    "p50": "period_error_p50_ms",
    "p99": "period_error_p99_ms",
    "max": "period_error_max_ms",
}


@dataclass(frozen=True, slots=True)
class LiveReadings:
    """What the scrape reads from the daemon, at ``now_s`` (loop clock): the state, the control
    loop (ticks and overruns over every move, counted as they happen; the last move's timing,
    ms), the links' counters and the last frame perception was given."""

    now_s: float
    state: str
    loop_ticks: int
    loop_overruns: int
    loop_timing: Mapping[str, float]
    link_stats: Mapping[str, object]
    last_sight: LastSight | None


class _Live(Collector):
    """Gauges and counters read at scrape time."""

    def __init__(self, read: Callable[[], LiveReadings]) -> None:
        self._read = read

    def collect(self) -> Iterator[Metric]:
        r = self._read()
        state = GaugeMetricFamily(
            "harvestd_state", "1 for the pick session's present state", labels=["state"]
        )
        for name in STATES:
            state.add_metric([name], 1.0 if name == r.state else 0.0)
        yield state
        yield CounterMetricFamily(
            "harvestd_control_loop_ticks", "control-loop ticks over the moves", r.loop_ticks
        )
        yield CounterMetricFamily(
            "harvestd_control_loop_overruns",
            "control-loop deadlines missed over the moves",
            r.loop_overruns,
        )
        error = GaugeMetricFamily(
            "harvestd_control_loop_period_error_seconds",
            "lateness of the control loop's wake-ups after their deadlines, over the last move",
            labels=["stat"],
        )
        if r.loop_timing:
            for stat, key in PERIOD_ERROR_STATS.items():
                error.add_metric([stat], r.loop_timing.get(key, 0.0) / 1e3)
        yield error
        for field, help_text in LINK_COUNTERS.items():
            family = CounterMetricFamily(f"harvestd_link_{field}", help_text, labels=["link"])
            for link, stats in r.link_stats.items():
                family.add_metric([link.replace(" ", "_")], float(getattr(stats, field)))
            yield family
        age = GaugeMetricFamily(
            "harvestd_camera_frame_age_seconds",
            "age of the last camera frame when perception was given it",
        )
        frames = GaugeMetricFamily(
            "harvestd_camera_last_frame_timestamp_seconds",
            "Unix time perception was last given a camera frame",
        )
        if r.last_sight is not None:
            age.add_metric([], max(0.0, r.last_sight.taken_s - r.last_sight.frame.stamp_s))
            frames.add_metric([], time.time() - (r.now_s - r.last_sight.taken_s))
        yield age
        yield frames


class ServiceMetrics:
    """A service's metrics: ``observe(event, record)`` for each session event, ``timed(log)``
    around the pick log, ``exposition()`` for a scrape."""

    def __init__(self, read: Callable[[], LiveReadings]) -> None:
        self.registry = CollectorRegistry()
        self.picks = Counter(
            "harvestd_picks",
            "pick attempts by outcome (every record, refused targets included)",
            ["outcome"],
            registry=self.registry,
        )
        self.cycle = Histogram(
            "harvestd_pick_cycle_seconds",
            "cycle time of the attempts that moved (an approach began), retries included",
            buckets=CYCLE_BUCKETS_S,
            registry=self.registry,
        )
        self.phase = Histogram(
            "harvestd_pick_phase_seconds",
            "each phase's duration in an attempt (detect and plan: its share of the survey)",
            ["phase"],
            buckets=PHASE_BUCKETS_S,
            registry=self.registry,
        )
        self.faults = Counter(
            "harvestd_faults",
            "faults and stops entered, by kind",
            ["kind"],
            registry=self.registry,
        )
        self.commit = Histogram(
            "harvestd_picklog_commit_seconds",
            "time a pick waits for its record to be committed to the pick log",
            buckets=COMMIT_BUCKETS_S,
            registry=self.registry,
        )
        for outcome in OUTCOMES:  # every series from the start: rate() needs a first zero
            self.picks.labels(outcome)
        for phase in (*PHASES, *OPTIONAL_PHASES):
            self.phase.labels(phase)
        for kind in FaultKind:
            self.faults.labels(str(kind))
        self.registry.register(_Live(read))

    def observe(self, event: Event, record: PickRecord | None) -> None:
        """Count ``event``; ``record`` is a record event's pick record (None if not kept)."""
        if isinstance(event, StateEvent):
            if event.state in HALTED_STATES and event.fault_kind is not None:
                self.faults.labels(event.fault_kind).inc()
        elif isinstance(event, RecordEvent):
            self.picks.labels(event.outcome).inc()
            if record is not None:
                if moved(record):
                    self.cycle.observe(record.cycle_s)
                for phase, seconds in record.phases_s.items():
                    self.phase.labels(phase).observe(seconds)

    def timed(self, picklog: PickLogWriter) -> PickLogWriter:
        """``picklog``, its commits timed into ``harvestd_picklog_commit_seconds``."""
        return _TimedPickLog(picklog, self.commit)

    def exposition(self) -> bytes:
        """The text format of every metric, for a scrape."""
        return generate_latest(self.registry)


class _TimedPickLog:
    def __init__(self, inner: PickLogWriter, histogram: Histogram) -> None:
        self._inner = inner
        self._histogram = histogram

    async def commit_pick(self, record: PickRecord) -> None:
        started = time.perf_counter()
        await self._inner.commit_pick(record)
        self._histogram.observe(time.perf_counter() - started)

    def write_session(self, record: SessionRecord) -> None:
        self._inner.write_session(record)


__all__ = ["CONTENT_TYPE", "LiveReadings", "ServiceMetrics"]
