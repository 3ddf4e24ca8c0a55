"""Logging: JSON lines with a journald priority prefix off a TTY, the console on one, library
records routed through the same formatter."""

from __future__ import annotations

import io
import json
import logging

import pytest
import structlog

from harvestd.logs import configure_logging, get_logger, priority

pytestmark = pytest.mark.usefixtures("clean_logging")


class FakeTTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def lines(stream: io.StringIO) -> list[tuple[int, dict[str, object]]]:
    """(priority, JSON object) of each line; fails if a line is not ``<N>{json}``."""
    out = []
    for line in stream.getvalue().splitlines():
        assert line.startswith("<"), line
        head, _, body = line.partition(">")
        out.append((int(head[1:]), json.loads(body)))
    return out


def test_json_lines_carry_the_journald_priority_of_their_level() -> None:
    stream = io.StringIO()
    configure_logging(stream=stream, level="DEBUG", cache_logger_on_first_use=False)
    log = get_logger("harvestd.test")
    log.debug("d")
    log.info("i", error_mm=1.5)
    log.warning("w")
    log.error("e")
    log.critical("c")
    got = lines(stream)
    assert [(p, e["event"], e["level"]) for p, e in got] == [
        (7, "d", "debug"),
        (6, "i", "info"),
        (4, "w", "warning"),
        (3, "e", "error"),
        (2, "c", "critical"),
    ]
    assert got[1][1]["error_mm"] == 1.5
    assert got[1][1]["logger"] == "harvestd.test"
    assert str(got[1][1]["timestamp"]).endswith("Z")


def test_library_records_come_out_as_json_through_the_same_formatter() -> None:
    stream = io.StringIO()
    configure_logging(stream=stream, cache_logger_on_first_use=False)
    logging.getLogger("serial.threaded").warning("port %s gone", "/dev/ttyACM0")
    logging.getLogger("transitions.core").info("Entered state approaching")  # below WARNING
    logging.getLogger("transitions.core").error("callback failed")
    logging.getLogger("harvestd.something").debug("below INFO")
    got = lines(stream)
    assert [(p, e["logger"], e["event"]) for p, e in got] == [
        (4, "serial.threaded", "port /dev/ttyACM0 gone"),
        (3, "transitions.core", "callback failed"),
    ]


def test_exceptions_are_rendered_into_the_json_line() -> None:
    stream = io.StringIO()
    configure_logging(stream=stream, cache_logger_on_first_use=False)
    try:
        raise ZeroDivisionError("tilt gain")
    except ZeroDivisionError:
        get_logger("harvestd.test").exception("loop crashed")
    ((prio, event),) = lines(stream)
    assert prio == 3
    assert "ZeroDivisionError: tilt gain" in str(event["exception"])


def test_console_renderer_on_a_tty() -> None:
    stream = FakeTTY()
    configure_logging(stream=stream, cache_logger_on_first_use=False)
    get_logger("harvestd.test").info("homed", pan_deg=0.0)
    logging.getLogger("serial").warning("garbage byte")
    text = stream.getvalue()
    for part in ("homed", "pan_deg", "garbage byte"):
        assert part in text
    assert not text.startswith("<")
    with pytest.raises(json.JSONDecodeError):
        json.loads(text.splitlines()[0])


def test_explicit_json_flag_wins_over_the_tty_check() -> None:
    stream = FakeTTY()
    configure_logging(json=True, stream=stream, cache_logger_on_first_use=False)
    get_logger("harvestd.test").info("x")
    assert lines(stream)[0][1]["event"] == "x"


def test_reconfiguring_replaces_the_handler_instead_of_adding_one() -> None:
    first, second = io.StringIO(), io.StringIO()
    configure_logging(stream=first, cache_logger_on_first_use=False)
    configure_logging(stream=second, cache_logger_on_first_use=False)
    get_logger("harvestd.test").info("once")
    assert first.getvalue() == ""
    assert len(lines(second)) == 1


@pytest.mark.parametrize("cache", [False, True])
def test_logger_caching_is_switchable_and_capture_works_without_it(cache: bool) -> None:
    configure_logging(stream=io.StringIO(), cache_logger_on_first_use=cache)
    assert structlog.get_config()["cache_logger_on_first_use"] is cache
    if not cache:
        log = get_logger("harvestd.test")
        log.info("first use")
        with structlog.testing.capture_logs() as captured:
            log.info("second", pick_id="p1")
        assert captured == [{"event": "second", "pick_id": "p1", "log_level": "info"}]


def test_priorities_of_stdlib_levels() -> None:
    assert [priority(n) for n in (5, 10, 20, 25, 30, 40, 50, 60)] == [7, 7, 6, 6, 4, 3, 2, 2]
