"""Bad inputs to ``python -m ppo``: one line on stderr naming the culprit, exit status != 0, no
traceback, nothing written; and the reliability of runs (locks, damaged checkpoints, resumes).

The table drives ``ppo.cli.main(argv)`` in this process (fast); one case runs as a subprocess to
check the real exit status and stderr.
"""

from __future__ import annotations

import csv
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import attrs
import pytest
import torch
from test_ppo_train import TINY

import graphblocks
import ppo
import ppo.train as ppo_train
import swarm
from ppo.checkpoint import load_checkpoint, previous_checkpoint_path
from ppo.cli import main
from ppo.config import make_config

ROOT = Path(__file__).resolve().parents[1]
# the sections (teams is a table of tables, ppo.team_config; tests/test_ppo_teams.py)
SECTIONS = {name: type(getattr(ppo.Config(), name)) for name in attrs.fields_dict(ppo.Config) if name != "teams"}


def _sets(extra: list[str] = ()) -> list[str]:
    return [a for s in [*TINY, *extra] for a in ("--set", s)]


def _train(out: Path, extra: list[str] = (), *flags: str) -> list[str]:
    return ["train", "rendezvous", "--out", str(out), *_sets(extra), *flags]


def _cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """``main(argv)``: its exit status (argparse's SystemExit included), stdout and stderr."""
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def _files(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_size for p in sorted(root.rglob("*"))}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A complete tiny run of 2 iterations with a checkpoint after each (so a previous one is kept)."""
    out = tmp_path_factory.mktemp("trained") / "run"
    assert main(_train(out, ["train.num_iterations=2", "train.checkpoint_every=1"])) == 0
    return out


def _copy(run: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run, tmp_path / "copy"))


def _lrs(run: Path) -> dict[int, float]:
    with open(run / "metrics.csv") as f:
        return {int(r["iteration"]): float(r["learning_rate"]) for r in csv.DictReader(f)}


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


# Each case: (id, argv from (tmp_path, trained run copy), text the one-line error must contain).
CASES = [
    ("env option out of range", lambda t, r: _train(t / "o", ["env.options.world_size=-5"]), "env.options.world_size"),
    ("unknown env option", lambda t, r: _train(t / "o", ["env.options.wrold_size=5"]), "'wrold_size'"),
    ("too few agents", lambda t, r: _train(t / "o", ["env.num_agents=1"]), "env.num_agents"),
    ("eval.agent_counts", lambda t, r: _train(t / "o", ["eval.agent_counts=[1]"]), "eval.agent_counts"),
    ("learning_rate inf", lambda t, r: _train(t / "o", ["ppo.learning_rate=inf"]), "ppo.learning_rate"),
    ("adam_eps inf", lambda t, r: _train(t / "o", ["ppo.adam_eps=inf"]), "ppo.adam_eps"),
    ("gamma nan", lambda t, r: _train(t / "o", ["ppo.gamma=nan"]), "ppo.gamma"),
    ("stop_threshold -inf", lambda t, r: _train(t / "o", ["train.stop_threshold=-inf"]), "train.stop_threshold"),
    ("env option inf", lambda t, r: _train(t / "o", ["env.options.max_speed=inf"]), "env.options.max_speed"),
    (
        "unknown stop_metric",
        lambda t, r: _train(t / "o", ["train.stop_metric=final_mean_distance"]),
        "train.stop_metric",
    ),
    ("env.task against TASK", lambda t, r: _train(t / "o", ["env.task=pursuit"]), "env.task"),
    ("rollout not whole episodes", lambda t, r: _train(t / "o", ["ppo.num_steps=5"]), "ppo.num_steps"),
    ("unknown section", lambda t, r: _train(t / "o", ["bogus.key=1"]), "bogus"),
    ("unknown task", lambda t, r: ["train", "swarming", "--out", str(t / "o")], "swarming"),
    ("unknown argument", lambda t, r: _train(t / "o", [], "--bogus"), "--bogus"),
    (
        "--config a directory",
        lambda t, r: ["train", "rendezvous", "--config", str(t), "--out", str(t / "o")],
        "is a directory",
    ),
    (
        "--config not UTF-8",
        lambda t, r: ["train", "rendezvous", "--config", str(t / "latin1.toml"), "--out", str(t / "o")],
        "latin1.toml: not a UTF-8",
    ),
    ("--config missing", lambda t, r: ["train", "rendezvous", "--config", str(t / "nope.toml")], "nope.toml"),
    ("--config not TOML", lambda t, r: ["train", "rendezvous", "--config", str(t / "broken.toml")], "broken.toml"),
    ("--out a file", lambda t, r: _train(t / "afile"), "--out"),
    ("--out below a file", lambda t, r: _train(t / "afile" / "run"), "--out"),
    (
        "more iterations without --extend",
        lambda t, r: _train(r, ["train.num_iterations=4", "train.checkpoint_every=1"]),
        "--extend",
    ),
    (
        "changed config on resume",
        lambda t, r: _train(r, ["train.num_iterations=2", "train.checkpoint_every=1", "ppo.gamma=0.9"]),
        "ppo.gamma",
    ),
    ("evaluate --agents 0", lambda t, r: ["evaluate", str(r), "--agents", "0"], "--agents"),
    ("evaluate --agents -3", lambda t, r: ["evaluate", str(r), "--agents", "-3"], "--agents"),
    ("evaluate --agents x", lambda t, r: ["evaluate", str(r), "--agents", "x"], "--agents"),
    ("evaluate --episodes 0", lambda t, r: ["evaluate", str(r), "--episodes", "0"], "--episodes"),
    ("evaluate --episodes -1", lambda t, r: ["evaluate", str(r), "--episodes", "-1"], "--episodes"),
    (
        "evaluate-sweep --episodes 0",
        lambda t, r: ["evaluate-sweep", str(t), "--agents", "5", "--episodes", "0"],
        "--episodes",
    ),
    ("summarize --episodes -2", lambda t, r: ["summarize", str(t), "--agents", "5", "--episodes", "-2"], "--episodes"),
    ("sweep --workers -1", lambda t, r: ["sweep", str(t / "spec.toml"), "--workers", "-1"], "--workers"),
    ("sweep --mem-gb inf", lambda t, r: ["sweep", str(t / "spec.toml"), "--mem-gb", "inf"], "--mem-gb"),
    ("evaluate 1 agent", lambda t, r: ["evaluate", str(r), "--agents", "1"], "--agents 1"),
    ("evaluate without a run", lambda t, r: ["evaluate", str(t / "nothing")], "checkpoint.pt"),
    (
        "evaluate --output below a file",
        lambda t, r: ["evaluate", str(r), "--output", str(t / "afile" / "x.json")],
        "afile",
    ),
    ("defaults of an unknown task", lambda t, r: ["defaults", "swarming"], "swarming"),
]


@pytest.mark.parametrize("argv,culprit", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_naming_it_and_writes_nothing(tmp_path, trained, capsys, argv, culprit) -> None:
    (tmp_path / "afile").write_text("not a directory\n")
    (tmp_path / "latin1.toml").write_bytes("[env]\nnum_agents = 3 # caf\xe9\n".encode("latin-1"))
    (tmp_path / "broken.toml").write_text("[env\n")
    run = _copy(trained, tmp_path)
    before = _files(tmp_path)
    code, _, err = _cli(argv(tmp_path, run), capsys)
    assert code not in (0, None)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "error: " in lines[0] and culprit in lines[0], err
    assert _files(tmp_path) == before


def test_a_bad_input_in_a_real_process_exits_1_with_one_line(tmp_path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "ppo", *_train(tmp_path / "o", ["env.options.world_size=-5"])],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == ["error: env.options.world_size: expected a finite number > 0, got -5"]
    assert not (tmp_path / "o").exists()


def test_every_bad_input_error_is_a_graphblocks_input_error() -> None:
    for error in (
        graphblocks.GraphValidationError,
        graphblocks.AggregationError,
        swarm.ConfigError,
        swarm.ActionError,
        ppo.ConfigError,
        ppo.CheckpointError,
        ppo.RunLockedError,
    ):
        assert issubclass(error, graphblocks.InputError) and issubclass(error, ValueError), error
    assert not issubclass(ppo.NonFiniteError, ValueError)  # not the input's fault: exit status 3


FLOAT_KEYS = [
    f"{name}.{f.name}"
    for name, section in SECTIONS.items()
    for f in attrs.fields(section)
    if f.metadata["kind"] is float
]


def test_every_float_option_rejects_non_finite_values() -> None:
    assert len(FLOAT_KEYS) > 10
    for key in FLOAT_KEYS:
        for value in ("inf", "-inf", "nan"):
            with pytest.raises(ppo.ConfigError, match=f"^{key}: expected a finite number"):
                make_config("rendezvous", overrides=[f"{key}={value}"])


# ----------------------------------------------------------------------------- the run directory lock


def test_a_second_train_refuses_a_held_run_and_takes_over_a_dead_holders_lock(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen(["sleep", "60"])
    try:
        (out / "lock").write_text(f'{{"pid": {holder.pid}, "host": "{socket.gethostname()}"}}')
        code, _, err = _cli(_train(out), capsys)
        assert code == 1 and err.strip().splitlines() == [err.strip()] and f"pid {holder.pid}" in err
        assert sorted(os.listdir(out)) == ["lock"]  # nothing trained, the holder's lock untouched
    finally:
        holder.kill()
        holder.wait()
    code, _, err = _cli(_train(out), capsys)
    assert code == 0 and f"taking over the lock of pid {holder.pid}" in err
    assert (out / "checkpoint.pt").exists() and not (out / "lock").exists()


# ----------------------------------------------------------------------------- outputs and checkpoints


def test_a_complete_run_writes_the_plots_it_lacks(tmp_path, capsys, monkeypatch) -> None:
    out = tmp_path / "run"
    plots = ["train.num_iterations=1", "train.plots=true"]

    def killed(self) -> None:
        raise KeyboardInterrupt  # as if killed while drawing, after the final checkpoint

    with monkeypatch.context() as m:
        m.setattr(ppo_train.Trainer, "write_plots", killed)
        code, _, err = _cli(_train(out, plots), capsys)
    assert code == 130 and "checkpoint" in err
    assert load_checkpoint(str(out / "checkpoint.pt"))["iteration"] == 1
    assert not (out / "learning_curve.png").exists()
    code, stdout, _ = _cli(_train(out, plots), capsys)
    assert code == 0 and "missing plots" in stdout
    assert (out / "learning_curve.png").stat().st_size > 0 and (out / "eval_episode.png").stat().st_size > 0


@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage", "deleted"])
def test_evaluate_falls_back_to_the_previous_checkpoint(tmp_path, trained, capsys, damage) -> None:
    run = _copy(trained, tmp_path)
    latest = run / "checkpoint.pt"
    {
        "truncated": _truncate,
        "empty": lambda p: p.write_bytes(b""),
        "garbage": lambda p: p.write_text("{}\n"),
        "deleted": os.remove,
    }[damage](latest)
    code, out, err = _cli(["evaluate", str(run), "--output", str(tmp_path / "e.json")], capsys)
    assert code == 0
    assert err.startswith("warning: ") and len(err.strip().splitlines()) == 1
    assert "checkpoint.pt" in err and "checkpoint.prev.pt (iteration 1)" in err
    assert '"checkpoint_iteration": 1' in out


def test_both_checkpoints_damaged_is_one_line_naming_them(tmp_path, trained, capsys) -> None:
    run = _copy(trained, tmp_path)
    _truncate(run / "checkpoint.pt")
    (run / "checkpoint.prev.pt").write_bytes(b"")
    for argv in (["evaluate", str(run)], _train(run, ["train.num_iterations=2", "train.checkpoint_every=1"])):
        before = _files(tmp_path)
        code, _, err = _cli(argv, capsys)
        assert code == 1 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert "checkpoint.pt: is truncated" in err and "checkpoint.prev.pt: is empty" in err and "move" in err
        assert _files(tmp_path) == before


def test_resume_from_a_damaged_checkpoint_continues_from_the_previous_one_exactly(tmp_path, capsys) -> None:
    extra = ["train.num_iterations=3", "train.checkpoint_every=1"]
    straight = tmp_path / "straight"
    assert _cli(_train(straight, extra), capsys)[0] == 0
    damaged = Path(shutil.copytree(straight, tmp_path / "damaged"))
    _truncate(damaged / "checkpoint.pt")  # checkpoint 3 cut short: iteration 3 is trained again from checkpoint 2
    code, _, err = _cli(_train(damaged, extra), capsys)
    assert code == 0 and "using the previous checkpoint" in err and "(iteration 2)" in err
    a, b = load_checkpoint(str(straight / "checkpoint.pt")), load_checkpoint(str(damaged / "checkpoint.pt"))
    assert a["iteration"] == b["iteration"] == 3
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert _lrs(damaged) == _lrs(straight)


def test_save_keeps_one_previous_checkpoint(tmp_path) -> None:
    from ppo.checkpoint import CHECKPOINT_KEYS, save_checkpoint

    path = str(tmp_path / "checkpoint.pt")
    for i in (1, 2, 3):
        save_checkpoint(path, {**{k: None for k in CHECKPOINT_KEYS}, "iteration": i})
    assert load_checkpoint(path)["iteration"] == 3
    assert load_checkpoint(previous_checkpoint_path(path))["iteration"] == 2
    assert sorted(os.listdir(tmp_path)) == ["checkpoint.prev.pt", "checkpoint.pt"]


# ----------------------------------------------------------------------------- resume


def test_more_iterations_on_resume_needs_extend_and_says_what_the_rate_does(tmp_path, trained, capsys) -> None:
    run = _copy(trained, tmp_path)
    longer = ["train.num_iterations=4", "train.checkpoint_every=1"]
    code, _, err = _cli(_train(run, longer), capsys)
    assert code == 1 and "train.num_iterations" in err and "--extend" in err
    code, out, _ = _cli(_train(run, longer, "--extend"), capsys)
    assert code == 0 and "2 -> 4 at iteration 2 (--extend)" in out
    lr = make_config("rendezvous", overrides=TINY).ppo.learning_rate
    assert _lrs(run) == pytest.approx({1: lr, 2: lr / 2, 3: lr / 2, 4: lr / 4})  # 2-, then 4-iteration schedule
    code, out, _ = _cli(_train(run, longer), capsys)  # the extended run is complete
    assert code == 0 and "already complete (4 iterations)" in out


def test_resume_warns_about_lost_metrics_rows_and_another_thread_count(tmp_path, trained, capsys) -> None:
    run = _copy(trained, tmp_path)
    longer = ["train.num_iterations=3", "train.checkpoint_every=1"]
    lines = (run / "metrics.csv").read_text().splitlines()
    (run / "metrics.csv").write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])  # row 2 cut
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(threads + 1)
        code, _, err = _cli(_train(run, [*longer, "train.num_threads=0"], "--extend"), capsys)
    finally:
        torch.set_num_threads(threads)
    assert code == 0
    assert "metrics.csv: has 1 row(s) cut short; the rows of 1 iteration(s) (2) are lost" in err
    assert f"written with {threads} torch threads and this process has {threads + 1}" in err
    assert sorted(_lrs(run)) == [1, 3]
    os.remove(run / "metrics.csv")
    code, _, err = _cli(_train(run, [*longer, "train.num_iterations=4"], "--extend"), capsys)
    assert code == 0 and "metrics.csv: is missing; the rows of 3 iteration(s) (1-3) are lost" in err


def test_train_removes_temporaries_of_dead_processes_only(tmp_path, trained, capsys) -> None:
    run = _copy(trained, tmp_path)
    dead = subprocess.Popen(["true"])
    dead.wait()
    alive = os.getppid()
    stale = [
        f"checkpoint.pt.tmp{dead.pid}",
        f"learning_curve.png.tmp{dead.pid}.png",
        f".eval_episode.tmp{dead.pid}.png",
    ]
    kept = [f"eval-circle-3agents.json.tmp{alive}", "notes.tmp12.txt"]
    for name in stale + kept:
        (run / name).write_text("x")
    code, out, _ = _cli(_train(run, ["train.num_iterations=2", "train.checkpoint_every=1"]), capsys)
    assert code == 0 and "removed 3 temporary file(s)" in out
    assert not any((run / name).exists() for name in stale) and all((run / name).exists() for name in kept)


def test_tensorboard_has_no_duplicate_steps_after_a_kill_before_the_first_checkpoint(
    tmp_path, capsys, monkeypatch
) -> None:
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    out = tmp_path / "run"
    extra = ["train.num_iterations=3", "train.checkpoint_every=3", "train.tensorboard=true"]
    save = ppo_train.Trainer.save

    def killed_at_first_save(self) -> None:
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(ppo_train.Trainer, "save", killed_at_first_save)
        assert _cli(_train(out, extra), capsys)[0] == 130  # iterations 1-3 logged, no checkpoint
    assert ppo_train.Trainer.save is save and not (out / "checkpoint.pt").exists()
    assert _cli(_train(out, extra), capsys)[0] == 0
    events = event_accumulator.EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    assert [e.step for e in events.Scalars("mean_reward")] == [1, 2, 3]


def test_an_os_error_mid_run_is_one_line_and_keeps_the_checkpoint(tmp_path, capsys, monkeypatch) -> None:
    out = tmp_path / "run"
    write = ppo_train.atomic_write_text
    calls = []

    def read_only_metrics(path: str, text: str) -> None:
        calls.append(path)
        if path.endswith("metrics.csv") and len(calls) > 1:
            raise PermissionError(13, "Permission denied", path)
        write(path, text)

    monkeypatch.setattr(ppo_train, "atomic_write_text", read_only_metrics)
    code, _, err = _cli(_train(out, ["train.num_iterations=4", "train.checkpoint_every=1"]), capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert f"{out / 'metrics.csv'}: Permission denied" in err and "checkpoint" in err


def test_a_run_directory_that_cannot_be_created_is_one_line(tmp_path, capsys, monkeypatch) -> None:
    def read_only(path, exist_ok=False) -> None:
        raise PermissionError(13, "Permission denied", path)

    monkeypatch.setattr(ppo_train.os, "makedirs", read_only)
    code, _, err = _cli(_train(tmp_path / "ro" / "run"), capsys)
    assert (
        code == 1
        and err.strip() == f"error: --out {tmp_path / 'ro' / 'run'}: cannot create the run directory: Permission denied"
    )
