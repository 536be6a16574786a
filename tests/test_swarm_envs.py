"""swarm envs: make/config errors, actions, dynamics, autoreset, seeding, permutation, pursuit catches."""

from __future__ import annotations

import inspect

import pytest
import torch

import swarm
from graphblocks import EdgeType, GraphsTuple, HeteroGraphsTuple

AA = EdgeType("agent", "agent")
EA = EdgeType("evader", "agent")


# ----------------------------------------------------------------------------- make and configs


def test_thesis_proof_of_concept_defaults():
    env = swarm.make("rendezvous", num_envs=64, num_agents=10, world_size=12.0, max_steps=24)
    assert (env.num_envs, env.num_agents, env.action_size, env.max_steps, env.world_size) == (64, 10, 2, 24, 12.0)
    assert env.torus and env.config.culling is None and not env.is_hetero and env.agent_type is None
    obs = env.reset(seed=0, start="circle")
    assert isinstance(obs, GraphsTuple) and obs.num_graphs == 64
    assert obs.nodes.shape == (640, 1) and obs.edges.shape == (64 * 90, 3)
    obs.validate()
    # heading straight for the centre at full speed, the circle start meets within 24 steps
    for _ in range(24):
        to_centre = 6.0 - env.positions
        a = to_centre / env.max_speed
        a = a / a.norm(dim=-1, keepdim=True).clamp(min=1.0)
        obs, reward, terminated, truncated, info = env.step(a)
    assert bool(truncated.all()) and not bool(terminated.any())
    assert float(info["final_obs"].edges[:, 2].max()) < 1e-3  # all distances ~ 0 at the end


def test_make_defaults_per_task():
    p = swarm.make("pursuit", num_envs=2, num_agents=4)
    assert p.is_hetero and p.agent_type == "agent"
    assert (p.world_size, p.max_steps, p.max_speed, p.evader_speed, p.catch_radius) == (100.0, 1024, 1.0, 2.0, 1.0)
    m = swarm.make("pursuit", num_envs=2, num_agents=4, num_evaders=3)
    assert m.catch_radius == 2.0 and m.multi
    r = swarm.make("rendezvous")
    assert r.max_speed == pytest.approx(12.0 / 50)
    assert swarm.config_options("dispersion")["dispersion_fn"] == "min"


def test_unknown_env_lists_valid_names():
    with pytest.raises(swarm.ConfigError, match="dispersion, pursuit, rendezvous"):
        swarm.make("rendevous")


def test_unknown_option_lists_valid_ones():
    with pytest.raises(swarm.ConfigError) as e:
        swarm.make("rendezvous", num_envs=2, num_agents=3, wrld_size=3.0)
    msg = str(e.value)
    assert "wrld_size" in msg and "world_size" in msg and "max_steps" in msg and "culling" in msg
    assert isinstance(e.value, ValueError)


@pytest.mark.parametrize(
    "name,options,field",
    [
        ("rendezvous", dict(world_size=-1.0), "world_size"),
        ("rendezvous", dict(culling="grid"), "culling"),
        ("rendezvous", dict(culling="radius"), "radius"),
        ("rendezvous", dict(culling="knn", k=0), "k"),
        ("rendezvous", dict(radius=2.0), "radius"),
        ("rendezvous", dict(num_agents=1), "num_agents"),
        ("rendezvous", dict(max_steps=0), "max_steps"),
        ("rendezvous", dict(torus="yes"), "torus"),
        ("rendezvous", dict(max_speed=float("nan")), "max_speed"),
        ("dispersion", dict(dispersion_fn="median"), "dispersion_fn"),
        ("pursuit", dict(evader_policy="smart"), "evader_policy"),
        ("pursuit", dict(num_evaders=0), "num_evaders"),
        ("pursuit", dict(distance_penalty="max"), "distance_penalty"),
        ("pursuit", dict(dtype="float16"), "dtype"),
    ],
)
def test_invalid_options_name_the_field(name, options, field):
    with pytest.raises(swarm.ConfigError, match=field):
        swarm.make(name, **options)


def test_config_class_direct():
    cfg = swarm.DispersionConfig(num_envs=2, num_agents=3, dispersion_fn="square")
    assert cfg.dispersion_fn == "x^2"
    env = swarm.DispersionEnv(cfg)
    assert env.num_envs == 2
    with pytest.raises(swarm.ConfigError):
        swarm.RendezvousEnv(cfg)


def test_bad_start_and_step_before_reset():
    env = swarm.make("rendezvous", num_envs=2, num_agents=3)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(torch.zeros(2, 3, 2))
    with pytest.raises(swarm.ConfigError, match="start"):
        env.reset(start="line")


# ----------------------------------------------------------------------------- actions and dynamics


@pytest.mark.parametrize(
    "actions,problem",
    [
        (torch.zeros(2, 3), "shape"),
        (torch.zeros(3, 2, 2), "shape"),
        (torch.zeros(2, 3, 2, dtype=torch.int64), "dtype"),
        (torch.tensor(float("nan")).expand(2, 3, 2), "finite"),
        (
            torch.zeros(2, 3, 2).index_put_(
                (torch.tensor(1), torch.tensor(2), torch.tensor(0)), torch.tensor(float("inf"))
            ),
            r"finite.*\[1, 2, 0\]",
        ),
        ("left", "tensor"),
    ],
)
def test_bad_actions_raise_clear_errors(actions, problem):
    env = swarm.make("rendezvous", num_envs=2, num_agents=3)
    env.reset(seed=0)
    with pytest.raises(swarm.ActionError, match=problem) as e:
        env.step(actions)
    assert isinstance(e.value, ValueError) and "actions" in str(e.value)


@pytest.mark.parametrize("task", ["rendezvous", "pursuit"])
@pytest.mark.parametrize(
    "actions,problem",
    [
        (torch.zeros(2, 3, 2, requires_grad=True), "require grad"),
        (torch.zeros(2, 3, 2, device="meta"), "device"),
        (torch.zeros(2, 3, 2, dtype=torch.int32), "dtype"),
        (torch.full((2, 3, 2), float("nan")), "finite"),
    ],
)
def test_a_failed_step_leaves_the_env_as_it_was(task, actions, problem):
    env = swarm.make(task, num_envs=2, num_agents=3)
    env.reset(seed=0)
    env.step(torch.full((2, 3, 2), 0.5))
    before = env.get_state()
    with pytest.raises(swarm.ActionError, match=problem):
        env.step(actions)
    after = env.get_state()
    assert before.keys() == after.keys()
    for key, value in before.items():
        assert torch.equal(value, after[key]) if isinstance(value, torch.Tensor) else value == after[key], key
    twin = swarm.make(task, num_envs=2, num_agents=3)
    twin.load_state(before)
    good = torch.full((2, 3, 2), -0.25)
    assert torch.equal(env.step(good)[1], twin.step(good)[1])  # stepping still works, identically
    env.reset(seed=1)


def test_direct_dynamics_clip_and_wrap():
    env = swarm.make("rendezvous", num_envs=1, num_agents=2, world_size=10.0, max_speed=1.0, dtype="float64")
    env.reset(seed=0)
    env.set_state(positions=torch.tensor([[[9.5, 5.0], [5.0, 0.2]]]))
    env.step(torch.tensor([[[5.0, 0.0], [0.0, -0.5]]], dtype=torch.float64))  # clipped to 1 -> wraps
    assert torch.allclose(env.positions, torch.tensor([[[0.5, 5.0], [5.0, 9.7]]], dtype=torch.float64))
    assert torch.allclose(env.velocities, torch.tensor([[[1.0, 0.0], [0.0, -0.5]]], dtype=torch.float64))
    bordered = swarm.make("rendezvous", num_envs=1, num_agents=2, world_size=10.0, max_speed=1.0, torus=False)
    bordered.reset(seed=0)
    bordered.set_state(positions=torch.tensor([[[9.5, 5.0], [5.0, 0.2]]]))
    bordered.step(torch.tensor([[[1.0, 0.0], [0.0, -1.0]]]))
    assert torch.allclose(bordered.positions, torch.tensor([[[10.0, 5.0], [5.0, 0.0]]]))


def test_positions_stay_in_torus_under_random_actions():
    env = swarm.make("dispersion", num_envs=8, num_agents=6, max_speed=5.0)
    env.reset(seed=1)
    for _ in range(30):
        env.step(torch.randn(8, 6, 2) * 3)
        assert bool((env.positions >= 0).all()) and bool((env.positions < env.world_size).all())


def test_node_feature_options():
    env = swarm.make("rendezvous", num_envs=2, num_agents=3, obs_positions=True, obs_velocity=True)
    obs = env.reset(seed=0)
    assert obs.nodes.shape == (6, 5) and env.node_feature_size == 5
    assert torch.allclose(obs.nodes[:, 1:3], env.positions.reshape(6, 2) / env.world_size)
    a = torch.full((2, 3, 2), 0.5)
    obs, *_ = env.step(a)
    assert torch.allclose(obs.nodes[:, 3:5], a.reshape(6, 2))
    assert torch.equal(obs.nodes[:, 0], torch.ones(6))


# ----------------------------------------------------------------------------- autoreset and seeding


def test_autoreset_same_step_rule():
    B, N = 4, 3
    env = swarm.make("rendezvous", num_envs=B, num_agents=N, max_steps=3)
    obs = env.reset(seed=0, start="circle")
    circle = env.positions.clone()
    env.set_state(elapsed=torch.tensor([0, 0, 2, 2]))  # worlds 2, 3 end at the next step
    a = torch.full((B, N, 2), 0.5)
    expected_final = swarm.wrap(circle + env.max_speed * a, env.world_size, True)
    obs, reward, terminated, truncated, info = env.step(a)
    assert truncated.tolist() == [False, False, True, True] and not bool(terminated.any())
    assert info["final_mask"].tolist() == [False, False, True, True]
    assert info["episode_length"].tolist() == [1, 1, 3, 3]
    final = info["final_obs"]
    assert isinstance(final, GraphsTuple) and final.num_graphs == B
    # final_obs is the observation before the reset: recompute it from the pre-reset positions
    ref = swarm.make("rendezvous", num_envs=B, num_agents=N, max_steps=3)
    ref.reset(seed=0)
    ref.set_state(positions=expected_final, velocities=a)
    assert torch.allclose(final.edges, ref.observe().edges)
    # the returned obs already belongs to the new episode in worlds 2 and 3
    assert torch.allclose(env.positions[2:], circle[2:])
    assert torch.allclose(env.positions[:2], expected_final[:2])
    assert env.elapsed.tolist() == [1, 1, 0, 0]
    assert torch.allclose(obs.edges, env.observe().edges)
    # reward describes the transition that happened (the old episode)
    assert torch.allclose(reward, reward[0].expand(B))
    # no world ended: no final_obs
    _, _, _, _, info = env.step(a)
    assert "final_obs" not in info and "final_mask" not in info


def test_episode_return_accumulates_and_resets():
    env = swarm.make("rendezvous", num_envs=2, num_agents=3, max_steps=2)
    env.reset(seed=0)
    total = torch.zeros(2)
    for _ in range(2):
        _, reward, _, truncated, info = env.step(torch.zeros(2, 3, 2))
        total += reward
    assert torch.allclose(info["episode_return"], total) and bool(truncated.all())
    _, reward, _, _, info = env.step(torch.zeros(2, 3, 2))
    assert torch.allclose(info["episode_return"], reward)


@pytest.mark.parametrize(
    "name,options",
    [
        ("rendezvous", dict(max_steps=5)),
        ("pursuit", dict(max_steps=7, evader_policy="voronoi", voronoi_grid=8)),
        ("pursuit", dict(num_evaders=3, evader_policy="linear", catch_radius=20.0)),
    ],
)
def test_seeding_reproduces_trajectories(name, options):
    def run(seed):
        env = swarm.make(name, num_envs=3, num_agents=4, **options)
        env.reset(seed=seed)
        g = torch.Generator().manual_seed(123)
        out = []
        for _ in range(12):
            obs, reward, *_ = env.step(torch.rand(3, 4, 2, generator=g) * 2 - 1)
            out.append(env.positions.clone())
            out.append(reward)
            if env.is_hetero:
                out.append(env.evader_positions.clone())
        return out

    a, b, c = run(7), run(7), run(8)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not all(torch.equal(x, y) for x, y in zip(a, c))


def test_reset_seed_reseeds_same_env():
    env = swarm.make("dispersion", num_envs=2, num_agents=5)
    env.reset(seed=11)
    p1 = env.positions.clone()
    env.reset()
    assert not torch.equal(env.positions, p1)
    env.reset(seed=11)
    assert torch.equal(env.positions, p1)


# ----------------------------------------------------------------------------- permutation equivariance


def edge_table(obs, et=None):
    """{(sender, receiver): features} for a homogeneous graph or one edge type."""
    if et is None:
        s, r, f = obs.senders, obs.receivers, obs.edges
    else:
        s, r, f = obs.senders[et], obs.receivers[et], obs.edges[et]
    return {(int(a), int(b)): f[e] for e, (a, b) in enumerate(zip(s, r))}


@pytest.mark.parametrize(
    "name,options",
    [
        ("rendezvous", dict()),
        ("rendezvous", dict(culling="radius", radius=4.0, obs_positions=True)),
        ("dispersion", dict(culling="knn", k=3, dispersion_fn="min")),
        ("pursuit", dict(culling="radius", radius=40.0, obs_velocity=True)),
        ("pursuit", dict(culling="knn", k=2, num_evaders=2, evader_policy="linear")),
    ],
)
def test_permuting_agents_permutes_graph_and_keeps_rewards(name, options):
    B, N = 2, 7
    env = swarm.make(name, num_envs=B, num_agents=N, dtype="float64", **options)
    env.reset(seed=3)
    for _ in range(2):
        env.step(torch.rand(B, N, 2, dtype=torch.float64) * 2 - 1)
    state = dict(positions=env.positions.clone(), velocities=env.velocities.clone())
    if env.is_hetero:
        state.update(evader_positions=env.evader_positions.clone(), evader_headings=env.evader_headings.clone())
    perm = torch.randperm(N, generator=torch.Generator().manual_seed(0))
    actions = torch.rand(B, N, 2, dtype=torch.float64) * 2 - 1

    env.set_state(**state)
    obs1 = env.observe()
    _, r1, t1, _, _ = env.step(actions)

    permuted = dict(state, positions=state["positions"][:, perm], velocities=state["velocities"][:, perm])
    env.set_state(**permuted)
    obs2 = env.observe()
    _, r2, t2, _, _ = env.step(actions[:, perm])

    assert torch.allclose(r1, r2, atol=1e-12) and torch.equal(t1, t2)
    # new row b*N + i holds old agent perm[i]
    old_row = (torch.arange(B)[:, None] * N + perm[None, :]).reshape(-1)
    nodes1 = obs1.nodes["agent"] if env.is_hetero else obs1.nodes
    nodes2 = obs2.nodes["agent"] if env.is_hetero else obs2.nodes
    assert torch.allclose(nodes2, nodes1[old_row])
    tables = [(None, True)] if not env.is_hetero else [(AA, True), (EA, False)]
    for et, both_sides_agents in tables:
        e1, e2 = edge_table(obs1, et), edge_table(obs2, et)
        assert len(e1) == len(e2)
        for (s, r), f in e2.items():
            key = (int(old_row[s]) if both_sides_agents else s, int(old_row[r]))
            assert key in e1 and torch.allclose(e1[key], f)


# ----------------------------------------------------------------------------- pursuit


def test_pursuit_observation_layout():
    env = swarm.make("pursuit", num_envs=3, num_agents=4, num_evaders=2, obs_positions=True)
    obs = env.reset(seed=0)
    assert isinstance(obs, HeteroGraphsTuple)
    assert set(obs.node_types) == {"agent", "evader"} and set(obs.edge_types) == {AA, EA}
    assert obs.nodes["agent"].shape == (12, 3) and obs.nodes["evader"].shape == (6, 3)
    assert obs.edges[EA].shape == (3 * 4 * 2, 3)
    assert env.node_feature_sizes == {"agent": 3, "evader": 3} and env.edge_feature_sizes[EA] == 3
    obs.validate()
    # evader -> agent features: (p_evader - p_agent) / W and the distance
    s, r, f = obs.senders[EA], obs.receivers[EA], obs.edges[EA]
    ev = env.evader_positions.reshape(-1, 2)[s]
    ag = env.positions.reshape(-1, 2)[r]
    rel = swarm.minimum_image(ev - ag, 100.0, True) / 100.0
    assert torch.allclose(f[:, :2], rel, atol=1e-6)
    assert torch.allclose(f[:, 2], rel.norm(dim=-1), atol=1e-6)


def test_single_catch_terminates_and_resets():
    env = swarm.make("pursuit", num_envs=3, num_agents=2, evader_speed_ratio=0.0, max_steps=50)
    env.reset(seed=0)
    agents = torch.tensor([[[20.0, 20.0], [80.0, 80.0]]]).repeat(3, 1, 1)
    agents[1, 0] = torch.tensor([50.6, 50.0])  # world 1: 0.6 from the evader after the step... (static evader)
    agents[2, 0] = torch.tensor([52.0, 50.0])  # world 2: 2.0 away, not caught
    env.set_state(positions=agents, evader_positions=torch.full((3, 1, 2), 50.0), elapsed=torch.tensor([0, 0, 49]))
    obs, reward, terminated, truncated, info = env.step(torch.zeros(3, 2, 2))
    assert terminated.tolist() == [False, True, False]
    assert truncated.tolist() == [False, False, True]
    assert info["caught"].tolist() == [0, 1, 0]
    assert info["final_mask"].tolist() == [False, True, True]
    assert info["min_evader_distance"][1].item() == pytest.approx(0.006, abs=1e-6)
    assert env.elapsed.tolist() == [1, 0, 0]


def test_catch_on_last_step_is_terminated_not_truncated():
    env = swarm.make("pursuit", num_envs=1, num_agents=1, evader_speed_ratio=0.0, max_steps=5)
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[50.5, 50.0]]]),
        evader_positions=torch.tensor([[[50.0, 50.0]]]),
        elapsed=torch.tensor([4]),
    )
    _, _, terminated, truncated, _ = env.step(torch.zeros(1, 1, 2))
    assert terminated.item() and not truncated.item()


def test_multi_catches_count_and_respawn():
    env = swarm.make("pursuit", num_envs=2, num_agents=2, num_evaders=3, evader_speed_ratio=0.0, max_steps=10)
    env.reset(seed=0)
    ev = torch.tensor([[10.0, 10.0], [30.0, 30.0], [70.0, 70.0]]).repeat(2, 1, 1)
    agents = torch.tensor([[[10.5, 10.0], [31.0, 30.0]], [[90.0, 90.0], [70.0, 71.5]]])
    env.set_state(positions=agents, evader_positions=ev)
    _, reward, terminated, truncated, info = env.step(torch.zeros(2, 2, 2))
    assert info["caught"].tolist() == [2, 1]
    assert torch.allclose(reward, torch.tensor([2.0, 1.0]))
    assert not bool(terminated.any()) and not bool(truncated.any())
    moved = (env.evader_positions != ev).any(-1)
    assert moved.tolist() == [[True, True, False], [False, False, True]]  # caught evaders respawned
    assert info["episode_catches"].tolist() == [2, 1]


def test_multi_without_respawn_removes_caught_and_terminates_when_all_caught():
    env = swarm.make("pursuit", num_envs=1, num_agents=2, num_evaders=2, evader_speed_ratio=0.0, respawn=False)
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[10.5, 10.0], [60.0, 60.0]]]),
        evader_positions=torch.tensor([[[10.0, 10.0], [30.0, 30.0]]]),
    )
    obs, reward, terminated, _, info = env.step(torch.zeros(1, 2, 2))
    assert info["caught"].item() == 1 and not terminated.item()
    assert env.evader_active.tolist() == [[False, True]]
    assert set(obs.senders[EA].tolist()) == {1}  # the caught evader has no edges
    _, reward, _, _, info = env.step(torch.zeros(1, 2, 2))
    assert info["caught"].item() == 0  # a removed evader cannot be caught again
    env.set_state(positions=torch.tensor([[[10.5, 10.0], [30.0, 30.5]]]))
    _, reward, terminated, _, info = env.step(torch.zeros(1, 2, 2))
    assert info["caught"].item() == 1 and terminated.item() and reward.item() == 1.0
    assert env.evader_active.all()  # reset brought them back


def test_linear_evader_wraps_on_torus_and_bounces_in_box():
    h = torch.tensor([[[1.0, 0.0], [0.0, -1.0]]])
    p = torch.tensor([[[99.0, 50.0], [50.0, 1.0]]])
    new, head = swarm.linear_step(p, h, 2.0, 100.0, torus=True)
    assert torch.allclose(new, torch.tensor([[[1.0, 50.0], [50.0, 99.0]]])) and torch.equal(head, h)
    new, head = swarm.linear_step(p, h, 2.0, 100.0, torus=False)
    assert torch.allclose(new, torch.tensor([[[99.0, 50.0], [50.0, 1.0]]]))
    assert torch.equal(head, -h)


def test_linear_evader_in_env_moves_at_evader_speed():
    env = swarm.make("pursuit", num_envs=4, num_agents=3, evader_policy="linear")
    env.reset(seed=0)
    before = env.evader_positions.clone()
    env.step(torch.zeros(4, 3, 2))
    step = swarm.minimum_image(env.evader_positions - before, 100.0, True).norm(dim=-1)
    assert torch.allclose(step, torch.full_like(step, 2.0), atol=1e-4)
    assert torch.allclose(env.evader_velocities.norm(dim=-1), torch.full((4, 1), 2.0), atol=1e-4)


def test_voronoi_evader_flees_into_its_cell():
    # one agent left of the evader: on a torus the evader's cell is the strip 45 < x < 95, centroid x = 70
    env = swarm.make("pursuit", num_envs=2, num_agents=1, evader_policy="voronoi", voronoi_grid=50, dtype="float64")
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[40.0, 50.0]], [[50.0, 60.0]]]),
        evader_positions=torch.tensor([[[50.0, 50.0]], [[50.0, 50.0]]]),
    )
    d = swarm.voronoi_directions(env.evader_positions, env.positions, 100.0, True, grid=50)
    assert d[0, 0, 0].item() == pytest.approx(20.0, abs=0.5) and abs(d[0, 0, 1].item()) < 0.5
    assert d[1, 0, 1].item() == pytest.approx(-20.0, abs=0.5) and abs(d[1, 0, 0].item()) < 0.5
    env.step(torch.zeros(2, 1, 2, dtype=torch.float64))
    assert torch.allclose(
        env.evader_positions, torch.tensor([[[52.0, 50.0]], [[50.0, 48.0]]], dtype=torch.float64), atol=0.05
    )


def test_voronoi_evader_bordered_cell_is_bounded_by_walls():
    # agent right of the evader near the left wall: the cell is 0 < x < 15, centroid x = 7.5 (left)
    d = swarm.voronoi_directions(torch.tensor([[[10.0, 50.0]]]), torch.tensor([[[20.0, 50.0]]]), 100.0, False, grid=100)
    assert d[0, 0, 0].item() == pytest.approx(-2.5, abs=0.3) and abs(d[0, 0, 1].item()) < 0.3


def test_voronoi_empty_cell_flees_from_nearest_agent():
    # surrounded closely: no grid point lies in the tiny cell, so flee from the nearest agent (below it)
    agents = torch.tensor([[[50.5, 50.0], [49.5, 50.0], [50.0, 50.5], [50.0, 49.6]]])
    d = swarm.voronoi_directions(torch.tensor([[[50.0, 50.0]]]), agents, 100.0, True, grid=8)
    assert d[0, 0, 1].item() > 0 and abs(d[0, 0, 0].item()) < 1e-4


def test_pursuit_runs_long_with_autoreset():
    env = swarm.make("pursuit", num_envs=16, num_agents=5, max_steps=20, culling="knn", k=2)
    env.reset(seed=0)
    ended = 0
    for _ in range(45):
        obs, reward, terminated, truncated, info = env.step(torch.rand(16, 5, 2) * 2 - 1)
        assert reward.shape == (16,) and terminated.dtype == torch.bool and truncated.dtype == torch.bool
        assert info["min_evader_distance"].shape == (16,) and info["caught"].dtype == torch.int64
        ended += int((terminated | truncated).sum())
    assert ended >= 32
    obs.validate()


# ----------------------------------------------------------------------------- public API


def test_public_api_is_documented():
    for name in swarm.__all__:
        obj = getattr(swarm, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert obj.__doc__ and len(obj.__doc__.strip()) > 20, name


def test_large_radius_env_uses_cell_list_and_is_symmetric():
    env = swarm.make("rendezvous", num_envs=2, num_agents=1000, world_size=100.0, culling="radius", radius=3.0)
    obs = env.reset(seed=0)
    pairs = set(zip(obs.senders.tolist(), obs.receivers.tolist()))
    assert pairs == {(r, s) for s, r in pairs}
    assert bool((obs.edges[:, 2] * 100.0 < 3.0).all()) and bool((obs.edges[:, 2] > 0).all())
    obs.validate()


def test_rendezvous_success_distance_terminates():
    env = swarm.make("rendezvous", num_envs=2, num_agents=3, success_distance=0.05, torus=False)
    env.reset(seed=0)
    env.set_state(positions=torch.tensor([[[5.0, 5.0], [5.1, 5.0], [5.0, 5.2]], [[1.0, 1.0], [5.0, 5.0], [9.0, 9.0]]]))
    _, _, terminated, truncated, info = env.step(torch.zeros(2, 3, 2))
    assert terminated.tolist() == [True, False] and info["final_mask"].tolist() == [True, False]


def test_evader_velocity_feature_and_single_agent_pursuit():
    env = swarm.make(
        "pursuit", num_envs=2, num_agents=1, evader_policy="linear", obs_velocity=True, culling="radius", radius=30.0
    )
    env.reset(seed=0)
    obs, *_ = env.step(torch.zeros(2, 1, 2))
    assert obs.nodes["evader"].shape == (2, 3)
    assert torch.allclose(obs.nodes["evader"][:, 1:].norm(dim=-1), torch.full((2,), 2.0), atol=1e-4)
    assert obs.senders[AA].numel() == 0
    obs.validate()
