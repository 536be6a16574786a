"""Full env state round trip: ``get_state`` / ``load_state`` (``set_state(state)``) reproduce every later step."""

from __future__ import annotations

import pytest
import torch

import swarm
from swarm import ConfigError

CASES = {
    "rendezvous": dict(name="rendezvous", num_agents=4, max_steps=7),
    "dispersion-bordered": dict(name="dispersion", num_agents=4, max_steps=5, torus=False),
    "pursuit-voronoi": dict(name="pursuit", num_agents=5, max_steps=9, world_size=20.0, catch_radius=3.0),
    "pursuit-linear-bordered": dict(
        name="pursuit", num_agents=3, max_steps=6, evader_policy="linear", torus=False, catch_radius=4.0
    ),
    "multi-pursuit-respawn": dict(
        name="pursuit", num_agents=4, num_evaders=3, max_steps=8, world_size=10.0, catch_radius=2.5
    ),
    "multi-pursuit-ridge": dict(
        name="pursuit",
        num_agents=6,
        num_evaders=3,
        max_steps=8,
        world_size=10.0,
        catch_radius=1.5,
        evader_policy="ridge",
        evader_obs_radius=10.0 * 2**0.5,
        velocity_coef=0.0,
    ),
    "pursuit-evader-edge-radius": dict(
        name="pursuit",
        num_agents=5,
        max_steps=9,
        world_size=20.0,
        catch_radius=2.0,
        culling="radius",
        radius=6.0,
        evader_edge_radius=4.0,
    ),
    "multi-pursuit-no-respawn": dict(
        name="pursuit", num_agents=4, num_evaders=3, max_steps=30, world_size=10.0, catch_radius=2.0, respawn=False
    ),
}


def _flat(obs) -> list[torch.Tensor]:
    if hasattr(obs, "edge_types"):  # HeteroGraphsTuple
        out = [obs.nodes[t] for t in sorted(obs.nodes)]
        for et in sorted(obs.edges, key=str):
            out += [obs.edges[et], obs.senders[et], obs.receivers[et], obs.n_edge[et]]
        return out
    return [obs.nodes, obs.edges, obs.senders, obs.receivers, obs.n_edge]


def _run(env, actions) -> list[torch.Tensor]:
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out += _flat(obs) + [r, term, trunc, info["episode_return"], info["episode_length"]]
        out += [info[k] for k in ("caught", "episode_catches") if k in info]
        out += [env.positions, env.velocities]
        if env.is_hetero:
            out += [env.evader_positions, env.evader_headings, env.evader_velocities, env.evader_active]
    return out


@pytest.mark.parametrize("start", ["random", "circle"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_get_state_load_state_round_trip(case: str, start: str) -> None:
    options = dict(CASES[case])
    env = swarm.make(options.pop("name"), num_envs=6, **options)
    B, N = env.num_envs, env.num_agents
    g = torch.Generator().manual_seed(1)
    env.reset(seed=5, start=start)
    for _ in range(11):  # past some episode ends: autoresets draw from the env's generator
        env.step(torch.rand(B, N, 2, generator=g) * 2 - 1)
    state = env.get_state()
    actions = [torch.rand(B, N, 2, generator=g) * 2 - 1 for _ in range(13)]
    first = _run(env, actions)
    env.set_state(state)  # the same as env.load_state(state)
    second = _run(env, actions)
    assert len(first) == len(second)
    for x, y in zip(first, second):
        assert torch.equal(x, y)
    # the state dict itself was not modified by the steps (clones)
    again = swarm.make(env.name, num_envs=6, **options)
    again.load_state(state)
    third = _run(again, actions)
    for x, y in zip(first, third):
        assert torch.equal(x, y)


def test_state_saves_and_loads_through_torch_save(tmp_path) -> None:
    env = swarm.make("pursuit", num_envs=3, num_agents=4, num_evaders=2, max_steps=5, world_size=10.0)
    env.reset(seed=0)
    env.step(torch.ones(3, 4, 2))
    torch.save(env.get_state(), tmp_path / "s.pt")
    state = torch.load(tmp_path / "s.pt", weights_only=False)
    assert set(state) >= {
        "positions",
        "velocities",
        "elapsed",
        "episode_return",
        "generator",
        "start",
        "evader_positions",
        "evader_headings",
        "evader_velocities",
        "evader_active",
        "episode_catches",
    }
    other = swarm.make("pursuit", num_envs=3, num_agents=4, num_evaders=2, max_steps=5, world_size=10.0)
    other.load_state(state)
    a = torch.rand(3, 4, 2) * 2 - 1
    assert torch.equal(env.step(a)[1], other.step(a)[1])
    assert torch.equal(env.evader_positions, other.evader_positions)


def test_load_state_rejects_mismatched_states() -> None:
    env = swarm.make("rendezvous", num_envs=2, num_agents=3)
    env.reset(seed=0)
    state = env.get_state()
    with pytest.raises(ConfigError, match="num_envs"):
        swarm.make("rendezvous", num_envs=3, num_agents=3).load_state(state)
    with pytest.raises(ConfigError, match="task"):
        swarm.make("dispersion", num_envs=2, num_agents=3).load_state(state)
    with pytest.raises(ConfigError, match="missing"):
        env.load_state({k: v for k, v in state.items() if k != "episode_return"})
    with pytest.raises(ConfigError, match="not both"):
        env.set_state(state, positions=env.positions)
    with pytest.raises(ConfigError, match="get_state"):
        env.set_state(env.positions)  # a tensor is not a state dict
