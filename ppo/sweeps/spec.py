"""Sweep specs: parsing and checking a spec TOML, and expanding it into runs with resolved configs.

A sweep spec is a TOML file::

    name = "hops"                  # optional: the sweep's name (default: the file name without .toml)
    task = "rendezvous"            # optional: the task preset (default: the config file's env.task)
    config = "base.toml"           # optional: a config TOML, relative to this spec
    seeds = [0, 1, 2]              # values of train.seed (default: the base config's seed)

    [base]                         # overrides of the base config: dotted keys or nested tables
    "train.num_iterations" = 50
    [base.ppo]
    update_epochs = 4

    [grid]                         # cartesian product; each value is a list
    "policy.num_hops" = [1, 2, 3, 4]
    "policy.latent_size" = [8, 16, 32]
    # a *variant axis*: a list of tables of coupled settings, each with an optional `label`
    observation = [{label = "knn50", "env.options.culling" = "knn", "env.options.k" = 5},
                   {label = "full"}]

    [labels]                       # short names used in run directory names (default: the key's last part)
    "policy.num_hops" = "hops"

    [evaluate]                     # optional: evaluate every finished run on these agent counts
    agents = [5, 10, 20]
    episodes = 64                  # random-start episodes; default: eval.episodes of the run

A sweep name (``name``, else the spec's file name) is letters, digits, ``.``, ``_``, ``+`` and
``-``, starting with a letter or digit; it names the default sweep directory ``runs/<name>/`` next
to the spec.

Each config is resolved as: class defaults, the task preset, the config file, ``train.progress =
false`` (runs never draw their own progress bars unless ``[base]`` says so), ``[base]``, the grid
values, the seed. ``[base]`` and the grid set single ``env.options`` entries (the preset's other
options stay). Each run is named from its grid values (``hops=2_latent=16_seed=0``) and a stable
hash of the resolved config's values that differ from ppo's defaults (:func:`config_hash`):
``SWEEP/hops=2_latent=16_seed=0-3fa9c1d2/``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
import tomllib
from dataclasses import dataclass, field
from typing import Any, Optional

from ..config import Config, ConfigError, make_config

__all__ = ["Axis", "RunPlan", "SpecError", "SweepSpec", "check_key", "config_hash", "expand_spec", "load_spec"]

SPEC_KEYS = ("name", "description", "task", "config", "seeds", "base", "grid", "labels", "evaluate")
EVALUATE_KEYS = ("agents", "episodes")
SEED_KEY = "train.seed"
#: Applied before [base]: runs of a sweep draw no progress bars of their own.
SWEEP_DEFAULTS = {"train.progress": False}
#: Sweep names: they name directories (and SLURM jobs), so no path separators and no leading dot.
_SWEEP_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
_SWEEP_NAME_RULE = "letters, digits, '.', '_', '+', '-', starting with a letter or digit"


class SpecError(ConfigError):
    """A sweep spec or a sweep command's argument is invalid (a ``ValueError``); the message names the
    spec key, file or argument at fault."""


@dataclass
class Axis:
    """One grid dimension: a config key with its values, or a variant axis of override tables."""

    key: str
    label: str
    values: list
    variant: bool = False  # values are dicts of dotted overrides (with their labels in ``value_labels``)
    value_labels: list = field(default_factory=list)


@dataclass
class SweepSpec:
    """A checked spec (see the module docstring); ``text`` is the file's content, ``base`` dotted overrides,
    ``seeds`` None: the base config's seed."""

    path: str
    name: str
    task: Optional[str]
    config_path: Optional[str]
    base: dict
    axes: list[Axis]
    seeds: Optional[list[int]]
    evaluate: Optional[dict]
    text: str = ""

    @property
    def default_out(self) -> str:
        return os.path.join(os.path.dirname(os.path.abspath(self.path)), "runs", self.name)


@dataclass
class RunPlan:
    """One run of a sweep: its name, directory, resolved config and grid values."""

    name: str
    hash: str
    run_dir: str
    config: Config
    params: dict  # grid key -> value (a variant axis: its label); plus "seed"
    labels: dict  # grid key -> short label

    def job(self, evaluate: Optional[dict] = None, threads: int = 1) -> dict:
        """The picklable job handed to :func:`ppo.sweeps.worker.run_one` (by any backend)."""
        return {
            "name": self.name,
            "hash": self.hash,
            "run_dir": self.run_dir,
            "config": self.config.to_dict(),
            "params": self.params,
            "labels": self.labels,
            "evaluate": evaluate,
            "threads": threads,
        }


def _config_keys() -> dict[str, set]:
    return {section: set(fields) for section, fields in Config().to_dict().items()}


def check_key(key: str, where: str) -> None:
    """Raise :class:`SpecError` unless ``key`` is a dotted config key (``env.options.NAME`` included)."""
    keys = _config_keys()
    parts = key.split(".")
    if len(parts) < 2 or not all(parts):
        raise SpecError(f"{where}{key}: expected a dotted config key section.name, e.g. policy.num_hops")
    if parts[0] == "teams":  # teams.<name>.node_type, teams.<name>.<policy|ppo|scripted>.<key>: checked on expansion
        if not (len(parts) == 3 and parts[2] == "node_type") and not (
            len(parts) == 4 and parts[2] in ("policy", "ppo", "scripted")
        ):
            raise SpecError(
                f"{where}{key}: expected teams.<name>.node_type or teams.<name>.<policy|ppo|scripted>.<key>"
            )
        return
    section, name = parts[0], parts[1]
    if section not in keys:
        raise SpecError(f"{where}{key}: unknown section {section!r} (sections are {sorted(keys)})")
    if name not in keys[section]:
        raise SpecError(f"{where}{key}: unknown key (keys of [{section}] are {sorted(keys[section])})")
    if name == "options" and section == "env":
        if len(parts) != 3:
            raise SpecError(f"{where}{key}: set single env options, e.g. env.options.world_size")
    elif len(parts) != 2:
        raise SpecError(f"{where}{key}: only env.options takes deeper keys")
    if key == SEED_KEY and where.startswith(("grid", "base")):
        raise SpecError(f"{where}{key}: set the seeds with the top-level `seeds = [...]` list")


def _flatten(table: dict, prefix: str = "") -> dict:
    """Nested tables to dotted keys; leaves are non-table values."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _short(value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, (list, tuple)):
        text = "x".join(_short(v) for v in value)
    else:
        text = str(value)
    return re.sub(r"[^A-Za-z0-9.+-]+", "", text) or "_"


def _read_spec_text(path: str) -> str:
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec file") from None
    except OSError as e:
        raise SpecError(f"{path}: cannot read the spec: {e.strerror or e}") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SpecError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start})") from None


def _sweep_name(data: dict, path: str) -> str:
    """``name`` of the spec, else its file name without ``.toml`` (see the module docstring)."""
    if "name" in data:
        name = data["name"]
        if not isinstance(name, str) or not _SWEEP_NAME_RE.fullmatch(name):
            raise SpecError(f"name: expected a sweep name of {_SWEEP_NAME_RULE}, got {name!r}")
        return name
    stem = os.path.splitext(os.path.basename(path))[0]
    if not _SWEEP_NAME_RE.fullmatch(stem):
        raise SpecError(
            f"{path}: the file name {stem!r} is not a sweep name ({_SWEEP_NAME_RULE}); "
            f'rename the file or set name = "..." in the spec'
        )
    return stem


def load_spec(path: str) -> SweepSpec:
    """Read and check a sweep spec (see the module docstring); raises :class:`SpecError`."""
    text = _read_spec_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    unknown = [k for k in data if k not in SPEC_KEYS]
    if unknown:
        raise SpecError(f"{unknown[0]}: unknown spec key in {path} (keys are {list(SPEC_KEYS)})")
    name = _sweep_name(data, path)
    task = data.get("task")
    if task is not None and not isinstance(task, str):
        raise SpecError(f"task: expected a task name string, got {task!r}")
    config_path = data.get("config")
    if config_path is not None:
        if not isinstance(config_path, str):
            raise SpecError(f"config: expected a path string, got {config_path!r}")
        config_path = os.path.join(os.path.dirname(os.path.abspath(path)), config_path)
        if not os.path.isfile(config_path):
            raise SpecError(f"config: no such file {config_path}")

    base = data.get("base", {})
    if not isinstance(base, dict):
        raise SpecError(f"base: expected a table of config overrides, got {base!r}")
    base = _flatten(base)
    for key in base:
        check_key(key, "base.")

    labels = data.get("labels", {})
    if not isinstance(labels, dict) or not all(isinstance(v, str) and v for v in labels.values()):
        raise SpecError(f'labels: expected a table of key = "short name", got {labels!r}')

    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise SpecError(f"grid: expected a table of key = [values], got {grid!r}")
    axes: list[Axis] = []
    for key, values in _flatten(grid).items():
        where = f"grid.{key}"
        if not isinstance(values, list):
            raise SpecError(f"{where}: expected a list of values, got {values!r}")
        if not values:
            raise SpecError(f"{where}: empty list of values")
        if all(isinstance(v, dict) for v in values):
            value_labels, tables = [], []
            for i, table in enumerate(values):
                table = _flatten(dict(table))
                label = table.pop("label", None)
                for k in table:
                    check_key(k, f"{where}[{i}].")
                tables.append(table)
                value_labels.append(_short(label) if label is not None else f"v{i}")
            if len(set(value_labels)) != len(value_labels):
                raise SpecError(f"{where}: variant labels must differ, got {value_labels}")
            axes.append(Axis(key, labels.get(key, key.split(".")[-1]), tables, True, value_labels))
            continue
        if any(isinstance(v, dict) for v in values):
            raise SpecError(f"{where}: mix of tables and values; use all tables (a variant axis) or no tables")
        check_key(key, "grid.")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise SpecError(f"{where}: repeated values in {values!r}")
        axes.append(Axis(key, labels.get(key, key.split(".")[-1]), list(values)))
    for k in labels:
        if k not in [a.key for a in axes]:
            raise SpecError(f"labels.{k}: not a grid key (grid keys are {[a.key for a in axes]})")
    short = [a.label for a in axes]
    for a in axes:  # ambiguous default labels fall back to the full key
        if short.count(a.label) > 1 and a.key not in labels:
            a.label = a.key
    if len({a.label for a in axes}) != len(axes) or "seed" in {a.label for a in axes}:
        raise SpecError(f"labels: the run-name labels {[a.label for a in axes]} must differ (and not be 'seed')")

    seeds = data.get("seeds")
    if seeds is not None:
        if not isinstance(seeds, list) or not seeds:
            raise SpecError(f"seeds: expected a non-empty list of ints >= 0, got {seeds!r}")
        if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            raise SpecError(f"seeds: expected ints >= 0, got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise SpecError(f"seeds: repeated seeds in {seeds!r}")

    evaluate = data.get("evaluate")
    if evaluate is not None:
        if not isinstance(evaluate, dict):
            raise SpecError(f"evaluate: expected a table (agents, episodes), got {evaluate!r}")
        if "start" in evaluate:
            raise SpecError(
                "evaluate.start: no longer an option (every evaluation runs the circle-start trajectory and "
                "the random-start set); remove it"
            )
        for k in evaluate:
            if k not in EVALUATE_KEYS:
                raise SpecError(f"evaluate.{k}: unknown key (keys are {list(EVALUATE_KEYS)})")
        agents = evaluate.get("agents")
        if (
            not isinstance(agents, list)
            or not agents
            or any(isinstance(a, bool) or not isinstance(a, int) or a < 1 for a in agents)
        ):
            raise SpecError(f"evaluate.agents: expected a non-empty list of ints >= 1, got {agents!r}")
        episodes = evaluate.get("episodes")
        if episodes is not None and (isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1):
            raise SpecError(f"evaluate.episodes: expected an int >= 1, got {episodes!r}")
        evaluate = dict(evaluate)
    spec = SweepSpec(
        path=path,
        name=name,
        task=task,
        config_path=config_path,
        base=base,
        axes=axes,
        seeds=seeds,
        evaluate=evaluate,
        text=text,
    )
    return spec


def config_hash(config: Config) -> str:
    """A stable 8-hex-digit hash of the resolved config's values that differ from ppo's defaults.

    Options at their class default are left out, so adding a new option (whose default keeps the
    old behaviour) does not rename existing runs. The other side of that choice: changing an
    existing default does not rename them either; start a new sweep directory (``--out``) then.
    A partial run notices anyway: resuming it with a config that differs is refused by ppo.train.
    """
    defaults = Config().to_dict()
    values = config.to_dict()
    changed = {
        section: {k: v for k, v in options.items() if defaults.get(section, {}).get(k) != v}
        for section, options in values.items()
    }
    text = json.dumps(changed, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]


def _set(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value


def _base_task(spec: SweepSpec) -> Optional[str]:
    if spec.task is not None:
        return spec.task
    if "env.task" in spec.base:
        return spec.base["env.task"]
    if spec.config_path is not None:
        with open(spec.config_path, "rb") as f:
            task = tomllib.load(f).get("env", {}).get("task")
        if isinstance(task, str):
            return task
    return None


def _check_env_options(config: Config, where: str) -> None:
    """Every ``env.options`` key must be an option of the task, with a valid value (swarm's check)."""
    import swarm  # imported here so that ppo imports without the swarm package

    task = config.env.task
    valid = swarm.config_options(task)
    for k in config.env.options:
        if k not in valid or k in ("num_envs", "num_agents"):
            raise SpecError(
                f"{where}env.options.{k}: unknown option of {task!r} "
                f"(options are {sorted(set(valid) - {'num_envs', 'num_agents'})})"
            )
    try:
        swarm.build_config(
            swarm.ENVS[task].config_class,
            task,
            {"num_envs": config.env.num_envs, "num_agents": config.env.num_agents, **config.env.options},
        )
    except ValueError as e:
        raise SpecError(f"{where}env.options: {e}") from None


def expand_spec(spec: SweepSpec, out: Optional[str] = None) -> list[RunPlan]:
    """Every run of the sweep (seeds outermost, then the grid in spec order), with resolved configs."""
    out = os.path.abspath(out or spec.default_out)
    task = _base_task(spec)
    try:
        base = make_config(task, spec.config_path).to_dict()
    except ConfigError as e:
        raise SpecError(f"{'config' if spec.config_path else 'task'}: {e}") from None
    for key, value in SWEEP_DEFAULTS.items():
        _set(base, key, value)
    for key, value in spec.base.items():
        _set(base, key, value)
    seeds = spec.seeds if spec.seeds is not None else [base["train"]["seed"]]
    labels = {a.key: a.label for a in spec.axes}
    plans: list[RunPlan] = []
    seen: dict[str, str] = {}
    for seed in seeds:
        for point in itertools.product(*[range(len(a.values)) for a in spec.axes]):
            data = json.loads(json.dumps(base))
            params: dict[str, Any] = {}
            parts: list[str] = []
            for axis, i in zip(spec.axes, point):
                if axis.variant:
                    for k, v in axis.values[i].items():
                        _set(data, k, v)
                    params[axis.key] = axis.value_labels[i]
                    parts.append(f"{_short(axis.label)}={axis.value_labels[i]}")
                else:
                    _set(data, axis.key, axis.values[i])
                    params[axis.key] = axis.values[i]
                    parts.append(f"{_short(axis.label)}={_short(axis.values[i])}")
            _set(data, SEED_KEY, seed)
            params["seed"] = seed
            parts.append(f"seed={seed}")
            readable = "_".join(parts)[:150]
            where = f"{spec.path}: run {readable}: "
            try:
                config = Config.from_dict(data)
            except SpecError:
                raise
            except ConfigError as e:
                raise SpecError(f"{where}{e}") from None
            _check_env_options(config, where)
            h = config_hash(config)
            if h in seen:
                raise SpecError(f"grid: runs {seen[h]} and {readable} resolve to the same config")
            seen[h] = readable
            name = f"{readable}-{h}"
            plans.append(RunPlan(name, h, os.path.join(out, name), config, params, labels))
    return plans
