"""Episode-success metrics of ppo.run_episodes: capture_rate and mean_capture_time (pursuit),
solved_rate (rendezvous), none for dispersion."""

from __future__ import annotations

import math

import torch

import swarm
from ppo import run_episodes


def _env(num_envs: int = 4, **options):
    return swarm.make("pursuit", num_envs=num_envs, num_agents=6, max_steps=60, **options)


def test_chase_from_the_circle_catches_and_times_the_capture() -> None:
    r = run_episodes(swarm.chase_policy(), _env(), start="circle", seed=0)
    assert r["capture_rate"] == 1.0 and r["terminated_rate"] == 1.0
    assert 1 <= r["mean_capture_time"] < 60 and r["mean_capture_time"] == r["mean_episode_length"]


def test_standing_still_never_catches() -> None:
    r = run_episodes(lambda obs, env: torch.zeros(env.num_envs, env.num_agents, 2), _env(), start="random", seed=0)
    assert r["capture_rate"] == 0.0 and math.isnan(r["mean_capture_time"])
    assert r["mean_episode_length"] == 60.0 and r["terminated_rate"] == 0.0


def test_multi_evader_capture_time_is_the_first_catch() -> None:
    env = _env(num_envs=3, num_evaders=3, evader_speed_ratio=0.0, catch_radius=30.0)  # caught at once
    r = run_episodes(lambda obs, env: torch.zeros(env.num_envs, env.num_agents, 2), env, start="random", seed=0)
    assert r["capture_rate"] == 1.0 and r["mean_capture_time"] == 1.0 and r["mean_episode_length"] == 60.0


def test_rendezvous_has_no_capture_metrics() -> None:
    env = swarm.make("rendezvous", num_envs=2, num_agents=3, max_steps=5)
    r = run_episodes(lambda obs, env: torch.zeros(2, 3, 2), env, start="circle", seed=0)
    assert "capture_rate" not in r and r["mean_episode_length"] == 5.0
    assert r["solved_rate"] == 0.0 and math.isnan(r["mean_solved_time"])  # standing still on the circle


def test_rendezvous_gathering_is_solved() -> None:
    env = swarm.make("rendezvous", num_envs=2, num_agents=3, max_steps=24)
    r = run_episodes(swarm.gather_policy(), env, start="circle", seed=0)
    assert r["solved_rate"] == 1.0 and 1 < r["mean_solved_time"] <= 24
    assert r["final_mean_pairwise_distance"] <= 0.02


def test_dispersion_reports_no_success() -> None:
    env = swarm.make("dispersion", num_envs=2, num_agents=3, max_steps=3)
    r = run_episodes(swarm.spread_policy(), env, start="circle", seed=0)
    assert not any(k.endswith("_rate") and k != "terminated_rate" for k in r)
