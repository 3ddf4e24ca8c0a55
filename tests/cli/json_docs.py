"""The field tables of docs/cli.md, and the fields a command's JSON output has, to compare."""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"
PICK_RECORD = "A pick record"

Field = tuple[str, ...]  # a path: keys, a list of objects as its key with "[]" after it


def documented(doc: Path = DOC) -> dict[str, list[Field]]:
    """Each ``### heading`` of the doc with the first cells (`a.b[].c`) of its table."""
    out: dict[str, list[Field]] = {}
    heading = None
    for line in doc.read_text().splitlines():
        if line.startswith("### "):
            heading = line[4:].strip()
            out[heading] = []
        elif heading is not None and (cell := re.match(r"\| `([^`]+)` \|", line)):
            out[heading].append(tuple(cell[1].split(".")))
    return out


def emitted(value: Any, prefix: Field = ()) -> set[Field]:
    """Every leaf field of a JSON value: an object's keys down to scalars, lists of scalars and
    empty objects; the objects of a list under its key with "[]"."""
    if isinstance(value, Mapping) and value:
        return {f for k, v in value.items() for f in emitted(v, (*prefix, str(k)))}
    if isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        listed = (*prefix[:-1], f"{prefix[-1] if prefix else ''}[]")
        return {f for item in value for f in emitted(item, listed)}
    return {prefix}


def _matches(field: Field, pattern: Field) -> bool:
    """Equal, with ``*`` for any one key (an empty list matches ``key[]``); or an object
    emitted empty and documented by its children (``control_loop`` before the first move)."""
    f = tuple(k.removesuffix("[]") for k in field)
    p = tuple(k.removesuffix("[]") for k in pattern)
    if len(f) < len(p) and p[: len(f)] == f:
        return True
    return len(f) == len(p) and all(b in ("*", a) for a, b in zip(f, p, strict=True))


def undocumented(
    fields: set[Field], heading: str, nested: Mapping[str, str] | None = None
) -> list[str]:
    """The fields not in the table under ``heading``; a field under a key of ``nested`` (e.g.
    ``records[]``) may be in the table ``nested`` names instead (a pick record)."""
    tables = documented()
    assert heading in tables, f"docs/cli.md has no section {heading!r}"
    missing = []
    for field in sorted(fields):
        if any(_matches(field, p) for p in tables[heading]):
            continue
        head, rest = field[0], field[1:]
        if nested and head in nested and any(_matches(rest, p) for p in tables[nested[head]]):
            continue
        missing.append(".".join(field))
    return missing
