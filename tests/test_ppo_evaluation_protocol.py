"""The evaluation protocol: circle-start trajectory + seeded random-start set with a success interval."""

from __future__ import annotations

import csv
import json
import math
import warnings

import pytest
import torch

import swarm
from ppo import ConfigError, Trainer, make_config, run_episodes
from ppo.config import Config
from ppo.evaluate import protocol_metrics
from ppo.statistics import wilson_interval
from ppo.train import make_env

TINY = [
    "env.num_envs=4",
    "env.num_agents=3",
    "env.options.max_steps=4",
    "ppo.num_steps=4",
    "policy.latent_size=4",
    "policy.actor_hidden_sizes=[4]",
    "policy.critic_hidden_sizes=[4]",
    "ppo.num_minibatches=2",
    "train.num_iterations=2",
    "train.eval_every=1",
    "train.num_threads=1",
    "train.progress=false",
    "train.plots=false",
    "train.tensorboard=false",
    'train.stop_metric=""',
    "eval.episodes=16",
]


def test_run_episodes_reports_the_success_hook() -> None:
    env = swarm.make("rendezvous", num_envs=5, num_agents=3, max_steps=3)
    r = run_episodes(lambda obs, env: torch.zeros(5, 3, 2), env, start="random", seed=0)
    assert r["success_name"] == "solved" and r["solved_rate"] == 0.0  # random starts, standing still: never met
    dispersion = swarm.make("dispersion", num_envs=2, num_agents=3, max_steps=3)
    assert "success_name" not in run_episodes(lambda obs, env: torch.zeros(2, 3, 2), dispersion, seed=0)


def test_protocol_metrics_names_one_trajectory_and_a_wilson_interval() -> None:
    circle = {
        "episodes": 1,
        "num_agents": 3,
        "start": "circle",
        "mean_return": -1.0,
        "success_name": "solved",
        "solved_rate": 1.0,
    }
    random = {
        "episodes": 64,
        "num_agents": 3,
        "start": "random",
        "mean_return": -2.0,
        "success_name": "solved",
        "solved_rate": 30 / 64,
    }
    m = protocol_metrics(circle, random, confidence=0.9)
    assert m["circle_trajectories"] == 1 and m["solved_rate"] == 1.0 and m["success_name"] == "solved"
    assert m["random_episodes"] == 64 and m["random_solved_rate"] == 30 / 64 and m["random_mean_return"] == -2.0
    assert (m["random_solved_low"], m["random_solved_high"]) == wilson_interval(30, 64, 0.9)
    assert m["confidence"] == 0.9 and m["success_interval"] == "wilson"
    with pytest.raises(ValueError, match="one trajectory"):
        protocol_metrics({**circle, "episodes": 4}, random, 0.95)


def test_evaluation_is_the_fixed_seeded_set_and_touches_no_training_generator(tmp_path) -> None:
    config = make_config("rendezvous", overrides=TINY)
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    torch_state, generator_state = torch.get_rng_state(), trainer.generator.get_state()
    env_state = trainer.env.get_state()
    first = trainer.evaluate()
    assert torch.equal(torch.get_rng_state(), torch_state) and torch.equal(
        trainer.generator.get_state(), generator_state
    )
    after = trainer.env.get_state()
    assert all(not isinstance(v, torch.Tensor) or torch.equal(v, after[k]) for k, v in env_state.items())
    assert json.dumps(trainer.evaluate()) == json.dumps(first)  # the same starts every time (NaN == NaN)
    assert first["circle_trajectories"] == 1 and first["random_episodes"] == 16
    assert first["random_solved_low"] <= first["random_solved_rate"] <= first["random_solved_high"]
    # the random part is run_episodes from eval.seed alone: another train.seed sees the same starts
    other = Trainer(make_config("rendezvous", overrides=TINY + ["train.seed=7"]), str(tmp_path / "b"), log=print)
    zero = lambda obs, env: torch.zeros(env.num_envs, env.num_agents, 2)  # noqa: E731
    a = run_episodes(zero, make_env(trainer.config, num_envs=16), start="random", seed=config.eval.seed)
    b = run_episodes(zero, make_env(other.config, num_envs=16), start="random", seed=other.config.eval.seed)
    assert json.dumps(a) == json.dumps(b)


def test_training_logs_the_success_rate_and_its_interval(tmp_path) -> None:
    config = make_config("rendezvous", overrides=TINY)
    Trainer(config, str(tmp_path), log=lambda s: None).run()
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    for row in rows:
        low, rate, high = (float(row[f"eval_random_solved_{k}"]) for k in ("low", "rate", "high"))
        assert 0.0 <= low <= rate <= high <= 1.0 and high - low > 0.1  # 16 episodes: a wide interval
        assert float(row["eval_solved_rate"]) in (0.0, 1.0) and math.isfinite(float(row["eval_mean_return"]))
        assert "eval_confidence" not in row and "eval_random_episodes" not in row


def test_eval_options_are_validated_and_eval_start_is_retired() -> None:
    with pytest.raises(ConfigError, match=r"eval.confidence: expected a value < 1.0, got 1.0"):
        make_config("rendezvous", overrides=["eval.confidence=1.0"])
    with pytest.raises(ConfigError, match=r"eval.episodes: expected a value >= 1, got 0"):
        make_config("rendezvous", overrides=["eval.episodes=0"])
    assert Config().eval.episodes >= 64
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        config = Config.from_dict({"eval": {"start": "circle", "episodes": 8}})
    assert config.eval.episodes == 8 and [str(w.message).split(":")[0] for w in caught] == ["eval.start"]


def test_world_batches_bound_the_agents_stepped_at_once() -> None:
    from ppo.evaluate import world_batches

    assert world_batches(64, 10, 16384) == [64]  # the proof of concept: one batch, as without a bound
    assert world_batches(64, 10, 0) == [64]
    assert world_batches(5, 3, 7) == [2, 2, 1]
    assert world_batches(64, 10_000, 16384) == [1] * 64  # huge swarms: one world at a time


def test_combined_batches_equal_one_set_of_episodes() -> None:
    from ppo.evaluate import combine_episode_results

    # per-world values: returns [-1, -3 | -2], successes [1, 0 | 1] at steps [2, - | 4]
    a = {"episodes": 2, "num_agents": 3, "start": "random", "episode_length": 4, "mean_return": -2.0}
    a.update(success_name="solved", solved_rate=0.5, mean_solved_time=2.0, final_mean_pairwise_distance=0.1)
    b = {"episodes": 1, "num_agents": 3, "start": "random", "episode_length": 5, "mean_return": -2.0}
    b.update(success_name="solved", solved_rate=1.0, mean_solved_time=4.0, final_mean_pairwise_distance=0.4)
    c = {"episodes": 1, "num_agents": 3, "start": "random", "episode_length": 5, "mean_return": -5.0}
    c.update(success_name="solved", solved_rate=0.0, mean_solved_time=float("nan"), final_mean_pairwise_distance=0.5)
    r = combine_episode_results([a, b, c])
    assert (r["episodes"], r["episode_length"], r["start"]) == (4, 5, "random")
    assert r["mean_return"] == pytest.approx((-1 - 3 - 2 - 5) / 4)
    assert r["solved_rate"] == pytest.approx(2 / 4)
    assert r["mean_solved_time"] == pytest.approx((2 + 4) / 2)  # over the episodes that succeeded
    assert r["final_mean_pairwise_distance"] == pytest.approx((0.1 * 2 + 0.4 + 0.5) / 4)


def test_a_bounded_evaluation_runs_every_episode_in_env_batches(tmp_path) -> None:
    config = make_config("rendezvous", overrides=TINY + ["eval.max_batch_agents=7", "eval.episodes=5"])
    trainer = Trainer(config, str(tmp_path), log=lambda _: None)
    bounded = trainer.evaluate()
    assert bounded["random_episodes"] == 5 and 0.0 <= bounded["random_solved_rate"] <= 1.0
    one_batch = trainer.evaluate(episodes=2)  # 2 worlds x 3 agents fit one batch: seeded eval.seed alone
    env = make_env(config, num_envs=2)
    from ppo.evaluate import evaluate_policy

    direct = evaluate_policy(trainer.policy, trainer.obs_normalizer, env, start="random", seed=config.eval.seed)
    assert one_batch["random_mean_return"] == direct["mean_return"]
