"""The configuration as commented YAML: every field with its description, bounds and value."""

from __future__ import annotations

import textwrap
from typing import Any

import yaml
from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel
from pydantic.fields import FieldInfo


def _bounds(info: FieldInfo) -> str:
    parts = []
    for m in info.metadata:
        if isinstance(m, Gt):
            parts.append(f"> {m.gt}")
        elif isinstance(m, Ge):
            parts.append(f">= {m.ge}")
        elif isinstance(m, Lt):
            parts.append(f"< {m.lt}")
        elif isinstance(m, Le):
            parts.append(f"<= {m.le}")
    return ", ".join(parts)


def _scalar(value: Any) -> str:
    text: str = yaml.safe_dump(value, default_flow_style=True, width=1000).strip()
    return text.removesuffix("\n...").removesuffix("...").strip()


# A section's comment: the first paragraph of its class's docstring, wrapped to this width.
_WIDTH = 99


def _section_comment(section: type[BaseModel], pad: str) -> list[str]:
    """The section's docstring's first paragraph as comment lines (``code`` as `code`)."""
    first = (section.__doc__ or "").strip().split("\n\n", 1)[0]
    text = " ".join(first.split()).replace("``", "`")
    prefix = f"{pad}# "
    return textwrap.wrap(text, _WIDTH, initial_indent=prefix, subsequent_indent=prefix)


def render(model: BaseModel, indent: int = 0) -> list[str]:
    """YAML lines for ``model``, each field preceded by a comment."""
    pad = "  " * indent
    lines: list[str] = []
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        bounds = _bounds(info)
        note = " ".join(p for p in (info.description or "", f"({bounds})" if bounds else "") if p)
        if isinstance(value, BaseModel):
            lines.extend(_section_comment(type(value), pad))
            lines.append(f"{pad}{name}:")
            lines.extend(render(value, indent + 1))
            continue
        if note:
            lines.append(f"{pad}# {note}")
        if isinstance(value, list | tuple) and value and isinstance(value[0], BaseModel):
            lines.append(f"{pad}{name}:")
            for item in value:
                item_lines = render(item, indent + 2)
                first = next(
                    i for i, line in enumerate(item_lines) if not line.lstrip().startswith("#")
                )
                item_lines[first] = f"{pad}  - " + item_lines[first].lstrip()
                lines.extend(line for i, line in enumerate(item_lines) if i >= first)
            continue
        lines.append(f"{pad}{name}: {_scalar(value)}")
    return lines


def render_config(model: BaseModel, header: str = "") -> str:
    head = [f"# {line}" if line else "#" for line in header.splitlines()]
    return "\n".join([*head, *render(model)]) + "\n"
