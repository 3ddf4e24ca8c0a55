"""The code version a campaign's results are keyed by: the package's version and a hash of its
source, so a run is recomputed when (and only when) the code that computes it has changed."""

from __future__ import annotations

import hashlib
from functools import cache
from importlib import metadata
from pathlib import Path

import harvestd

# What decides a run's result: the code and the shipped detector model.
_HASHED_SUFFIXES = (".py", ".onnx")


def source_hash(root: Path) -> str:
    """SHA-256 over every ``.py`` and ``.onnx`` file under ``root``: each one's path relative
    to ``root`` and its bytes, in sorted path order (first 12 hex digits)."""
    digest = hashlib.sha256()
    files = sorted(
        p
        for p in root.rglob("*")
        if p.suffix in _HASHED_SUFFIXES and "__pycache__" not in p.parts and p.is_file()
    )
    for file in files:
        digest.update(file.relative_to(root).as_posix().encode())
        digest.update(b"\0")
        digest.update(file.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:12]


@cache
def code_version() -> str:
    """``VERSION+src.HASH``: the installed package's version and the hash of its source files
    (computed once per process)."""
    try:
        version = metadata.version("harvestd")
    except metadata.PackageNotFoundError:
        version = "0+unknown"
    return f"{version}+src.{source_hash(Path(harvestd.__file__).parent)}"
