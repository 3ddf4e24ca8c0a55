"""Reading a YAML file into ``HarvestdConfig``, with every error reported as
``file:line: field.path: message`` at once.

A file may include others: a top-level ``include: [a.yaml, ...]`` (each must exist) and
``include_optional: [calibration.yaml]`` (each is skipped while absent), paths relative to the
including file's directory. Each included file is a configuration of its own (checked, its
errors named by its own file and line, and it may include further files; a loop is an error);
its values are laid over the including file's, key by key, in the order listed,
``include`` before ``include_optional``: what a calibration writes wins over what the robot's
file says."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import yaml
from pydantic import ValidationError
from pydantic_core import ErrorDetails

from harvestd.config.messages import Loc, explain
from harvestd.config.model import HarvestdConfig
from harvestd.errors import ConfigError

STDIN = "<stdin>"  # how errors name a configuration read from standard input

MAX_CONFIG_BYTES = 1_048_576  # a configuration is a few kilobytes; more is not one
MAX_ERRORS_LISTED = 50  # past this the rest are counted, not listed


def _node_lines(node: yaml.Node, loc: Loc = ()) -> Iterator[tuple[Loc, int]]:
    """Yield (path, 1-based line) for every node under ``node``, keys at their key's line."""
    yield loc, node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            child = (*loc, str(key.value))
            yield child, key.start_mark.line + 1
            for path, line in _node_lines(value, child):
                if path != child:
                    yield path, line
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            yield from _node_lines(item, (*loc, index))


def _line_for(lines: dict[Loc, int], loc: Loc) -> int:
    """The line of ``loc``, or of its nearest ancestor that the file has (a missing key)."""
    for cut in range(len(loc), -1, -1):
        if loc[:cut] in lines:
            return lines[loc[:cut]]
    return 1


def _format(
    source: str, lines: dict[Loc, int], keys: set[str | int], error: ErrorDetails
) -> tuple[str, str]:
    full, message = explain(error, HarvestdConfig)
    # Pydantic puts union members and validator names in loc; keep only the YAML path.
    loc: Loc = tuple(part for part in full if isinstance(part, int) or part in keys)
    path = ".".join(str(part) for part in loc) or "(top level)"
    return f"{source}:{_line_for(lines, loc)}: {path}", message


def _keys(lines: dict[Loc, int]) -> set[str | int]:
    return {part for loc in lines for part in loc}


def parse_config(text: str, source: str = "<string>") -> HarvestdConfig:
    """Validate YAML ``text``; ``source`` names it in error messages. Includes are resolved
    relative to the working directory."""
    return _resolve(text, source, Path.cwd(), ())


MAX_INCLUDE_DEPTH = 8  # files including files; past this it is an error, not a stack overflow
INCLUDE_KEYS = ("include", "include_optional")


def _resolve(text: str, source: str, base: Path, chain: tuple[Path, ...]) -> HarvestdConfig:
    """The configuration of ``text`` (read from ``source``) with its includes laid over it;
    ``chain``: the files that include it, outermost first."""
    data, lines = _yaml(text, source)
    included = [(key, data.pop(key)) for key in INCLUDE_KEYS if key in data]
    own = _validated(data, lines, source)  # its own errors first, named by its own lines
    if not included:
        return own
    merged = dict(data)
    for key, paths in included:
        line = lines.get((key,), 1)
        if not isinstance(paths, list) or not all(isinstance(p, str) and p for p in paths):
            raise ConfigError([f"{source}:{line}: {key}: expected a list of file paths"])
        for name in paths:
            file = (base / name).resolve()
            if file in chain:
                loop = " -> ".join(str(f) for f in (*chain, file))
                raise ConfigError([f"{source}:{line}: {key}: include loop ({loop})"])
            if len(chain) >= MAX_INCLUDE_DEPTH:
                raise ConfigError(
                    [f"{source}:{line}: {key}: includes nested deeper than {MAX_INCLUDE_DEPTH}"]
                )
            if key == "include_optional" and not file.exists():
                continue
            if not file.exists():
                raise ConfigError([f"{source}:{line}: {key}: {name}: no such file ({file})"])
            inner = _resolve(_read_text(file), str(file), file.parent, (*chain, file))
            merged = _laid_over(merged, inner.model_dump(mode="json", exclude_unset=True))
    return _validated(merged, lines, source)


def _laid_over(under: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``under`` with ``over``'s values in place of its own, mapping by mapping."""
    out = dict(under)
    for key, value in over.items():
        below = out.get(key)
        out[key] = (
            _laid_over(below, value)
            if isinstance(below, dict) and isinstance(value, dict)
            else value
        )
    return out


def _yaml(text: str, source: str) -> tuple[dict[str, Any], dict[Loc, int]]:
    """The top-level mapping of YAML ``text``, and the line of each key path in it."""
    try:
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            # A configuration has no use for aliases, and they can nest into a document that
            # expands exponentially or refers to itself: refuse them before anything expands.
            if isinstance(event, yaml.AliasEvent):
                line = event.start_mark.line + 1 if event.start_mark is not None else 1
                raise ConfigError(
                    [f"{source}:{line}: (yaml): aliases (*{event.anchor}) are not allowed"]
                )
        # One composition gives both the line numbers (its nodes) and the data.
        loader = yaml.SafeLoader(text)
        try:
            root = loader.get_single_node()
            try:
                data = loader.construct_document(root) if root is not None else None
            except (ValueError, OverflowError) as exc:  # a number Python will not make
                line = _first_huge_scalar_line(root)
                raise ConfigError([f"{source}:{line}: (yaml): {exc}"]) from None
        finally:
            loader.dispose()
    except yaml.reader.ReaderError as exc:  # a character YAML refuses: no mark, an offset
        line = text.count("\n", 0, exc.position) + 1
        char = exc.character if isinstance(exc.character, int) else ord(exc.character)
        raise ConfigError([f"{source}:{line}: (yaml): {exc.reason} (#x{char:04x})"]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else 1
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError([f"{source}:{line}: (yaml): {problem}"]) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError([f"{source}:1: (top level): expected a mapping of sections"])
    lines = dict(_node_lines(root)) if root is not None else {}
    return data, lines


def _validated(data: dict[str, Any], lines: dict[Loc, int], source: str) -> HarvestdConfig:
    """``data`` as the model; every error named ``source:line: path``."""
    try:
        return HarvestdConfig.model_validate(data)
    except ValidationError as exc:
        keys = _keys(lines)  # once: a file of many unknown keys is not quadratic
        # A union field fails once per member: fold those into one line.
        messages: dict[str, list[str]] = {}
        for err in exc.errors(include_url=False):
            where, message = _format(source, lines, keys, err)
            messages.setdefault(where, []).append(message)
        listed = [f"{where}: {' or '.join(msgs)}" for where, msgs in messages.items()]
        if len(listed) > MAX_ERRORS_LISTED:
            more = len(listed) - MAX_ERRORS_LISTED
            listed = [*listed[:MAX_ERRORS_LISTED], f"{source}: ... and {more} more errors"]
        raise ConfigError(listed) from None


def _first_huge_scalar_line(root: yaml.Node | None) -> int:
    """The line of the longest scalar under ``root`` (where a number too large to read is)."""
    if root is None:
        return 1
    scalars: list[yaml.ScalarNode] = []
    stack: list[yaml.Node] = [root]
    while stack:
        node = stack.pop()
        if isinstance(node, yaml.ScalarNode):
            scalars.append(node)
        elif isinstance(node, yaml.MappingNode):
            stack.extend(n for pair in node.value for n in pair)
        elif isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)
    longest = max(scalars, key=lambda n: len(str(n.value)), default=root)
    return int(longest.start_mark.line) + 1


def load_config(path: str | Path | None = None) -> HarvestdConfig:
    """Load ``path``, or the built-in defaults (the paper's robot, simulated) when None."""
    if path is None:
        return HarvestdConfig()
    file = Path(path)
    return _resolve(_read_text(file), str(file), file.resolve().parent, (file.resolve(),))


def load_config_from(stream: BinaryIO, source: str = STDIN) -> HarvestdConfig:
    """Validate the YAML read from ``stream`` (``harvestd check-config -``); errors name
    ``source``."""
    try:
        raw = stream.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError([f"{source}:0: (file): {exc.strerror or exc}"]) from None
    return parse_config(_decoded(raw, source), source)


def _read_text(file: Path) -> str:
    """The file's text: a regular file (not a FIFO, a device, a directory) of at most
    ``MAX_CONFIG_BYTES``, in UTF-8; anything else a ``ConfigError`` naming the file."""
    try:
        # Non-blocking: opening a FIFO for reading would wait for a writer.
        fd = os.open(file, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        with os.fdopen(fd, "rb") as stream:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise ConfigError([f"{file}:0: (file): not a regular file"])
            raw = stream.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError([f"{file}:0: (file): {exc.strerror or exc}"]) from None
    return _decoded(raw, str(file))


def _decoded(raw: bytes, source: str) -> str:
    """At most ``MAX_CONFIG_BYTES`` of UTF-8, as text; else a ``ConfigError`` naming ``source``."""
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError([f"{source}:0: (file): larger than {MAX_CONFIG_BYTES} bytes"])
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            [f"{source}:{line}: (file): not UTF-8 text (byte 0x{raw[exc.start]:02x})"]
        ) from None
