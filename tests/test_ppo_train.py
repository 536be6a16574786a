"""End to end: a short training run improves, kill -9 + resume is bit-identical, NaN stops cleanly,
evaluation uses the saved normalizer statistics, the CLI writes its files."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from test_ppo_fake_env import FakeRendezvous
from test_ppo_fake_env import make as fake_make

import ppo.train as ppo_train
from ppo.checkpoint import load_checkpoint
from ppo.cli import main as cli_main
from ppo.config import make_config
from ppo.train import NonFiniteError, Trainer, load_run

ROOT = Path(__file__).resolve().parents[1]

#: A tiny run of the real rendezvous env: 4 worlds x 3 agents, 4-step episodes.
TINY = [
    "env.num_envs=4",
    "env.num_agents=3",
    "env.options.max_steps=4",
    "ppo.num_steps=4",
    "policy.latent_size=4",
    "policy.actor_hidden_sizes=[4]",
    "policy.critic_hidden_sizes=[4]",
    "ppo.update_epochs=2",
    "ppo.num_minibatches=2",
    "train.num_iterations=6",
    "train.checkpoint_every=2",
    "train.eval_every=0",
    "train.num_threads=1",
    "train.progress=false",
    "train.plots=false",
    "train.tensorboard=false",
    "eval.episodes=2",
]
#: TINY for the fake env (tests/test_ppo_fake_env.py), which has no success rule: no early stop on the
#: rendezvous preset's random-start solved rate
FAKE_TINY = TINY + ['train.stop_metric=""']


def _cli(args: list[str], **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kwargs,
    )


def _train_args(out: Path) -> list[str]:
    return ["-m", "ppo", "train", "rendezvous", "--out", str(out)] + [a for s in TINY for a in ("--set", s)]


# A wrapper that slows training down after the first checkpoint and signals it, so that the
# SIGKILL lands in the middle of a later iteration; `{module}.{trainer}` is the trainer class it slows.
SLOW_WRAPPER = """
import sys, time, pathlib
import {module} as t
flag = pathlib.Path(sys.argv[1])
save, rollout = t.{trainer}.save, t.{trainer}.rollout
def slow_save(self):
    save(self)
    flag.write_text(str(self.iteration))
def slow_rollout(self, iteration):
    if flag.exists():
        time.sleep(0.3)
    return rollout(self, iteration)
t.{trainer}.save, t.{trainer}.rollout = slow_save, slow_rollout
from ppo.cli import main
sys.argv = ["ppo"] + sys.argv[2:]
sys.exit(main())
"""


def kill_after_first_checkpoint(
    tmp_path: Path, train_args: list[str], module: str = "ppo.train", trainer: str = "Trainer"
) -> None:
    """Run ``python -m ppo train ...`` (``train_args`` without ``-m ppo``) slowed after its first checkpoint,
    and SIGKILL it inside a later iteration."""
    flag, wrapper = tmp_path / "checkpointed", tmp_path / "slow.py"
    wrapper.write_text(SLOW_WRAPPER.format(module=module, trainer=trainer))
    process = _cli([str(wrapper), str(flag)] + train_args)
    deadline = time.time() + 300  # generous: a loaded 2-core machine can take a minute to import torch and checkpoint
    while not flag.exists() and process.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert flag.exists(), process.communicate()[0]
    time.sleep(0.4)  # inside a later iteration
    os.kill(process.pid, signal.SIGKILL)
    process.wait()


def test_kill_and_resume_is_bit_identical(tmp_path, capsys) -> None:
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    kill_after_first_checkpoint(tmp_path, _train_args(killed)[2:])
    interrupted_at = load_checkpoint(str(killed / "checkpoint.pt"))["iteration"]
    assert 2 <= interrupted_at < 6
    # the uninterrupted run, in this process (same code path as the CLI)
    torch.set_num_threads(1)
    assert cli_main(_train_args(straight)[2:]) == 0
    p_resume = _cli(_train_args(killed))
    out, _ = p_resume.communicate(timeout=120)
    assert p_resume.returncode == 0, out

    a, b = load_checkpoint(str(straight / "checkpoint.pt")), load_checkpoint(str(killed / "checkpoint.pt"))
    assert a["iteration"] == b["iteration"] == 6
    for name, tensor in a["model"].items():
        assert torch.equal(tensor, b["model"][name]), name
    for (i, s1), s2 in zip(a["optimizer"]["state"].items(), b["optimizer"]["state"].values()):
        assert all(torch.equal(s1[k], s2[k]) for k in s1), i
    for field, stats in a["obs_normalizer"].items():
        assert (
            torch.equal(stats["mean"], b["obs_normalizer"][field]["mean"])
            and stats["count"] == b["obs_normalizer"][field]["count"]
        )
    assert torch.equal(a["reward_scaler"]["rms"]["var"], b["reward_scaler"]["rms"]["var"])
    rows = list(csv.DictReader(open(killed / "metrics.csv")))
    assert [int(r["iteration"]) for r in rows] == list(range(1, 7))  # no duplicated iterations after the resume

    # rerunning a finished run does nothing; a different configuration is refused
    assert cli_main(_train_args(killed)[2:]) == 0
    assert load_checkpoint(str(killed / "checkpoint.pt"))["iteration"] == 6
    assert cli_main(_train_args(killed)[2:] + ["--set", "ppo.gamma=0.5"]) == 1
    assert "ppo.gamma" in capsys.readouterr().err


def test_short_training_improves_the_reward(tmp_path) -> None:
    torch.set_num_threads(1)
    config = make_config(
        "rendezvous",
        overrides=[
            "env.num_envs=16",
            "env.num_agents=4",
            "ppo.learning_rate=3e-3",
            "policy.latent_size=8",
            "policy.actor_hidden_sizes=[8]",
            "policy.critic_hidden_sizes=[8]",
            "train.num_iterations=12",
            "train.eval_every=0",
            "train.checkpoint_every=100",
            "train.progress=false",
            "train.plots=false",
            "train.tensorboard=false",
        ],
    )
    trainer = Trainer(config, str(tmp_path / "run"))
    trainer.run()
    first, last = trainer.rows[:2], trainer.rows[-2:]

    def mean(rows, key):
        return sum(r[key] for r in rows) / len(rows)

    # sampled training episodes: higher return, and the swarm ends closer together
    assert mean(last, "episode_return") > mean(first, "episode_return") + 0.5
    assert mean(last, "episode_mean_pairwise_distance") < 0.95 * mean(first, "episode_mean_pairwise_distance")


class NaNAfter(FakeRendezvous):
    """Observations turn NaN from the given env step on."""

    nan_from_step = 10

    def _observe(self):
        obs = super()._observe()
        self._steps = getattr(self, "_steps", -1) + 1
        return obs.replace(edges=obs.edges * float("nan")) if self._steps > self.nan_from_step else obs


def test_non_finite_observation_stops_and_keeps_the_last_checkpoint(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(ppo_train, "_swarm_make", lambda name, **kw: NaNAfter(**kw))
    out = tmp_path / "nan"
    # 2 steps per iteration, reset + 2 observations per step: NaN from the 4th iteration on
    args = [
        "train",
        "rendezvous",
        "--out",
        str(out),
        "--set",
        "env.options.max_steps=2",
        "--set",
        "ppo.num_steps=2",
        "--set",
        "train.checkpoint_every=1",
        "--set",
        "train.progress=false",
        "--set",
        "train.plots=false",
        "--set",
        "train.tensorboard=false",
        "--set",
        "env.num_envs=2",
        "--set",
        "env.num_agents=3",
        "--set",
        "train.num_iterations=10",
        "--set",
        "ppo.num_minibatches=2",
        "--set",
        "ppo.update_epochs=1",
        "--set",
        'train.stop_metric=""',  # the test env has no success rule to stop on
    ]
    assert cli_main(args) == 3
    assert "non-finite value in the" in capsys.readouterr().err
    state = load_checkpoint(str(out / "checkpoint.pt"))
    assert 1 <= state["iteration"] < 10
    assert all(torch.isfinite(t).all() for t in state["model"].values())


@pytest.mark.parametrize(
    "break_it,message",
    [
        (lambda p: p.log_std.fill_(float("inf")), "non-finite action"),
        (lambda p: p.critic_head.linear_layers[-1].bias.fill_(float("nan")), "non-finite loss"),
    ],
)
def test_non_finite_action_or_loss_raises(tmp_path, break_it, message) -> None:
    config = make_config("rendezvous", overrides=FAKE_TINY + ["train.num_iterations=1"])
    trainer = Trainer(config, str(tmp_path / "run"), env_factory=fake_make)
    with torch.no_grad():
        break_it(trainer.policy)
    with pytest.raises(NonFiniteError, match=message):
        trainer.run()
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_evaluate_cli_uses_saved_statistics(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(ppo_train, "_swarm_make", fake_make)
    run = tmp_path / "run"
    config = make_config("rendezvous", overrides=FAKE_TINY + ["train.num_iterations=3", "train.plots=true"])
    trainer = Trainer(config, str(run), env_factory=fake_make)
    trainer.run()
    assert (run / "learning_curve.png").stat().st_size > 0 and (run / "eval_episode.png").stat().st_size > 0
    expected = trainer.evaluate(num_agents=5, episodes=2)
    loaded = load_run(str(run), env_factory=fake_make)
    for field, rms in trainer.obs_normalizer.stats.items():
        assert torch.equal(loaded.obs_normalizer.stats[field].mean, rms.mean)
        assert torch.equal(loaded.obs_normalizer.stats[field].var, rms.var)
    assert cli_main(["evaluate", str(run), "--agents", "5", "--episodes", "2"]) == 0
    result = json.loads((run / "eval-5agents.json").read_text())
    assert result["num_agents"] == 5 and result["random_episodes"] == 2 and result["checkpoint_iteration"] == 3
    assert result["circle_trajectories"] == 1
    assert result["mean_return"] == pytest.approx(expected["mean_return"])
    assert result["random_mean_return"] == pytest.approx(expected["random_mean_return"])
    assert "final_mean_pairwise_distance" in result and "random_final_mean_pairwise_distance" in result


#: Tiny real pursuit runs whose episodes run across iterations (7-step episodes, 5-step rollouts),
#: with catches (large catch radius): the env state (evaders, generator, counters) is checkpointed.
TINY_PURSUIT = [
    "env.num_envs=4",
    "env.num_agents=3",
    "ppo.num_steps=5",
    "train.reset_each_iteration=false",
    "env.options.world_size=10.0",
    "env.options.max_steps=7",
    "env.options.catch_radius=2.0",
    "policy.latent_size=4",
    "policy.actor_hidden_sizes=[4]",
    "policy.critic_hidden_sizes=[4]",
    "ppo.update_epochs=2",
    "ppo.num_minibatches=2",
    "train.num_iterations=6",
    "train.checkpoint_every=3",
    "train.eval_every=0",
    "train.num_threads=1",
    "train.progress=false",
    "train.plots=false",
    "train.tensorboard=false",
    "eval.episodes=2",
    # as the first pursuit preset: random training starts, std 1 (so that the tiny runs catch)
    'train.start="random"',
    "policy.log_std_init=0.0",
]


@pytest.mark.parametrize("start", ["circle", "random"])
def test_train_start_sets_the_training_start(tmp_path, start) -> None:
    """``train.start`` is the start formation of the training resets (the pursuit preset: circle)."""
    config = make_config("pursuit", overrides=TINY_PURSUIT + [f'train.start="{start}"'])
    trainer = Trainer(config, str(tmp_path), log=lambda s: None)
    pos = trainer.env.positions
    assert bool((pos == pos[0]).all()) == (start == "circle")
    trainer.rollout(1)  # the per-iteration reset keeps the mode, as do the autoresets
    assert trainer.env.get_state()["start"] == start


class _Killed(Exception):
    pass


@pytest.mark.parametrize(
    "extra",
    [[], ["env.options.num_evaders=3"], ["policy.type_combine=mean"]],
    ids=["single-voronoi", "multi-respawn", "type-combine-mean"],
)
def test_pursuit_resume_across_episodes_is_bit_identical(tmp_path, monkeypatch, extra) -> None:
    """Stopped right after the checkpoint of iteration 3 (mid-episode) and resumed by a fresh Trainer
    (a fresh env), a pursuit run ends bit-identical to an uninterrupted one."""
    torch.set_num_threads(1)
    config = make_config("pursuit", overrides=TINY_PURSUIT + extra)
    straight = Trainer(config, str(tmp_path / "straight"), log=lambda s: None)
    straight.run()

    save = Trainer.save

    def save_then_die(self: Trainer) -> None:
        save(self)
        if self.iteration == 3:
            raise _Killed

    monkeypatch.setattr(Trainer, "save", save_then_die)
    with pytest.raises(_Killed):
        Trainer(config, str(tmp_path / "killed"), log=lambda s: None).run()
    monkeypatch.setattr(Trainer, "save", save)
    state = load_checkpoint(str(tmp_path / "killed" / "checkpoint.pt"))
    assert state["iteration"] == 3 and state["env_state"]["kind"] == "get_state"
    assert bool((state["env_state"]["state"]["elapsed"] > 0).any())  # episodes are cut by the checkpoint
    resumed = Trainer(config, str(tmp_path / "killed"), log=lambda s: None)
    resumed.run()
    assert resumed.resumed

    a, b = (
        load_checkpoint(str(tmp_path / "straight" / "checkpoint.pt")),
        load_checkpoint(str(tmp_path / "killed" / "checkpoint.pt")),
    )
    assert a["iteration"] == b["iteration"] == 6
    for name, tensor in a["model"].items():
        assert torch.equal(tensor, b["model"][name]), name
    ea, eb = a["env_state"]["state"], b["env_state"]["state"]
    for key, value in ea.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, eb[key]), key
        else:
            assert value == eb[key], key
    rows_a = list(csv.DictReader(open(tmp_path / "straight" / "metrics.csv")))
    rows_b = list(csv.DictReader(open(tmp_path / "killed" / "metrics.csv")))
    skip = {"time", "agent_steps_per_s", "rollout_s", "update_s"}
    assert [{k: v for k, v in r.items() if k not in skip} for r in rows_a] == [
        {k: v for k, v in r.items() if k not in skip} for r in rows_b
    ]
    assert sum(float(r.get("episode_episode_catches") or 0) for r in rows_a) > 0  # catches happened


def test_render_episode_draws_the_evaluated_episode(tmp_path, monkeypatch) -> None:
    """``Trainer.render_episode`` (``swarm.render_episode`` driven by ``policy_action_fn``) records the
    same episode as the circle-start trajectory of :meth:`Trainer.evaluate` (same seed and actions): real pursuit
    env, hetero observations."""
    import swarm
    from ppo import policy_action_fn, run_episodes
    from ppo.train import make_env

    config = make_config("pursuit", overrides=TINY_PURSUIT + ["eval.episodes=1"])
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    trainer.run()
    recorded = []
    original = swarm.render.rollout

    def recording_rollout(*args, **kwargs):
        recorded.append(original(*args, **kwargs))
        return recorded[-1]

    monkeypatch.setattr(swarm.render, "rollout", recording_rollout)
    path = trainer.render_episode(str(tmp_path / "episode.png"))
    assert Path(path).stat().st_size > 0 and len(recorded) == 1
    traj = recorded[0]
    assert set(traj.task_positions) == {"evader"} and traj.positions.shape[1] == 3
    expected = trainer.evaluate()  # its circle-start trajectory
    assert traj.episode_return == pytest.approx(expected["mean_return"], rel=1e-5)
    assert traj.num_steps == expected["episode_length"]
    # the action function is the policy's deterministic mean on normalized observations
    env = make_env(config, num_envs=1)
    act = policy_action_fn(trainer.policy, trainer.obs_normalizer)
    again = run_episodes(act, env, start="circle", seed=config.eval.seed)
    assert again["mean_return"] == expected["mean_return"]


def test_eval_agent_counts_log_other_swarm_sizes(tmp_path) -> None:
    """``eval.agent_counts`` evaluates the same policy on other agent counts at every evaluation
    (thesis 6.2 learning curves); the last row matches a fresh evaluation of the final policy."""
    config = make_config(
        "rendezvous", overrides=TINY + ["train.num_iterations=4", "train.eval_every=2", "eval.agent_counts=[2, 3, 5]"]
    )
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    trainer.run()
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    evaluated = [r for r in rows if r["eval_final_mean_pairwise_distance"]]
    assert [int(r["iteration"]) for r in evaluated] == [2, 4]
    for m in (2, 5):
        assert all(r[f"eval_n{m}_final_mean_pairwise_distance"] for r in evaluated)
        expected = trainer.evaluate(num_agents=m)
        assert float(rows[-1][f"eval_n{m}_mean_return"]) == pytest.approx(expected["mean_return"])
    assert float(rows[-1]["eval_n5_mean_return"]) != float(rows[-1]["eval_n2_mean_return"])
    # the training size (3 agents) reuses the main evaluation instead of running it again
    assert all(r["eval_n3_mean_return"] == r["eval_mean_return"] for r in evaluated)
