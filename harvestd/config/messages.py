"""Pydantic's validation errors as one line each, with "did you mean" for a mistyped name: a
field, a fault, a detector or any other choice of the configuration."""

from __future__ import annotations

import re
from typing import Any, get_args

from pydantic import BaseModel
from pydantic_core import ErrorDetails

from harvestd.suggest import did_you_mean

Loc = tuple[str | int, ...]

_QUOTED = re.compile(r"'([^']*)'")


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The models an annotation can hold: itself, or inside a tuple, a union, Annotated."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [model for arg in get_args(annotation) for model in _models_in(arg)]


def known_fields(root: type[BaseModel], loc: Loc) -> list[str]:
    """The field names the mapping at ``loc`` (a path of pydantic's: keys, list indexes, the
    tag a discriminated union chose) may have."""
    models = [root]
    for part in loc:
        if isinstance(part, int):
            continue  # an index into a tuple: its items are the models already in hand
        fields = [m.model_fields[part] for m in models if part in m.model_fields]
        if fields:
            models = [m for f in fields for m in _models_in(f.annotation)]
        else:  # the tag of a discriminated union's member: keep the member it names
            models = [m for m in models if part in _tags(m)] or models
    return sorted({name for m in models for name in m.model_fields})


def _tags(model: type[BaseModel]) -> tuple[str, ...]:
    """The names a union member answers to (its ``name: Literal[...]``)."""
    name = model.model_fields.get("name")
    return tuple(str(a) for a in get_args(name.annotation)) if name is not None else ()


def explain(error: ErrorDetails, root: type[BaseModel]) -> tuple[Loc, str]:
    """The error's path and its message, one line; a mistyped name gets the closest known."""
    loc: Loc = tuple(error["loc"])
    kind = error["type"]
    ctx = error.get("ctx") or {}
    message = str(error["msg"]).removeprefix("Value error, ")
    if kind == "extra_forbidden" and loc and isinstance(loc[-1], str):
        message = "unknown field" + did_you_mean(loc[-1], known_fields(root, loc[:-1]))
    elif kind == "literal_error" and isinstance(error.get("input"), str):
        message += did_you_mean(error["input"], _QUOTED.findall(str(ctx.get("expected", ""))))
    elif kind == "union_tag_invalid":
        key = _QUOTED.findall(str(ctx.get("discriminator", "")))
        known = _QUOTED.findall(str(ctx.get("expected_tags", "")))
        tag = str(ctx.get("tag", ""))
        loc = (*loc, *key[:1])
        message = f"unknown {tag!r}{did_you_mean(tag, known)}; known: {', '.join(known)}"
    return loc, message
