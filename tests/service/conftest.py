"""Shared builders for the service tests: pick records with known values, a logging reset."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Iterator

import pytest
import structlog

from harvestd.records import Miss, Outcome, PickRecord, Trace


def make_trace(n: int = 50, period_s: float = 0.005) -> Trace:
    """A tracking trace of ``n`` ticks: the reference ramps, the mouth lags it by 1 mm, the
    carriage runs from 0.20 m to 0.31 m, the pan and tilt from 0 by 0.002 and -0.001 rad a
    tick."""
    trace = Trace()
    for k in range(n):
        t = 10.0 + k * period_s
        y_ref, z_ref = 0.10 + 0.001 * k, 0.20 - 0.0005 * k
        carriage = 0.20 + 0.11 * k / max(n - 1, 1)
        trace.append(
            t,
            mouth=(0.64 + carriage, y_ref - 0.001, z_ref + 0.001),
            ref_yz=(y_ref, z_ref),
            joints=(0.002 * k, -0.001 * k, carriage),
            w_pan=0.05 * k,
            w_tilt=-0.02 * k,
        )
    return trace


def make_record(
    pick_id: str,
    outcome: Outcome = "picked",
    *,
    session_id: str = "s1",
    wall_time: float = 1_700_000_000.0,
    trace: bool = False,
    phases: dict[str, float] | None = None,
    error_m: float | None = 0.004,
    fault: str | None = None,
    attempt: int = 1,
) -> PickRecord:
    """A fully populated record (every field set), for round trips and reports."""
    return PickRecord(
        pick_id=pick_id,
        session_id=session_id,
        wall_time=wall_time,
        outcome=outcome,
        attempt=attempt,
        law="lyapunov",
        target_camera_m=(0.05, -0.1, 0.92),
        target_base_m=(0.95, 0.12, 0.18),
        detection_score=0.87,
        joints_target=(7.5, -4.25, 0.31),
        joints_final=(7.48, -4.2, 0.305),
        approach_error_m=error_m,
        true_error=Miss(0.0061, 0.0052, 0.0032),
        tube_to_apple=Miss(0.0083, 0.0071, 0.0043),
        phases_s=dict(phases) if phases is not None else {"detect": 0.3, "approach": 2.0},
        pick_order="tour",
        queue_index=1,
        fault=fault,
        trace=make_trace() if trace else None,
    )


@pytest.fixture(scope="session")
def fonts_loaded() -> None:
    """matplotlib keeps the font files it has used open for the life of the process (its font
    cache): load them once before the leak check of the first test that draws."""
    from io import BytesIO

    from harvestd.plots import plot_report, plot_trace
    from harvestd.report import summarize

    record = make_record("p0", trace=True)
    plot_report([record], summarize([record]), BytesIO())
    plot_trace(record, BytesIO())


@pytest.fixture
def clean_logging() -> Iterator[None]:
    """Restore the root logger and structlog's defaults after a test that configures logging."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    library_levels = {name: logging.getLogger(name).level for name in ("transitions", "serial")}
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
    for name, lib_level in library_levels.items():
        logging.getLogger(name).setLevel(lib_level)
    structlog.reset_defaults()
    structlog.contextvars.clear_contextvars()


@pytest.fixture(scope="session", autouse=True)
def _no_implicit_event_loop() -> None:
    """pytest-asyncio 1.5 calls ``asyncio.get_event_loop()`` around each async test; on 3.11 that
    creates a loop nobody closes if no loop was ever set in the thread (a sync test ran first),
    and its ResourceWarning then fails the session. Marking the loop as set (to None) makes
    ``get_event_loop()`` raise instead, which pytest-asyncio handles."""
    asyncio.set_event_loop(None)
