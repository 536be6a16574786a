"""Sweeps: a grid of configs x seeds, one resumable run directory each (thesis chapter 6).

A sweep spec is a TOML file::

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
    episodes = 8                   # default: eval.episodes of the run
    start = "circle"               # default: eval.start of the run

Each config is resolved as: class defaults, the task preset, the config file, ``train.progress =
false`` (runs never draw their own progress bars unless ``[base]`` says so), ``[base]``, the grid
values, the seed. ``[base]`` and the grid set single ``env.options`` entries (the preset's other
options stay). Each run lives in ``SWEEP/<name>-<hash>/`` where the name is made of the grid values
(``hops=2_latent=16_seed=0``) and the hash is a stable hash of the resolved config's values that
differ from ppo's defaults (see :func:`config_hash`); it holds
``config.toml``, ``sweep_run.json`` (grid values), the checkpoints and ``metrics.csv`` of
:mod:`ppo.train`, ``train.log``, ``error.txt`` when it failed, and ``done.json`` (written last,
atomically, with the final metrics) when it completed.

Resuming: rerunning the same sweep skips runs with ``done.json``, resumes the others from their last
checkpoint (``ppo.train`` resumes by itself) and retries failed ones. A run is trained by at most one
process at a time: ``RUN/lock`` is created with ``O_EXCL`` and holds the owner's pid, host and
process start time; a lock whose process is gone (dead or zombie pid on this host, or no heartbeat for
``STALE_AFTER_S`` from another host) is stale and taken over. Killing the sweep at any moment loses at
most the iterations since each run's last checkpoint.

Backends: ``local`` (default) runs ``--workers`` runs at once in a ``ProcessPoolExecutor`` (spawn
context, one torch thread per run; workers exit when the sweep process dies); ``--workers 0`` trains
in this process, one run after the other. ``slurm`` submits a SLURM job array through submitit
(``pip install submitit``, imported only then; see :mod:`ppo.sweep_slurm`); jobs that reach the time
limit are requeued and resume from their checkpoints.

Command line (``python -m ppo.sweep ...``, or ``python -m ppo ...`` once registered in ppo/cli.py)::

    sweep SPEC.toml [--out DIR] [--workers W] [--backend local|slurm] [--partition P] [--time-min M]
                    [--cpus-per-task C] [--mem-gb G] [--array-parallelism A] [--no-wait] [--dry-run]
    summarize SWEEP [--out F.csv] [--agents 5,10,20 [--episodes K] [--start circle|random]]
    evaluate-sweep SWEEP --agents 5,10,20 [--episodes K] [--start circle|random]
    plot SWEEP --y METRIC [--x iteration] --group-by KEY [...] [--panel-by KEY] [--filter KEY=VALUE ...] [--out F.png]
    plot SWEEP --episodes RUN [RUN ...] [--agents M] [--start circle|random] [--out F.png]

Exit codes: 0 every run done, 1 bad spec or arguments, 2 some runs failed or are not finished.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import re
import socket
import sys
import threading
import time
import tomllib
import traceback
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Optional, Sequence

from .checkpoint import atomic_write_json, atomic_write_text
from .config import Config, ConfigError, make_config, save_config

__all__ = [
    "Axis",
    "RunPlan",
    "SpecError",
    "SweepSpec",
    "acquire_lock",
    "expand_spec",
    "load_spec",
    "lock_holder_alive",
    "main",
    "register_commands",
    "release_lock",
    "run_one",
    "run_sweep",
]

DONE = "done.json"
ERROR = "error.txt"
LOCK = "lock"
META = "sweep_run.json"
LOG = "train.log"
SWEEP_META = "sweep.json"

#: A lock from another host is stale when its heartbeat (file mtime) is older than this.
STALE_AFTER_S = 600.0
HEARTBEAT_S = 30.0

SPEC_KEYS = ("name", "description", "task", "config", "seeds", "base", "grid", "labels", "evaluate")
EVALUATE_KEYS = ("agents", "episodes", "start")
SEED_KEY = "train.seed"
#: Applied before [base]: runs of a sweep draw no progress bars of their own.
SWEEP_DEFAULTS = {"train.progress": False}


class SpecError(ConfigError):
    """A sweep spec is invalid (a ``ValueError``); the message names the spec key at fault."""


# ============================================================================ spec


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
    path: str
    name: str
    task: Optional[str]
    config_path: Optional[str]
    base: dict
    axes: list
    seeds: list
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

    def task(self, evaluate: Optional[dict] = None, threads: int = 1) -> dict:
        """The picklable job description handed to :func:`run_one`."""
        return {"name": self.name, "hash": self.hash, "run_dir": self.run_dir, "config": self.config.to_dict(),
                "params": self.params, "labels": self.labels, "evaluate": evaluate, "threads": threads}


def _config_keys() -> dict[str, set]:
    return {section: set(fields) for section, fields in Config().to_dict().items()}


def check_key(key: str, where: str) -> None:
    """Raise :class:`SpecError` unless ``key`` is a dotted config key (``env.options.NAME`` included)."""
    keys = _config_keys()
    parts = key.split(".")
    if len(parts) < 2 or not all(parts):
        raise SpecError(f"{where}{key}: expected a dotted config key section.name, e.g. policy.num_hops")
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


def load_spec(path: str) -> SweepSpec:
    """Read and check a sweep spec (see the module docstring); raises :class:`SpecError`."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
        data = tomllib.loads(raw.decode("utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    unknown = [k for k in data if k not in SPEC_KEYS]
    if unknown:
        raise SpecError(f"{unknown[0]}: unknown spec key in {path} (keys are {list(SPEC_KEYS)})")
    name = data.get("name", os.path.splitext(os.path.basename(path))[0])
    if not isinstance(name, str) or not name or _short(name) != name:
        raise SpecError(f"name: expected a non-empty name of letters, digits, '.', '+', '-', got {name!r}")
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
        raise SpecError(f"labels: expected a table of key = \"short name\", got {labels!r}")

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
            raise SpecError(f"evaluate: expected a table (agents, episodes, start), got {evaluate!r}")
        for k in evaluate:
            if k not in EVALUATE_KEYS:
                raise SpecError(f"evaluate.{k}: unknown key (keys are {list(EVALUATE_KEYS)})")
        agents = evaluate.get("agents")
        if not isinstance(agents, list) or not agents or any(
                isinstance(a, bool) or not isinstance(a, int) or a < 1 for a in agents):
            raise SpecError(f"evaluate.agents: expected a non-empty list of ints >= 1, got {agents!r}")
        episodes = evaluate.get("episodes")
        if episodes is not None and (isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1):
            raise SpecError(f"evaluate.episodes: expected an int >= 1, got {episodes!r}")
        if evaluate.get("start", "circle") not in ("circle", "random"):
            raise SpecError(f"evaluate.start: expected 'circle' or 'random', got {evaluate['start']!r}")
        evaluate = dict(evaluate)
    spec = SweepSpec(path=path, name=name, task=task, config_path=config_path, base=base, axes=axes,
                     seeds=seeds, evaluate=evaluate, text=raw.decode("utf-8"))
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
    changed = {section: {k: v for k, v in options.items() if defaults[section].get(k) != v}
               for section, options in values.items()}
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
            raise SpecError(f"{where}env.options.{k}: unknown option of {task!r} "
                            f"(options are {sorted(set(valid) - {'num_envs', 'num_agents'})})")
    try:
        swarm.build_config(swarm.ENVS[task].config_class, task,
                           {"num_envs": config.env.num_envs, "num_agents": config.env.num_agents,
                            **config.env.options})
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


# ============================================================================ locks


def _proc_start_time(pid: int) -> Optional[str]:
    """The process start time (clock ticks since boot, from /proc) to tell reused pids apart; Linux only."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        fields = stat[stat.rindex(")") + 2:].split()
        return fields[19]  # field 22 of stat, counted after the command name
    except (OSError, ValueError, IndexError):
        return None


def _proc_state(pid: int) -> Optional[str]:
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        return stat[stat.rindex(")") + 2:].split()[0]
    except (OSError, ValueError, IndexError):
        return None


def _owner_id() -> Optional[str]:
    """The SLURM job (array task) id, shared by a job and its requeued incarnations."""
    job = os.environ.get("SLURM_ARRAY_JOB_ID")
    if job and os.environ.get("SLURM_ARRAY_TASK_ID"):
        return f"slurm-{job}_{os.environ['SLURM_ARRAY_TASK_ID']}"
    job = os.environ.get("SLURM_JOB_ID")
    return f"slurm-{job}" if job else None


def _read_lock(path: str) -> Optional[dict]:
    try:
        with open(path) as f:
            return json.loads(f.read())
    except (OSError, ValueError):
        return None


def lock_holder_alive(path: str, stale_after: float = STALE_AFTER_S) -> bool:
    """Whether the lock file at ``path`` is held by a live process (False: missing or stale)."""
    try:
        mtime = os.stat(path).st_mtime
    except FileNotFoundError:
        return False
    holder = _read_lock(path)
    if holder is None:  # being written right now (or its writer died in between): stale once old
        return time.time() - mtime < 10.0
    if holder.get("host") != socket.gethostname():
        return time.time() - mtime < stale_after
    pid = int(holder.get("pid", -1))
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    if _proc_state(pid) == "Z":
        return False
    recorded, now = holder.get("start_time"), _proc_start_time(pid)
    if recorded is not None and now is not None and recorded != now:
        return False  # the pid was reused by another process
    return True


def acquire_lock(path: str, owner: Optional[str] = None, stale_after: float = STALE_AFTER_S) -> bool:
    """Create the lock file with ``O_EXCL`` (pid, host, start time); take over a stale one.

    Returns False when a live process holds it. ``owner`` (a SLURM job id): a lock left by an earlier
    incarnation of the same job (requeued after its time limit) is taken over.
    """
    me = {"pid": os.getpid(), "host": socket.gethostname(), "start_time": _proc_start_time(os.getpid()),
          "owner": owner, "time": time.time()}
    for _ in range(5):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            holder = _read_lock(path)
            same_owner = owner is not None and holder is not None and holder.get("owner") == owner
            if not same_owner and lock_holder_alive(path, stale_after):
                return False
            _break_lock(path, holder)
            continue
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(me))
            f.flush()
            os.fsync(f.fileno())
        return True
    return False


def _break_lock(path: str, expected: Optional[dict]) -> None:
    """Remove a stale lock, guarded by ``path.break`` so two processes never both remove and re-create it."""
    guard = path + ".break"
    try:
        fd = os.open(guard, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        with contextlib.suppress(FileNotFoundError):
            if time.time() - os.stat(guard).st_mtime > 30.0:  # its owner died inside the guard
                os.remove(guard)
        time.sleep(0.05)
        return
    os.close(fd)
    try:
        if _read_lock(path) == expected:  # still the stale lock we looked at
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)
    finally:
        os.remove(guard)


def release_lock(path: str) -> None:
    """Remove the lock file if this process holds it."""
    holder = _read_lock(path)
    if holder is not None and holder.get("pid") == os.getpid() and holder.get("host") == socket.gethostname():
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)


class _Heartbeat:
    """Touch the lock file every ``HEARTBEAT_S`` seconds (other hosts judge staleness by its mtime)."""

    def __init__(self, path: str) -> None:
        self.path, self.stop = path, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(HEARTBEAT_S):
            with contextlib.suppress(OSError):
                os.utime(self.path)

    def close(self) -> None:
        self.stop.set()


# ============================================================================ one run


def read_json(path: str) -> Optional[dict]:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


@contextlib.contextmanager
def _redirect_output(path: str):
    """Send this run's prints and warnings (``sys.stdout``/``sys.stderr``) to its log file."""
    with open(path, "a", buffering=1) as log:
        old = sys.stdout, sys.stderr
        sys.stdout = sys.stderr = log
        try:
            yield log
        finally:
            sys.stdout, sys.stderr = old


def run_one(task: dict, owner: Optional[str] = None) -> dict:
    """Train one run of a sweep to completion (resuming) and write its ``done.json``; never raises for
    a failing run (returns ``status = "failed"`` and writes ``error.txt``).

    Returns a dict with ``name``, ``status`` (``done``, ``failed`` or ``busy``: another live process
    holds its lock), ``skipped`` (it was already done) and ``error``.
    """
    run_dir, name = task["run_dir"], task["name"]
    done_path = os.path.join(run_dir, DONE)
    if os.path.exists(done_path):
        return {"name": name, "status": "done", "skipped": True}
    os.makedirs(run_dir, exist_ok=True)
    lock = os.path.join(run_dir, LOCK)
    if not acquire_lock(lock, owner=owner or _owner_id()):
        return {"name": name, "status": "busy", "holder": _read_lock(lock)}
    heartbeat = _Heartbeat(lock)
    try:
        if os.path.exists(done_path):  # finished by another process between our check and the lock
            return {"name": name, "status": "done", "skipped": True}
        return _train_locked(task)
    finally:
        heartbeat.close()
        release_lock(lock)


def _train_locked(task: dict) -> dict:
    import torch

    from .summary import evaluate_cached
    from .train import Trainer

    run_dir, name = task["run_dir"], task["name"]
    t0 = time.time()
    try:
        config = Config.from_dict(task["config"])
        meta_path = os.path.join(run_dir, META)
        if not os.path.exists(meta_path):
            atomic_write_json(meta_path, {"name": name, "hash": task["hash"], "params": task["params"],
                                          "labels": task["labels"]})
        save_config(config, os.path.join(run_dir, "config.toml"))
        if not config.train.num_threads:
            torch.set_num_threads(max(1, int(task.get("threads") or 1)))
        with _redirect_output(os.path.join(run_dir, LOG)) as log:
            print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} pid {os.getpid()} on {socket.gethostname()}", file=log)
            trainer = Trainer(config, run_dir, log=lambda text: print(text, file=log))
            resumed_from = trainer.iteration if trainer.try_resume() else 0
            row = trainer.run()
            evaluations = {}
            ev = task.get("evaluate")
            if ev:
                for m in ev["agents"]:
                    result = evaluate_cached(trainer, run_dir, m, ev.get("episodes"), ev.get("start"))
                    evaluations[f"n{m}"] = {k: v for k, v in result.items() if isinstance(v, (int, float))}
        done = {"name": name, "hash": task["hash"], "status": "done", "iteration": trainer.iteration,
                "resumed_from": resumed_from, "final": _plain(row), "evaluations": evaluations,
                "wall_s": round(time.time() - t0, 3), "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "host": socket.gethostname(), "pid": os.getpid()}
        atomic_write_json(os.path.join(run_dir, DONE), done)  # last: the run is complete
        with contextlib.suppress(FileNotFoundError):
            os.remove(os.path.join(run_dir, ERROR))
        return {"name": name, "status": "done", "skipped": False, "resumed_from": resumed_from}
    except Exception as e:  # a failed run is reported and retried on the next invocation
        text = traceback.format_exc()
        atomic_write_text(os.path.join(run_dir, ERROR), text)
        return {"name": name, "status": "failed", "error": f"{type(e).__name__}: {e}"}


def _plain(row: dict) -> dict:
    out = {}
    for k, v in row.items():
        if isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        elif isinstance(v, (bool, int, float, str)) or v is None:
            out[k] = v
    return out


# ============================================================================ backends


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)  # the sweep process died: stop training too (its checkpoints are safe)
        time.sleep(0.5)


def _worker_init(parent: int) -> None:
    import torch

    torch.set_num_threads(1)
    with contextlib.suppress(RuntimeError):
        torch.set_num_interop_threads(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


class _Progress:
    """A tqdm bar over the runs of a sweep: done / running / failed."""

    def __init__(self, total: int, initial: int, enabled: bool) -> None:
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, desc="sweep", unit="run", dynamic_ncols=True)
        self.done, self.failed, self.running = initial, 0, 0

    def update(self, done: int, running: int, failed: int) -> None:
        if self.bar is not None:
            self.bar.update(done - self.done)
            if (running, failed) != (self.running, self.failed) or done != self.done:
                self.bar.set_postfix(running=running, failed=failed)
        self.done, self.running, self.failed = done, running, failed

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _count_running(tasks: Iterable[dict]) -> int:
    return sum(lock_holder_alive(os.path.join(t["run_dir"], LOCK)) for t in tasks)


def run_local(tasks: list[dict], workers: int, progress: _Progress,
              initial_done: int) -> dict[str, dict]:
    """Run the tasks in a spawn-context process pool (``workers`` at once; 0: in this process)."""
    results: dict[str, dict] = {}
    done = initial_done

    def record(result: dict) -> None:
        nonlocal done
        results[result["name"]] = result
        done += result["status"] == "done"

    failed = lambda: sum(r["status"] == "failed" for r in results.values())  # noqa: E731
    if workers <= 0:
        for task in tasks:
            progress.update(done, 1, failed())
            record(run_one(task))
        progress.update(done, 0, failed())
        return results
    todo = list(tasks)
    for _ in range(len(tasks) + 1):  # a new pool after a worker died abruptly
        if not todo:
            break
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                                    initializer=_worker_init, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(run_one, t): t for t in todo}
            pending = set(futures)
            broken: list[dict] = []
            while pending:
                finished, pending = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
                for fut in finished:
                    task = futures[fut]
                    try:
                        record(fut.result())
                    except BrokenProcessPool:
                        broken.append(task)
                    except Exception as e:  # e.g. a result that could not be pickled
                        record({"name": task["name"], "status": "failed", "error": f"{type(e).__name__}: {e}"})
                progress.update(done, _count_running(futures[f] for f in pending), failed())
        todo = []
        for task in broken:  # which of them was running when the worker died? its lock is now stale
            lock = os.path.join(task["run_dir"], LOCK)
            if os.path.exists(os.path.join(task["run_dir"], DONE)):
                record({"name": task["name"], "status": "done", "skipped": False})
            elif os.path.exists(lock) and not lock_holder_alive(lock):
                error = "the worker process died abruptly (killed, out of memory, or a crash)"
                atomic_write_text(os.path.join(task["run_dir"], ERROR), error + "\n")
                with contextlib.suppress(FileNotFoundError):
                    os.remove(lock)
                record({"name": task["name"], "status": "failed", "error": error})
            else:
                todo.append(task)
    for task in todo:
        record({"name": task["name"], "status": "failed", "error": "the worker pool broke repeatedly"})
    return results


# ============================================================================ the sweep


def run_sweep(spec_path: str, out: Optional[str] = None, workers: int = 1, backend: str = "local",
              slurm: Optional[dict] = None, wait: bool = True, progress: bool = True,
              echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Run (or resume) every run of a sweep; returns ``{"sweep_dir", "runs": [per-run result], "summary"}``."""
    spec = load_spec(spec_path)
    plans = expand_spec(spec, out)
    sweep_dir = os.path.abspath(out or spec.default_out)
    os.makedirs(sweep_dir, exist_ok=True)
    atomic_write_text(os.path.join(sweep_dir, "spec.toml"), spec.text)
    atomic_write_json(os.path.join(sweep_dir, SWEEP_META), {
        "name": spec.name, "spec": os.path.abspath(spec_path), "grid": {a.key: a.label for a in spec.axes},
        "seeds": sorted({p.params["seed"] for p in plans}), "evaluate": spec.evaluate,
        "runs": [p.name for p in plans]})
    threads = 1
    if backend == "slurm":
        threads = int((slurm or {}).get("cpus_per_task") or 1)
    tasks = [p.task(spec.evaluate, threads) for p in plans]
    todo = [t for t in tasks if not os.path.exists(os.path.join(t["run_dir"], DONE))]
    initial = len(tasks) - len(todo)
    echo(f"sweep {spec.name}: {len(tasks)} runs in {sweep_dir} ({initial} done, {len(todo)} to run)")
    orphans = _orphaned_runs(sweep_dir, plans)
    if orphans:
        echo(f"note: {len(orphans)} run director{'y' if len(orphans) == 1 else 'ies'} in {sweep_dir} "
             f"match a run's grid values but not its config hash (the spec's base or ppo's defaults changed), "
             f"e.g. {orphans[0]}; they are kept and not reused")
    bar = _Progress(len(tasks), initial, progress and bool(todo))
    try:
        if backend == "local":
            results = run_local(todo, workers, bar, initial)
        elif backend == "slurm":
            try:
                from .sweep_slurm import run_slurm  # needs submitit
            except ImportError as e:
                raise SpecError(f"--backend slurm needs submitit (pip install submitit): {e}") from None

            results = run_slurm(todo, sweep_dir, spec.name, slurm or {}, bar, initial, wait=wait)
        else:
            raise SpecError(f"--backend: expected local or slurm, got {backend!r}")
    finally:
        bar.close()
    from .summary import format_table, write_summary

    rows = []
    for t in tasks:
        r = results.get(t["name"]) or {"name": t["name"], "status": "done", "skipped": True}
        if r["status"] == "done" and r.get("skipped") is None:
            r["skipped"] = True
        rows.append(r)
    summary_path = write_summary(sweep_dir)
    echo(format_table(sweep_dir, rows))
    echo(f"summary: {summary_path}")
    return {"sweep_dir": sweep_dir, "runs": rows, "summary": summary_path}


def _orphaned_runs(sweep_dir: str, plans: Sequence[RunPlan]) -> list[str]:
    """Run directories named like a planned run but with another config hash."""
    wanted = {p.name for p in plans}
    readable = {p.name.rsplit("-", 1)[0] for p in plans}
    out = []
    for entry in sorted(os.listdir(sweep_dir)):
        stem, _, h = entry.rpartition("-")
        if entry not in wanted and stem in readable and re.fullmatch(r"[0-9a-f]{8}", h):
            out.append(entry)
    return out


# ============================================================================ command line


def _agents(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected agent counts like 5,10,20, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive agent counts like 5,10,20, got {text!r}")
    return values


def _guard(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def wrapped(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except (ValueError, FileNotFoundError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
    wrapped.__name__ = fn.__name__
    return wrapped


@_guard
def _cmd_sweep(args: argparse.Namespace) -> int:
    if args.dry_run:
        spec = load_spec(args.spec)
        plans = expand_spec(spec, args.out)
        for p in plans:
            print(p.run_dir, "(done)" if os.path.exists(os.path.join(p.run_dir, DONE)) else "")
        print(f"{len(plans)} runs")
        return 0
    slurm = {"partition": args.partition, "time_min": args.time_min, "cpus_per_task": args.cpus_per_task,
             "mem_gb": args.mem_gb, "array_parallelism": args.array_parallelism, "cluster": args.cluster}
    try:
        result = run_sweep(args.spec, out=args.out, workers=args.workers, backend=args.backend, slurm=slurm,
                           wait=not args.no_wait, progress=not args.no_progress)
    except KeyboardInterrupt:
        print("interrupted: rerun the same command to resume (finished runs are kept, the others continue "
              "from their last checkpoint)", file=sys.stderr)
        return 130
    return 0 if all(r["status"] == "done" for r in result["runs"]) else 2


@_guard
def _cmd_summarize(args: argparse.Namespace) -> int:
    from .summary import evaluate_sweep, write_summary

    if args.agents:
        evaluate_sweep(args.sweep, args.agents, episodes=args.episodes, start=args.start)
    path = write_summary(args.sweep, args.out, agents=args.agents, episodes=args.episodes, start=args.start)
    print(path)
    return 0


@_guard
def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .summary import evaluate_sweep, write_summary

    counts = evaluate_sweep(args.sweep, args.agents, episodes=args.episodes, start=args.start)
    path = write_summary(args.sweep, agents=args.agents, episodes=args.episodes, start=args.start)
    print(f"evaluated {counts['computed']} (cached {counts['cached']}, skipped unfinished {counts['unfinished']}); "
          f"summary: {path}")
    return 0


@_guard
def _cmd_plot(args: argparse.Namespace) -> int:
    from .sweep_plots import parse_filters, plot_episodes, plot_sweep

    if args.episodes:
        path = plot_episodes(args.sweep, args.episodes, out=args.out, num_agents=args.agents, start=args.start)
    else:
        if not args.y or not args.group_by:
            raise SpecError("plot: give --y METRIC and --group-by KEY (or --episodes RUN ...)")
        path = plot_sweep(args.sweep, y=args.y, x=args.x, group_by=args.group_by,
                          filters=parse_filters(args.filter), out=args.out, include_partial=args.include_partial,
                          panel_by=args.panel_by)
    print(path)
    return 0


def register_commands(subparsers: Any) -> None:
    """Add ``sweep``, ``summarize``, ``evaluate-sweep`` and ``plot`` to ``python -m ppo``'s subparsers.

    Each subcommand sets ``func`` (``args.func(args)`` returns the exit code).
    """
    s = subparsers.add_parser("sweep", help="run (or resume) a sweep of configs x seeds from a spec TOML")
    s.add_argument("spec", help="sweep spec TOML (see ppo/sweep.py and experiments/)")
    s.add_argument("--out", help="sweep directory (default: runs/<spec name>/ next to the spec)")
    s.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2) // 2),
                   help="runs at once, local backend (0: in this process; default: half the CPU cores)")
    s.add_argument("--backend", choices=("local", "slurm"), default="local")
    s.add_argument("--partition", help="slurm: partition")
    s.add_argument("--time-min", type=int, default=60, help="slurm: time limit per job in minutes "
                   "(jobs at the limit are requeued and resume)")
    s.add_argument("--cpus-per-task", type=int, default=1, help="slurm: CPUs (and torch threads) per run")
    s.add_argument("--mem-gb", type=float, default=4, help="slurm: memory per run")
    s.add_argument("--array-parallelism", type=int, default=64, help="slurm: jobs of the array running at once")
    s.add_argument("--cluster", default=None, help=argparse.SUPPRESS)  # submitit cluster (tests: local)
    s.add_argument("--no-wait", action="store_true", help="slurm: submit and return")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--dry-run", action="store_true", help="list the run directories and stop")
    s.set_defaults(func=_cmd_sweep)

    def eval_options(p: argparse.ArgumentParser, required: bool) -> None:
        p.add_argument("--agents", type=_agents, required=required,
                       help="evaluate every finished run on these agent counts, e.g. 5,10,20")
        p.add_argument("--episodes", type=int, help="evaluation episodes (default: eval.episodes of each run)")
        p.add_argument("--start", choices=("circle", "random"), help="start formation (default: eval.start)")

    m = subparsers.add_parser("summarize", help="write SWEEP/summary.csv: grid values and final metrics per run")
    m.add_argument("sweep", help="sweep directory")
    m.add_argument("--out", help="CSV path (default: SWEEP/summary.csv)")
    eval_options(m, required=False)
    m.set_defaults(func=_cmd_summarize)

    e = subparsers.add_parser("evaluate-sweep", help="evaluate every finished run on several agent counts (cached)")
    e.add_argument("sweep", help="sweep directory")
    eval_options(e, required=True)
    e.set_defaults(func=_cmd_evaluate)

    p = subparsers.add_parser("plot", help="mean learning curves +- standard error per group, or example episodes")
    p.add_argument("sweep", help="sweep directory")
    p.add_argument("--y", help="metric column of metrics.csv, e.g. eval_final_reward")
    p.add_argument("--x", default="iteration", help="x column (default: iteration)")
    p.add_argument("--group-by", action="append", default=[], metavar="KEY",
                   help="grid key (full or its label) whose values are the curves; repeat for side-by-side panels")
    p.add_argument("--panel-by", metavar="KEY",
                   help="one panel per value of this grid key, each with the curves of the one --group-by key")
    p.add_argument("--filter", action="append", default=[], metavar="KEY=VALUE",
                   help="keep runs with this grid value (repeatable; the same key twice: either value)")
    p.add_argument("--include-partial", action="store_true", help="also plot unfinished runs")
    p.add_argument("--episodes", nargs="+", metavar="RUN", help="draw one evaluation episode of each of these runs")
    p.add_argument("--agents", type=int, help="--episodes: number of agents (default: as trained)")
    p.add_argument("--start", choices=("circle", "random"), help="--episodes: start formation")
    p.add_argument("--out", help="PNG path (default: in SWEEP)")
    p.set_defaults(func=_cmd_plot)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m ppo.sweep sweep|summarize|evaluate-sweep|plot ...``."""
    parser = argparse.ArgumentParser(prog="python -m ppo.sweep", description="sweeps of ppo runs")
    register_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    from ppo.sweep import main as _main  # the importable module, so that spawn workers find run_one

    sys.exit(_main())
