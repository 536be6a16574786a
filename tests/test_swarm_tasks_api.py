"""The public task-hook API of swarm.SwarmEnv: metric names, episode success, task bodies, a task written
from the docs (docs/swarm.md, "Writing a new task"), and the options renamed to one name."""

from __future__ import annotations

import attrs
import pytest
import torch

import swarm

TASKS = [
    ("rendezvous", dict(world_size=12.0)),
    ("dispersion", dict(world_size=12.0)),
    ("pursuit", dict(world_size=20.0, catch_radius=3.0)),
    ("pursuit", dict(world_size=10.0, num_evaders=3, catch_radius=2.0)),
    ("box_clustering", dict(num_boxes=5, num_clusters=2)),
]


@pytest.mark.parametrize("name,options", TASKS)
def test_metric_names_are_the_info_metrics(name, options):
    env = swarm.make(name, num_envs=2, num_agents=4, max_steps=3, **options)
    env.reset(seed=0)
    *_, info = env.step(torch.zeros(2, 4, 2))
    assert set(info) == set(env.metric_names) | {"episode_return", "episode_length"}
    assert len(set(env.metric_names)) == len(env.metric_names)


def test_rendezvous_success_is_solved_at_two_percent_of_w():
    env = swarm.make("rendezvous", num_envs=3, num_agents=2, world_size=10.0, torus=False)
    env.reset(seed=0)
    gaps = torch.tensor([0.1, 0.2, 0.3])  # world units: 0.01 W, 0.02 W, 0.03 W apart
    positions = torch.zeros(3, 2, 2) + 5.0
    positions[:, 1, 0] += gaps
    env.set_state(positions=positions)
    *_, info = env.step(torch.zeros(3, 2, 2))
    assert env.success_name == "solved" and swarm.RendezvousEnv.solved_distance == 0.02
    assert env.episode_success(info).tolist() == [True, True, False]


def test_pursuit_success_is_a_catch_in_the_episode():
    env = swarm.make("pursuit", num_envs=2, num_agents=1, num_evaders=2, evader_speed_ratio=0.0, catch_radius=1.0)
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[10.0, 10.0]], [[50.0, 50.0]]]),
        evader_positions=torch.tensor([[[10.5, 10.0], [80.0, 80.0]], [[20.0, 20.0], [80.0, 80.0]]]),
    )
    *_, info = env.step(torch.zeros(2, 1, 2))
    assert env.success_name == "capture" and env.episode_success(info).tolist() == [True, False]
    *_, info = env.step(torch.zeros(2, 1, 2))  # the caught evader respawned: still a success this episode
    assert env.episode_success(info).tolist()[0]


def test_dispersion_defines_no_success():
    env = swarm.make("dispersion", num_envs=2, num_agents=3)
    env.reset(seed=0)
    *_, info = env.step(torch.zeros(2, 3, 2))
    assert env.episode_success(info) is None and env.success_name is None


def test_task_positions_and_their_final_values():
    env = swarm.make("pursuit", num_envs=2, num_agents=3, max_steps=2, evader_policy="linear")
    assert set(env.task_positions()) == {"evader"} and env.task_positions()["evader"].shape == (2, 1, 2)
    env.reset(seed=0)
    env.step(torch.zeros(2, 3, 2))
    before = env.task_positions()["evader"].clone()
    *_, info = env.step(torch.zeros(2, 3, 2))
    assert not torch.equal(info["final_evader_positions"], before)  # the evaders moved in the last step
    assert swarm.make("rendezvous").task_positions() == {} and swarm.make("rendezvous").catch_radius is None


@pytest.mark.parametrize("old,new", [("velocity_weight", "velocity_coef"), ("catch_distance", "catch_radius")])
def test_old_option_names_say_the_option(old, new):
    with pytest.raises(swarm.ConfigError, match=f"^{old}: .*'{new}'$"):
        swarm.make("pursuit", **{old: 0.5})


def test_resolved_coefficients_use_the_option_names():
    assert swarm.make("pursuit", num_evaders=3).velocity_coef == 0.01
    assert swarm.make("pursuit", velocity_coef=0.5).velocity_coef == 0.5
    assert swarm.make("rendezvous").velocity_coef == 0.1
    assert swarm.make("pursuit", world_size=50.0).catch_radius == 0.5


# ----------------------------------------------------------------------------- the task of docs/swarm.md


@attrs.frozen(kw_only=True)
class CentreConfig(swarm.SwarmConfig):
    pass


class CentreEnv(swarm.SwarmEnv):
    name = "centre"
    config_class = CentreConfig
    metric_names = ("centre_distance",)
    success_name = "centred"

    def task_outcome(self, actions):
        offset = swarm.minimum_image(self.positions - self.world_size / 2, self.world_size, self.torus)
        d = swarm.vector_norm(offset).mean(-1) / self.world_size  # [B], units of W
        reward = -(self.velocity_coef * swarm.velocity_penalty(actions) + self.config.distance_coef * d)
        return reward, torch.zeros_like(d, dtype=torch.bool), {"centre_distance": d}

    def episode_success(self, info):
        return info["centre_distance"] <= 0.05


def test_a_task_written_from_the_docs_runs_renders_and_evaluates(tmp_path):
    from ppo import run_episodes

    env = CentreEnv(num_envs=4, num_agents=5, max_steps=20)
    toward_centre = lambda obs, env: (env.world_size / 2 - env.positions).clamp(-1, 1)  # noqa: E731
    result = run_episodes(toward_centre, env, start="random", seed=0)
    assert result["centred_rate"] == 1.0 and 1 <= result["mean_centred_time"] <= 20
    assert run_episodes(swarm.random_policy(0), env, seed=0)["centred_rate"] < 1.0
    state = env.get_state()
    assert env.observe().nodes.shape == (20, 1)
    env.load_state(state)
    assert swarm.render_episode(env, tmp_path / "centre.png", toward_centre).is_file()
