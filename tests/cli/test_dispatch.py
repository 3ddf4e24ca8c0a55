"""A command line that names a command imports that command's module alone, and parses as the
whole command line does: the table of modules and commands is the one the modules register."""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
from pathlib import Path

from harvestd.cli import COMMAND_MODULES, build_parser, command_word
from harvestd.config import load_config
from harvestd.config.daemon import SOCKET_ENV, SOCKET_NAME, DaemonConfig


def _registered(module: str) -> list[str]:
    sub = argparse.ArgumentParser().add_subparsers()
    importlib.import_module(module).register(sub)
    return list(sub.choices)


def _commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _module_of(command: str) -> tuple[str, ...]:
    """The commands of the module that adds ``command``."""
    return next(names for names in COMMAND_MODULES.values() if command in names)


def test_the_table_names_the_commands_each_module_registers() -> None:
    for module, names in COMMAND_MODULES.items():
        assert tuple(_registered(module)) == names, module


def test_one_commands_parser_is_the_whole_lines_for_that_command() -> None:
    whole = _commands(build_parser())
    assert list(whole) == [name for names in COMMAND_MODULES.values() for name in names]
    for name, full in whole.items():
        alone = _commands(build_parser(name))
        assert tuple(alone) == _module_of(name)
        assert alone[name].format_help() == full.format_help(), name


def test_the_command_is_the_first_word_that_is_not_an_option() -> None:
    assert command_word(["-v", "sim", "--picks", "3"]) == "sim"
    assert command_word(["--help"]) is None
    assert command_word([]) is None


def test_estop_imports_neither_the_simulator_nor_the_detector(tmp_path: Path) -> None:
    """Nor the whole configuration, nor the virtual-time loop: with no --socket and no
    --config it finds the socket from the daemon section's defaults alone."""
    # A fresh interpreter: this one has imported everything already.
    probe = (
        "import sys\n"
        "from harvestd.cli import main\n"
        "code = main(['estop', '--reason', 'probe'])\n"
        "heavy = [m for m in ('harvestd.cli.sim_cmd', 'harvestd.drivers.sim.world', "
        "'harvestd.perception.learned', 'onnxruntime', 'cv2', 'scipy', 'harvestd.config.model', "
        "'harvestd.config.loader', 'looptime') if m in sys.modules]\n"
        "print(code, heavy)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != SOCKET_ENV}
    env["RUNTIME_DIRECTORY"] = str(tmp_path)
    done = subprocess.run(
        [sys.executable, "-c", probe],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[0] == "5 []", done.stdout  # no daemon: exit 5
    assert f"{tmp_path / SOCKET_NAME}: no control socket" in done.stderr


def test_the_built_in_configs_daemon_section_is_the_sections_defaults() -> None:
    """What the client commands take for it when no --config is given."""
    assert load_config(None).daemon == DaemonConfig()
