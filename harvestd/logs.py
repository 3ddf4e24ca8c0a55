"""Logging: structlog for harvestd, the stdlib ``logging`` of the libraries routed through it.

Not on a TTY (under systemd): one JSON object per line on stderr, prefixed with the syslog
priority ``<N>`` so journald records each line at its level (``SyslogLevelPrefix=`` is on by
default). On a TTY: structlog's console renderer. Library records (``transitions``, ``serial``,
``asyncio``) go through the same ``ProcessorFormatter`` and come out in the same form.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Mapping
from typing import IO

import structlog
from structlog.typing import Processor

# syslog priorities (RFC 5424) of the stdlib levels, for journald's "<N>" line prefix.
_PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6}
_DEBUG_PRIORITY = 7

# Libraries too chatty at INFO (transitions logs every callback and state entry).
DEFAULT_LIBRARY_LEVELS: Mapping[str, str] = {"transitions": "WARNING"}


def priority(levelno: int) -> int:
    """The syslog priority of a stdlib level number (below INFO is debug)."""
    for threshold in sorted(_PRIORITY, reverse=True):
        if levelno >= threshold:
            return _PRIORITY[threshold]
    return _DEBUG_PRIORITY


class JournalFormatter(structlog.stdlib.ProcessorFormatter):
    """A ``ProcessorFormatter`` whose lines start with ``<priority>``."""

    def format(self, record: logging.LogRecord) -> str:
        return f"<{priority(record.levelno)}>{super().format(record)}"


class _HarvestdHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Marks the handler ``configure_logging`` installed, so a second call replaces it."""


def configure_logging(
    json: bool | None = None,
    level: int | str = "INFO",
    *,
    stream: IO[str] | None = None,
    cache_logger_on_first_use: bool = True,
    library_levels: Mapping[str, str] = DEFAULT_LIBRARY_LEVELS,
) -> None:
    """Set up structlog and the root logger. ``json=None``: JSON unless ``stream`` is a TTY.

    ``stream`` defaults to stderr. Tests pass ``cache_logger_on_first_use=False`` so that
    ``structlog.testing.capture_logs`` sees loggers already created. Calling again reconfigures.
    """
    out = sys.stderr if stream is None else stream
    if json is None:
        json = not (hasattr(out, "isatty") and out.isatty())
    shared: list[Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.stdlib.add_log_level,
        structlog.stdlib.add_logger_name,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.StackInfoRenderer(),
    ]
    foreign: list[Processor] = [*shared, structlog.stdlib.ExtraAdder()]
    renderer: Processor
    formatter: logging.Formatter
    if json:
        renderer = structlog.processors.JSONRenderer()
        formatter = JournalFormatter(
            foreign_pre_chain=foreign,
            processors=[
                structlog.stdlib.ProcessorFormatter.remove_processors_meta,
                structlog.processors.format_exc_info,
                renderer,
            ],
        )
    else:
        renderer = structlog.dev.ConsoleRenderer(colors=out.isatty())
        formatter = structlog.stdlib.ProcessorFormatter(
            foreign_pre_chain=foreign,
            processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, renderer],
        )
    structlog.configure(
        processors=[
            structlog.stdlib.filter_by_level,
            *shared,
            structlog.stdlib.ProcessorFormatter.wrap_for_formatter,
        ],
        logger_factory=structlog.stdlib.LoggerFactory(),
        wrapper_class=structlog.stdlib.BoundLogger,
        cache_logger_on_first_use=cache_logger_on_first_use,
    )
    handler = _HarvestdHandler(out)
    handler.setFormatter(formatter)
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h, _HarvestdHandler)]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
    debug = root.getEffectiveLevel() <= logging.DEBUG
    for name, library_level in library_levels.items():
        logging.getLogger(name).setLevel(logging.DEBUG if debug else library_level)


def get_logger(name: str) -> structlog.stdlib.BoundLogger:
    """A structlog logger named ``name`` (``harvestd.<module>``)."""
    logger: structlog.stdlib.BoundLogger = structlog.stdlib.get_logger(name)
    return logger
