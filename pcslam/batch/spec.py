"""The batch spec: which inputs, seeds and config variants ``pcslam batch`` runs.

A YAML file (``yaml.safe_load``) validated here; every run of the grid (inputs x
variants x seeds) gets its whole config built and validated before any run starts, so a
misspelt override stops the batch at once with the field named, not hours later in one
run. Relative paths in the spec (``config``, ``dataset``, a world file) are taken from
the spec's own folder: the spec means the same wherever it is run from.
"""

from __future__ import annotations

import copy
import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pcslam import ConfigError
from pcslam.config import SEED_RANGE, config_from_dict, load_config, merge, read_yaml_mapping

#: What a run's, an input's and a variant's names may hold: they name folders.
NAME_RE = re.compile(r"^[A-Za-z0-9_.][A-Za-z0-9_.-]*$")


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _check_name(value: str | None) -> str | None:
    if value is not None and not NAME_RE.match(value):
        raise ValueError(
            f"{value!r} cannot name a folder; use letters, digits, '_', '.' and '-' (not first)"
        )
    return value


class InputSpec(_Spec):
    """One input of the grid: a world to simulate or a recorded dataset to replay."""

    world: str | None = Field(
        None,
        description="a bundled world, a generator (`pcslam worlds`), a world spec YAML or "
        "a mesh file (relative to the spec's folder)",
    )
    dataset: str | None = Field(
        None,
        description="a recorded dataset: a bag (ROS 2 folder, .mcap, .db3, ROS 1 .bag) or "
        "a CARMEN log, relative to the spec's folder",
    )
    name: str | None = Field(
        None,
        description="the input's name in run names and the table; default: the world's "
        "name or the dataset's file name",
    )
    duration: float | None = Field(
        None, gt=0, description="robot seconds to simulate (worlds); default: the spec's"
    )
    corrupt_odometry: bool = Field(
        False, description="drift the dataset's odometry (dataset.corrupt), as --corrupt-odometry"
    )
    config: dict[str, Any] = Field(
        default_factory=dict,
        description="config overrides for this input's runs (dotted keys or sections)",
    )

    @field_validator("name")
    @classmethod
    def _name(cls, v: str | None) -> str | None:
        return _check_name(v)

    @model_validator(mode="before")
    @classmethod
    def _shorthand(cls, data: Any) -> Any:
        # ``- office`` in the list is ``- world: office``.
        return {"world": data} if isinstance(data, str) else data

    @model_validator(mode="after")
    def _one_source(self) -> InputSpec:
        if (self.world is None) == (self.dataset is None):
            raise ValueError("give either world or dataset (one of them)")
        if self.dataset is not None and self.duration is not None:
            raise ValueError("duration applies to a simulated world, not a dataset")
        if self.world is not None and self.corrupt_odometry:
            raise ValueError("corrupt_odometry applies to a dataset; drift a world's wheels")
        return self


class BatchSpec(_Spec):
    """A grid of runs: every input, with every variant, for every seed."""

    inputs: list[InputSpec] = Field(
        ..., min_length=1, description="the worlds and datasets, one entry each"
    )
    seeds: list[int] = Field(
        default_factory=lambda: [0], min_length=1, description="the seeds every run is made with"
    )
    config: str | None = Field(
        None, description="base config file of every run (relative to the spec's folder)"
    )
    duration: float | None = Field(
        None, gt=0, description="robot seconds to simulate a world; default: its whole route"
    )
    variants: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="named sets of config overrides (dotted keys or sections); default: "
        "one variant, the config as it is",
    )
    grid: dict[str, list[Any]] = Field(
        default_factory=dict,
        description="dotted config keys and the values to try: every combination, with "
        "every variant",
    )
    retries: int = Field(
        1, ge=0, le=10, description="times a run that failed is tried again (not for bad input)"
    )

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, v: list[int]) -> list[int]:
        if len(set(v)) != len(v):
            raise ValueError("a seed is given twice")
        lo, hi = SEED_RANGE["ge"], SEED_RANGE["le"]
        bad = [s for s in v if not lo <= s <= hi]
        if bad:
            raise ValueError(f"seeds {bad} outside {lo} .. {hi}")
        return v

    @field_validator("variants")
    @classmethod
    def _variants(cls, v: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        for name in v:
            _check_name(name)
        return v

    @field_validator("grid")
    @classmethod
    def _grid(cls, v: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in v.items():
            if not values:
                raise ValueError(f"{key}: give at least one value")
        return v


@dataclass
class RunTask:
    """One run of the grid, ready for a worker: everything it needs is in here (the whole
    config, absolute paths), so a worker reads no spec or config file of its own."""

    run: str
    input: str
    kind: str
    world: str | None
    dataset: str | None
    variant: str
    overrides: dict[str, Any]
    seed: int
    duration: float | None
    config: dict[str, Any]
    folder: str
    overwrite: bool = False
    command: list[str] = field(default_factory=list)


def _format(exc: ValidationError, source: str) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            keys = "inputs, seeds, config, duration, variants, grid, retries"
            if len(err["loc"]) > 1 and err["loc"][0] == "inputs":
                keys = ", ".join(InputSpec.model_fields)
            parts.append(f"{where}: not a field of a batch spec (its fields: {keys})")
            continue
        msg = err["msg"].removeprefix("Value error, ")
        parts.append(f"{where}: {msg}")
    return f"{source}: invalid batch spec: {'; '.join(parts)}. See docs/batch.md."


def read_spec(path: str | Path) -> BatchSpec:
    """Load and validate a spec file; :class:`ConfigError` naming the file and field."""
    path = Path(path)
    data = read_yaml_mapping(
        path,
        ConfigError,
        missing="batch spec not found (see configs/batch_example.yaml).",
        expected="expected a mapping (inputs:, seeds:, ...) at the top level.",
    )
    try:
        return BatchSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format(exc, str(path))) from None


def nested(changes: dict[str, Any]) -> dict[str, Any]:
    """Dotted keys (``slam.odometry: icp``) as nested sections; sections pass through."""
    out: dict[str, Any] = {}
    for key, value in changes.items():
        *parents, name = str(key).split(".")
        for part in reversed(parents):
            value = {name: value}
            name = part
        merge(out, {name: value})
    return out


def _leaf_value(value: Any) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "_", yaml.safe_dump(value, default_flow_style=True)).strip(
        "_."
    )


def variants(spec: BatchSpec) -> list[tuple[str, dict[str, Any]]]:
    """Every variant's name and overrides: each named variant with each grid point."""
    named = list(spec.variants.items()) or [("", {})]
    keys = list(spec.grid)
    out = []
    for (name, changes), values in itertools.product(
        named, itertools.product(*(spec.grid[k] for k in keys))
    ):
        point = dict(zip(keys, values, strict=True))
        parts = [name] if name else []
        parts += [f"{k.rsplit('.', 1)[-1]}_{_leaf_value(v)}" for k, v in point.items()]
        out.append(("-".join(parts) or "default", {**changes, **point}))
    return out


def _input_name(entry: InputSpec) -> str:
    if entry.name is not None:
        return entry.name
    if entry.world is not None:
        return Path(entry.world).stem if Path(entry.world).suffix else entry.world
    name = Path(entry.dataset).name
    for suffix in (".gz", ".log", ".clf", ".mcap", ".db3", ".bag"):
        name = name.removesuffix(suffix)
    return name


def _resolve(base: Path, path: str) -> str:
    p = Path(path).expanduser()
    return str(p if p.is_absolute() else (base / p).resolve())


def _world_name(base: Path, world: str) -> str:
    """A world file relative to the spec's folder; a world's name as it is."""
    p = base / world
    return str(p.resolve()) if Path(world).suffix and p.exists() else world


def _run_config(base_data: dict, entry: InputSpec, changes: dict, seed: int, spec, where: str):
    data = copy.deepcopy(base_data)
    merge(data, nested(entry.config))
    merge(data, nested(changes))
    top: dict[str, Any] = {"seed": seed}
    if entry.world is not None:
        top["world"] = {"name": entry.world}
        duration = entry.duration if entry.duration is not None else spec.duration
        if duration is not None:
            top["simulate"] = {"duration": duration}
    if entry.corrupt_odometry:
        top["dataset"] = {"corrupt": {"enabled": True}}
    merge(data, top)
    cfg = config_from_dict(data, where, "batch spec")
    if cfg.slam.workers != "auto" and int(cfg.slam.workers) > 1:
        raise ConfigError(
            f"{where}: slam.workers {cfg.slam.workers}: a batch runs each run in one worker "
            "process (its parallelism is across runs); drop slam.workers or set it to 1."
        )
    return cfg


def expand(
    spec: BatchSpec, spec_path: str | Path, output: str | Path, *, command: list[str] | None = None
) -> list[RunTask]:
    """Every run of ``spec`` (inputs x variants x seeds, in that order) with its whole
    config validated; :class:`ConfigError` naming the spec, the run and the field."""
    spec_path = Path(spec_path)
    base_dir = spec_path.resolve().parent
    base = load_config(None if spec.config is None else _resolve(base_dir, spec.config))
    base_data = base.model_dump(mode="json")
    names = [_input_name(e) for e in spec.inputs]
    for i, name in enumerate(names):
        if names.index(name) != i:
            raise ConfigError(
                f"{spec_path}: inputs {names.index(name)} and {i} are both named {name!r}; "
                "give one of them a name:."
            )
        _check_spec_name(spec_path, f"inputs.{i}", name)
    out_dir = Path(output).resolve()
    tasks = []
    grid = variants(spec)
    for entry, name in zip(spec.inputs, names, strict=True):
        world = None if entry.world is None else _world_name(base_dir, entry.world)
        entry = entry.model_copy(update={"world": world})
        dataset = None if entry.dataset is None else _resolve(base_dir, entry.dataset)
        for (variant, changes), seed in itertools.product(grid, spec.seeds):
            parts = [name] if len(grid) == 1 and variant == "default" else [name, variant]
            run = "-".join([*parts, f"seed{seed}"])
            where = f"{spec_path}, run {run}"
            cfg = _run_config(base_data, entry, changes, seed, spec, where)
            tasks.append(
                RunTask(
                    run=run,
                    input=name,
                    kind="world" if entry.world is not None else "dataset",
                    world=cfg.world.name if entry.world is not None else None,
                    dataset=dataset,
                    variant=variant,
                    overrides={**entry.config, **changes},
                    seed=seed,
                    duration=cfg.simulate.duration if entry.world is not None else None,
                    config=cfg.model_dump(mode="json"),
                    folder=str(out_dir / run),
                    command=list(command or []),
                )
            )
    return tasks


def _check_spec_name(spec_path: Path, where: str, name: str) -> None:
    try:
        _check_name(name)
    except ValueError as exc:
        raise ConfigError(f"{spec_path}: {where}: {exc}; give it a name:.") from None
