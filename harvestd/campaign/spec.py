"""A campaign's sweep spec: the YAML file, validated like the configuration (every error
``file:line: path: message``), and the runs it names.

```yaml
base: robot.yaml            # optional: a configuration file, relative to the spec
picks: 10                   # attempts per run
seeds: {from: 1, to: 3}     # a list, or a range (inclusive); default: the base's seed
laws: [lyapunov, position]  # default: the base's law
faults: [[], [apple-sway]]  # fault sets, each added to the base's sim.faults; default: [[]]
axes:
  control.tolerance_m: [0.002, 0.003]     # a configuration field and its values
  gain:                                    # a named axis setting several fields at once
    fields: [control.k1_per_s, control.k2_per_s]
    values: {from: 2, to: 16, count: 4}
```

The runs are every combination of the axes' values, the laws, the fault sets and the seeds
(seeds vary fastest). Each value is checked against the base configuration here, so a spec
that loads names only runs that can start.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    model_validator,
)
from pydantic_core import ErrorDetails

from harvestd.config import HarvestdConfig, load_config
from harvestd.config.control import Law
from harvestd.config.loader import line_of, read_text, read_yaml
from harvestd.config.messages import Loc, explain
from harvestd.config.overrides import with_overrides
from harvestd.config.sim import FaultConfig
from harvestd.errors import ConfigError
from harvestd.suggest import did_you_mean

MAX_RUNS = 1_000_000  # a sweep larger than this is a mistake in the spec
MAX_RANGE_VALUES = 10_000
Scalar = bool | int | float | str | None


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RangeSpec(_Spec):
    """Evenly spaced values from ``from`` to ``to`` inclusive: every ``step`` (default 1), or
    ``count`` of them. When every value is a whole number, they are whole numbers."""

    start: float = Field(alias="from")
    to: float
    step: float | None = Field(None, gt=0.0)
    count: int | None = Field(None, ge=1, le=MAX_RANGE_VALUES)

    @model_validator(mode="after")
    def _one_spacing(self) -> Self:
        if self.step is not None and self.count is not None:
            raise ValueError("give step or count, not both")
        if not (math.isfinite(self.start) and math.isfinite(self.to)):
            raise ValueError("from and to must be finite")
        if self.to < self.start:
            raise ValueError(f"to ({self.to}) is below from ({self.start})")
        if (self.to - self.start) / (self.step or 1.0) >= MAX_RANGE_VALUES:
            raise ValueError(f"more than {MAX_RANGE_VALUES} values")
        return self

    def values(self) -> list[int | float]:
        if self.count is not None:
            if self.count == 1:
                found = [self.start]
            else:
                gap = (self.to - self.start) / (self.count - 1)
                found = [self.start + i * gap for i in range(self.count)]
        else:
            step = self.step or 1.0
            n = math.floor((self.to - self.start) / step + 1e-9)
            found = [self.start + i * step for i in range(n + 1)]
        if all(float(v).is_integer() for v in found):
            return [int(v) for v in found]
        return [round(v, 12) for v in found]  # 0.1 + 2 * 0.1 is 0.3, as the spec meant


def _values_kind(value: Any) -> str:
    return "range" if isinstance(value, dict) else "list"


Values = Annotated[
    Annotated[list[Scalar], Field(min_length=1), Tag("list")] | Annotated[RangeSpec, Tag("range")],
    Discriminator(_values_kind),
]


class AxisSpec(_Spec):
    """A named axis: each of its values set in every one of its fields."""

    fields: list[str] = Field(min_length=1)
    values: Values


def _axis_kind(value: Any) -> str:
    if isinstance(value, dict) and "fields" in value:
        return "axis"
    return "range" if isinstance(value, dict) else "list"


Axis = Annotated[
    Annotated[list[Scalar], Field(min_length=1), Tag("list")]
    | Annotated[RangeSpec, Tag("range")]
    | Annotated[AxisSpec, Tag("axis")],
    Discriminator(_axis_kind),
]
Seed = Annotated[int, Field(ge=0, le=2**32 - 1, strict=True)]
SeedValues = Annotated[
    Annotated[list[Seed], Field(min_length=1), Tag("list")] | Annotated[RangeSpec, Tag("range")],
    Discriminator(_values_kind),
]


def _fault_entry(value: Any) -> Any:
    """A fault given by its name alone is that fault with its defaults."""
    return {"name": value} if isinstance(value, str) else value


class SpecModel(_Spec):
    """The YAML file as written."""

    base: str | None = Field(None, description="configuration file, relative to the spec")
    picks: int = Field(20, ge=1, le=100_000, strict=True, description="attempts per run")
    seeds: SeedValues | None = None
    laws: list[Law] | None = Field(None, min_length=1)
    faults: list[list[FaultConfig]] | None = Field(None, min_length=1)
    axes: dict[str, Axis] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _fault_names(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("faults"), list):
            data = dict(data)
            data["faults"] = [
                [_fault_entry(f) for f in group] if isinstance(group, list) else group
                for group in data["faults"]
            ]
        return data


@dataclass(frozen=True, slots=True)
class Run:
    """One seeded harvest of the campaign: where it sits in the sweep and what it runs."""

    index: int
    axes: tuple[tuple[str, Scalar], ...]  # (axis name, value), in the spec's order
    seed: int
    law: str
    fault_set: tuple[str, ...]  # the fault names added to the base's
    picks: int
    config_json: str  # the whole configuration of the run (HarvestdConfig JSON)

    @property
    def fault_label(self) -> str:
        """The fault set in one word: ``none``, or the names joined by ``+``."""
        return "+".join(self.fault_set) or "none"


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    """A validated spec: its file, its axes' names and its runs."""

    source: str
    axes: tuple[str, ...]
    runs: tuple[Run, ...]
    picks: int


# Every run's perception runs in the run's own process with one ONNX Runtime thread: a run
# is one core's work, and the engine spreads runs over the cores. An axis may still set it.
CAMPAIGN_POLICY: dict[str, Any] = {
    "perception": {"learned": {"threads": 1}},
    "sim": {"realtime": False},
}


def _nested(path: Sequence[str], value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {path[-1]: value}
    for part in reversed(path[:-1]):
        out = {part: out}
    return out


def _merge(into: dict[str, Any], update: dict[str, Any]) -> None:
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def field_path_error(path: str) -> str | None:
    """Why ``path`` (``control.k1_per_s``) is not a configuration field, or None if it is."""
    model: type[BaseModel] | None = HarvestdConfig
    parts = path.split(".")
    for depth, part in enumerate(parts):
        if model is None:
            return f"{'.'.join(parts[:depth])} has no fields"
        if part not in model.model_fields:
            known = sorted(model.model_fields)
            where = ".".join(parts[:depth]) or "the configuration"
            return f"{where} has no field {part!r}{did_you_mean(part, known)}"
        annotation = model.model_fields[part].annotation
        model = (
            annotation
            if isinstance(annotation, type) and issubclass(annotation, BaseModel)
            else None
        )
    return None


class _Errors:
    """Errors collected against the spec's lines, each ``source:line: path: message``."""

    def __init__(self, source: str, lines: dict[Loc, int]) -> None:
        self.source, self.lines = source, lines
        self.found: list[str] = []

    def add(self, loc: Loc, message: str) -> None:
        path = ".".join(str(p) for p in loc) or "(top level)"
        self.found.append(f"{self.source}:{line_of(self.lines, loc)}: {path}: {message}")

    def raise_any(self) -> None:
        if self.found:
            raise ConfigError(self.found)


def _validation(errors: _Errors, exc: ValidationError, keys: set[str | int]) -> None:
    messages: dict[Loc, list[str]] = {}
    for error in exc.errors(include_url=False):
        loc, message = _explain(error)
        # Pydantic puts union tags and validator names in loc; keep only the YAML path.
        kept: Loc = tuple(p for p in loc if isinstance(p, int) or p in keys)
        messages.setdefault(kept, []).append(message)
    for loc, found in messages.items():
        errors.add(loc, " or ".join(dict.fromkeys(found)))


def _explain(error: ErrorDetails) -> tuple[Loc, str]:
    return explain(error, SpecModel)


def parse_spec(text: str, source: str = "<string>", base_dir: Path | None = None) -> CampaignSpec:
    """Validate the spec ``text`` (``source`` names it in errors; ``base`` is found relative
    to ``base_dir``) and expand it into its runs. Raises ``ConfigError``, every error listed."""
    data, lines = read_yaml(text, source)
    errors = _Errors(source, lines)
    if not isinstance(data, dict):
        errors.add((), "expected a mapping (base, picks, seeds, laws, faults, axes)")
        errors.raise_any()
    try:
        model = SpecModel.model_validate(data)
    except ValidationError as exc:
        keys = {part for loc in lines for part in loc}
        _validation(errors, exc, keys)
        errors.raise_any()
        raise  # pragma: no cover - every validation error is listed above
    base_path = None if model.base is None else (base_dir or Path(".")) / model.base
    base = load_config(base_path)
    axes = _axes(model, base, errors)
    errors.raise_any()
    return CampaignSpec(source, tuple(axes), tuple(_runs(model, base, axes, errors)), model.picks)


def load_spec(path: str | Path) -> CampaignSpec:
    """The spec in file ``path``; its ``base`` is relative to the file's directory."""
    file = Path(path)
    return parse_spec(read_text(file), str(file), file.parent)


def _axes(
    model: SpecModel, base: HarvestdConfig, errors: _Errors
) -> dict[str, list[tuple[Scalar, dict[str, Any]]]]:
    """Each axis: its values, each with the configuration update it makes, checked."""
    out: dict[str, list[tuple[Scalar, dict[str, Any]]]] = {}
    set_by: dict[str, str] = {}
    for name, axis in model.axes.items():
        at: Loc
        if isinstance(axis, AxisSpec):
            fields, values, at = axis.fields, axis.values, ("axes", name, "values")
        else:
            fields, values, at = [name], axis, ("axes", name)
        listed: list[Scalar] = list(values.values() if isinstance(values, RangeSpec) else values)
        bad = False
        for i, path in enumerate(fields):
            where: Loc = (
                ("axes", name, "fields", i) if isinstance(axis, AxisSpec) else ("axes", name)
            )
            why = field_path_error(path)
            if why is None and path in set_by:
                why = f"{path} is already set by axis {set_by[path]!r}"
            if why is not None:
                errors.add(where, why)
                bad = True
            set_by.setdefault(path, name)
        if bad:
            continue
        out[name] = []
        for i, value in enumerate(listed):
            update: dict[str, Any] = {}
            for path in fields:
                _merge(update, _nested(path.split("."), value))
            try:
                with_overrides(base, update)
            except ConfigError as exc:
                loc = (*at, i) if not isinstance(values, RangeSpec) else at
                for line in exc.errors:
                    errors.add(loc, f"{value!r}: {line.removeprefix('(command line): ')}")
                continue
            out[name].append((value, update))
    return out


def _runs(
    model: SpecModel,
    base: HarvestdConfig,
    axes: dict[str, list[tuple[Scalar, dict[str, Any]]]],
    errors: _Errors,
) -> Iterator[Run]:
    seeds: list[int] = (
        [base.sim.seed]
        if model.seeds is None
        else [int(s) for s in model.seeds.values()]
        if isinstance(model.seeds, RangeSpec)
        else list(model.seeds)
    )
    laws = list(model.laws) if model.laws is not None else [base.control.law]
    fault_sets = model.faults if model.faults is not None else [[]]
    count = math.prod(len(v) for v in axes.values()) * len(seeds) * len(laws) * len(fault_sets)
    if count > MAX_RUNS:
        errors.add(("axes",), f"{count} runs: more than {MAX_RUNS}")
        errors.raise_any()
    existing = [f.model_dump(mode="json") for f in base.sim.faults]
    policy = with_overrides(base, CAMPAIGN_POLICY)
    combos = itertools.product(itertools.product(*axes.values()), laws, fault_sets, seeds)
    for index, (settings, law, faults, seed) in enumerate(combos):
        update = json.loads(json.dumps(CAMPAIGN_POLICY))
        _merge(update, {"control": {"law": law}})
        faults_json = [f.model_dump(mode="json") for f in faults]
        _merge(update, {"sim": {"seed": seed, "faults": existing + faults_json}})
        for _, axis_update in settings:
            _merge(update, json.loads(json.dumps(axis_update)))
        config = with_overrides(policy, update)
        yield Run(
            index=index,
            axes=tuple((name, value) for name, (value, _) in zip(axes, settings, strict=True)),
            seed=seed,
            law=law,
            fault_set=tuple(f.name for f in faults),
            picks=model.picks,
            config_json=config.model_dump_json(),
        )
