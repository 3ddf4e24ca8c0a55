"""The ``harvestd`` command: parses arguments, calls the library, prints. Thin by design.

Each command group lives in its own module with a ``register(subparsers)`` function;
``COMMAND_MODULES`` names the commands each adds, so a command line imports only the module of
the command it names.
Exit codes: 0 success; 2 bad usage or config; 3 target unreachable; 4 a fault ended the work;
5 daemon not reachable.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import signal
import sys
import textwrap
from collections.abc import Mapping, Sequence
from types import FrameType
from typing import NoReturn

from harvestd.suggest import did_you_mean

# Modules that add subcommands, in --help order, and the commands each adds. A command line
# that names one of these imports that module alone: the simulator, the detector and their
# libraries take most of two seconds to import, which ``harvestd estop`` must not wait out.
COMMAND_MODULES: Mapping[str, tuple[str, ...]] = {
    "harvestd.cli.config_cmd": ("check-config", "show-config"),
    "harvestd.cli.kinematics_cmd": ("ik", "fk"),
    "harvestd.cli.detect_cmd": ("detect",),
    "harvestd.cli.sim_cmd": ("sim",),
    "harvestd.cli.calibrate_cmd": ("calibrate",),
    "harvestd.cli.campaign_cmd": ("campaign",),
    "harvestd.cli.diagram_cmd": ("diagram",),
    "harvestd.cli.report_cmd": ("report",),
    "harvestd.cli.daemon_cmd": ("run",),
    "harvestd.cli.client_cmd": ("pick", "status", "home", "measure", "stop", "estop", "reset"),
}
_MODULE_OF = {command: module for module, names in COMMAND_MODULES.items() for command in names}

# What a shell reports for a command killed by SIGPIPE (128 + 13): stdout's reader went away.
EXIT_PIPE_CLOSED = 141

_INVALID_CHOICE = re.compile(r"invalid choice: '(?P<word>[^']*)' \(choose from (?P<known>.*)\)$")


class Parser(argparse.ArgumentParser):
    """argparse with each usage error on one line, and "did you mean" for a mistyped choice
    (a command, a control law)."""

    def error(self, message: str) -> NoReturn:
        found = _INVALID_CHOICE.search(message)
        if found is not None:
            known = [name.strip().strip("'") for name in found["known"].split(",")]
            hint = did_you_mean(found["word"], known)
            if hint:
                message = f"{message[: found.start()]}invalid choice: {found['word']!r}{hint}"
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _stopped_before_start(signum: int, frame: FrameType | None) -> None:
    """Nothing is open before the daemon's loop runs, so a SIGTERM then is a clean stop: exit 0
    at once. Not ``SystemExit``: raised where Python runs a callback (a weakref's, the import
    lock's, a ``__del__``), it is printed and ignored, and the daemon would go on to start."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a write this signal interrupted: not re-entrant
            stream.flush()
    os._exit(0)


def _stop_cleanly_until_the_loop_runs(argv: Sequence[str]) -> None:
    """``harvestd run`` stopped by SIGTERM while it still imports and reads its configuration
    exits 0, as it does later (the daemon's own handler takes over once its loop runs)."""
    if command_word(argv) == "run":
        signal.signal(signal.SIGTERM, _stopped_before_start)


_HELP_WIDTH = 79
_VERBOSE_HELP = "log more: -v info, -vv debug (default: warnings; the daemon logs info)"


def command_word(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names (its first word that is not an option), or None."""
    return next((word for word in argv if not word.startswith("-")), None)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line, or, for a known ``command``, the parser of that command's
    module alone (the same parse of its arguments; ``harvestd --help`` and a mistyped command
    get the whole one)."""
    module = _MODULE_OF.get(command) if command is not None else None
    parser = Parser(
        prog="harvestd",
        description=textwrap.fill(
            "Run and drive the apple-harvesting robot: a 3-DOF prismatic-pan-tilt arm with a "
            "vacuum tube, an RGB-D camera and a Lyapunov velocity controller. With no --config, "
            "every command uses the built-in defaults: the paper's robot on the simulated "
            "drivers.",
            _HELP_WIDTH,
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,  # the epilog's lines as built
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help=_VERBOSE_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES if module is None else (module,):
        importlib.import_module(name).register(sub)
    usages = []
    for subcommand in sub.choices.values():
        # -v after the command as well as before it; the two counts add up.
        subcommand.add_argument(
            "-v", "--verbose", dest="verbose_after", action="count", default=0, help=_VERBOSE_HELP
        )
        usages.append(_one_usage(subcommand))
    exits = (
        "Exit codes: 0 ok, 2 bad usage or config, 3 target unreachable, 4 a fault ended the "
        "work, 5 daemon not reachable."
    )
    parser.epilog = (
        "every command and its options (harvestd COMMAND --help says what each does):\n"
        + "\n".join(usages)
        + "\n\n"
        + textwrap.fill(exits, _HELP_WIDTH)
    )
    return parser


def _one_usage(command: argparse.ArgumentParser) -> str:
    """The command's usage for the list in ``harvestd --help``, wrapped between options."""
    usage = " ".join(command.format_usage().removeprefix("usage: ").split())
    # A no-break space inside each [option ARG] keeps it on one line (textwrap splits on ASCII
    # whitespace only).
    words = [w.replace(" ", "\xa0") for w in re.findall(r"\[[^\]]*\]|\S+", usage)]
    text = textwrap.fill(
        " ".join(words), _HELP_WIDTH, initial_indent="  ", subsequent_indent="      "
    )
    return text.replace("\xa0", " ")


def _stdout_gone() -> int:
    """stdout's reader closed the pipe (``harvestd status --json | head``): nothing more can be
    said there, and Python's own flush at exit must not fail again on it."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return EXIT_PIPE_CLOSED


def main(argv: Sequence[str] | None = None) -> int:
    try:
        try:
            return _main(argv)
        finally:
            sys.stdout.flush()
    except BrokenPipeError:
        return _stdout_gone()


def _main(argv: Sequence[str] | None) -> int:
    _stop_cleanly_until_the_loop_runs(sys.argv[1:] if argv is None else argv)
    # Imported here, after the handler above: these take most of a second to import.
    from harvestd.cli.common import EXIT_FAULT, EXIT_USAGE, Command
    from harvestd.errors import ConfigError, DriverError
    from harvestd.logs import configure_logging

    words = sys.argv[1:] if argv is None else argv
    parser = build_parser(command_word(words))
    args = parser.parse_args(words)
    default_level = getattr(args, "log_level", "WARNING")
    verbose = args.verbose + getattr(args, "verbose_after", 0)
    level = {0: default_level, 1: "INFO"}.get(verbose, "DEBUG")
    configure_logging(level=level, cache_logger_on_first_use=False)
    command: Command = args.func
    try:
        return command(args)
    except ConfigError as exc:
        for line in exc.errors:
            print(line, file=sys.stderr)
        return EXIT_USAGE
    except DriverError as exc:
        # A device that could not be brought up or failed outside a pick: nothing was left
        # moving (the robot's devices close into their safe state), the work ended.
        print(f"harvestd: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
