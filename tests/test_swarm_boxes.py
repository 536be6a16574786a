"""Box clustering (swarm/boxes.py): push model, reward, observation graphs, state, adapters, baseline."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

import swarm
from swarm.boxes import BOX, BOX_TO_AGENT

W = 12.0  # default world; max speed W / 50 = 0.24, box radius 0.04 W = 0.48


def one_agent_env(**options):
    """1 world, 1 agent, 2 boxes of one cluster (the second far away, never touched)."""
    return swarm.make("box_clustering", num_envs=1, num_agents=1, num_boxes=2, num_clusters=1, seed=0, **options)


def push_once(env, agent, box, action):
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[agent]]),
        box_positions=torch.tensor([[box, [2.0, 2.0]]]),
    )
    env.step(torch.tensor([[action]]))
    return env.box_positions[0, 0].tolist(), env.box_positions[0, 1].tolist()


def test_agent_moving_into_a_box_pushes_it_along_the_contact_direction():
    env = one_agent_env()
    moved, far = push_once(env, [5.0, 5.0], [5.3, 5.0], [1.0, 0.0])
    assert moved == pytest.approx([5.54, 5.0], abs=1e-5)  # head on: the full step of 0.24
    assert far == pytest.approx([2.0, 2.0])
    assert env.box_velocities[0, 0].tolist() == pytest.approx([1.0, 0.0], abs=1e-5)
    # at an angle: the component of the step along agent -> box
    moved, _ = push_once(env, [5.0, 5.0], [5.5, 5.2], [1.0, 0.0])
    ux, uy = 0.26 / math.hypot(0.26, 0.2), 0.2 / math.hypot(0.26, 0.2)
    assert moved == pytest.approx([5.5 + 0.24 * ux * ux, 5.2 + 0.24 * ux * uy], abs=1e-5)


@pytest.mark.parametrize(
    "agent, action",
    [
        ([5.1, 5.0], [-1.0, 0.0]),  # inside the disc, moving away
        ([5.1, 5.0], [0.0, 0.0]),  # inside, standing still
        ([4.0, 5.0], [1.0, 0.0]),  # moving toward it but not reaching the disc (4.24 is 1.06 away)
    ],
)
def test_no_push_without_contact_and_approach(agent, action):
    env = one_agent_env()
    moved, _ = push_once(env, agent, [5.3, 5.0], action)
    assert moved == pytest.approx([5.3, 5.0])
    assert env.box_velocities.abs().max().item() == 0


def test_push_wraps_on_the_torus_and_uses_the_minimum_image_step():
    env = one_agent_env()
    moved, _ = push_once(env, [11.5, 5.0], [11.9, 5.0], [1.0, 0.0])  # the box crosses x = W
    assert moved == pytest.approx([0.14, 5.0], abs=1e-5)
    # the agent crosses x = 0 (0.1 -> 11.86): its step is -0.24, not +11.76
    moved, _ = push_once(env, [0.1, 5.0], [11.8, 5.0], [-1.0, 0.0])
    assert moved == pytest.approx([11.56, 5.0], abs=1e-5)


def test_bordered_world_clips_boxes_at_the_wall():
    env = one_agent_env(torus=False)
    moved, _ = push_once(env, [11.6, 5.0], [11.9, 5.0], [1.0, 0.0])
    assert moved == pytest.approx([12.0, 5.0])
    assert env.box_velocities[0, 0, 0].item() == pytest.approx(0.1 / 0.24, abs=1e-5)  # the actual displacement


def test_pushes_add_up_and_are_clipped_to_the_max_speed():
    offsets = torch.tensor([[[[0.1, 0.0]], [[0.0, 0.1]]]])  # [B=1, N=2, M=1, 2]: box east of agent 0, north of 1
    steps = torch.tensor([[[0.24, 0.0], [0.0, 0.24]]])
    push = swarm.box_pushes(offsets, steps, box_radius=0.48, max_speed=0.24)
    assert push[0, 0].tolist() == pytest.approx([0.24 / math.sqrt(2), 0.24 / math.sqrt(2)])
    one = swarm.box_pushes(offsets, steps, box_radius=0.48, max_speed=1.0)
    assert one[0, 0].tolist() == pytest.approx([0.24, 0.24])


def brute_force_reward(env, actions):
    boxes = env.box_positions.double().tolist()
    rewards = []
    for b, world in enumerate(boxes):
        total = 0.0
        for c in range(env.num_clusters):
            members = [world[j] for j in range(env.num_boxes) if j % env.num_clusters == c]
            dists = []
            for p, q in itertools.combinations(members, 2):
                dx = [(q[x] - p[x] + W / 2) % W - W / 2 for x in range(2)]
                dists.append(math.hypot(*dx) / W)
            total += sum(dists) / len(dists)
        vp = sum(ax * ax + ay * ay for ax, ay in actions[b].tolist()) / env.num_agents
        rewards.append(-(env.velocity_coef * vp + total))
    return rewards


def test_reward_matches_a_brute_force_computation():
    env = swarm.make("box_clustering", num_envs=3, num_agents=4, num_boxes=7, num_clusters=3, velocity_coef=0.3, seed=1)
    env.reset(seed=1)
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        actions = torch.rand(3, 4, 2, generator=g) * 2.4 - 1.2  # some beyond [-1, 1]: the penalty uses clipped ones
        _, reward, terminated, _, info = env.step(actions)
        assert reward.tolist() == pytest.approx(brute_force_reward(env, actions.clamp(-1, 1)), abs=1e-5)
        assert not terminated.any()
        assert info["max_cluster_distance"].tolist() == pytest.approx(env.cluster_distances().amax(-1).tolist())
        assert info["cluster_distance"].tolist() == pytest.approx((-reward - 0.3 * info["velocity_penalty"]).tolist())


def test_approach_coef_adds_each_agents_distance_to_its_nearest_box():
    kw = dict(num_envs=3, num_agents=4, num_boxes=6, num_clusters=2, seed=2)
    plain, shaped = swarm.make("box_clustering", **kw), swarm.make("box_clustering", approach_coef=2.5, **kw)
    plain.reset(seed=2)
    shaped.reset(seed=2)
    actions = torch.rand(3, 4, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    _, r0, _, _, _ = plain.step(actions)
    _, r1, _, _, _ = shaped.step(actions)
    assert torch.equal(plain.box_positions, shaped.box_positions)
    boxes, agents = shaped.box_positions, shaped.positions
    nearest = [
        sum(
            min(math.hypot(*swarm.minimum_image(boxes[b, m] - agents[b, i], 12.0, True).tolist()) for m in range(6))
            for i in range(4)
        )
        / 4
        / 12.0
        for b in range(3)
    ]
    assert (r0 - r1).tolist() == pytest.approx([2.5 * n for n in nearest], abs=1e-5)
    assert swarm.BoxClusteringConfig().approach_coef == 0.0  # the documented reward by default


def test_progress_coef_pays_the_steps_decrease_of_the_cluster_distance():
    kw = dict(num_envs=3, num_agents=4, num_boxes=6, num_clusters=2, seed=2, max_steps=3)
    plain, shaped = swarm.make("box_clustering", **kw), swarm.make("box_clustering", progress_coef=4.0, **kw)
    plain.reset(seed=2)
    shaped.reset(seed=2)
    g = torch.Generator().manual_seed(1)
    # agents on the boxes of worlds 0-2, so the steps push boxes
    shaped.set_state(positions=shaped.box_positions[:, :4] - 0.1)
    plain.set_state(positions=plain.box_positions[:, :4] - 0.1)
    start = shaped.cluster_distances().sum(-1)
    before, total = start, torch.zeros(3)
    for _ in range(2):
        actions = torch.rand(3, 4, 2, generator=g) * 2 - 1
        _, r0, _, _, _ = plain.step(actions)
        _, r1, _, _, info = shaped.step(actions)
        assert torch.equal(plain.box_positions, shaped.box_positions)
        assert (r1 - r0).tolist() == pytest.approx((4.0 * (before - info["cluster_distance"])).tolist(), abs=1e-5)
        total = total + (r1 - r0)
        before = info["cluster_distance"]
    assert not torch.equal(start, before)  # the boxes moved
    # potential-based: the shaping terms of an episode telescope to c_p (D_0 - D_T)
    assert total.tolist() == pytest.approx((4.0 * (start - before)).tolist(), abs=1e-5)
    assert swarm.BoxClusteringConfig().progress_coef == 0.0  # the documented reward by default


def test_agent_rewards_credit_each_push_to_its_pusher():
    """agent_rewards: info["agent_reward"] [B, N]; the agent that pushed gets the step's progress (a
    difference reward), the others none; the other terms are the shared reward's per agent."""
    kw = dict(num_envs=1, num_agents=3, num_boxes=4, num_clusters=2, seed=0, progress_coef=5.0, approach_coef=0.5)
    env = swarm.make("box_clustering", agent_rewards=True, **kw)
    env.reset(seed=0)
    boxes = torch.tensor([[[2.0, 2.0], [8.0, 8.0], [5.0, 2.0], [8.0, 3.0]]])  # clusters (0, 2), (1, 3)
    agents = torch.tensor([[[1.7, 2.0], [10.0, 10.0], [11.0, 6.0]]])  # agent 0 just left of box 0
    env.set_state(positions=agents, box_positions=boxes)
    before = env.cluster_distances().sum(-1)
    actions = torch.tensor([[[1.0, 0.0], [0.0, 0.5], [0.0, 0.0]]])  # agent 0 pushes box 0 toward box 2
    _, reward, _, _, info = env.step(actions)
    per_agent = info["agent_reward"]
    assert per_agent.shape == (1, 3)
    progress = before - info["cluster_distance"]
    assert float(progress) > 0  # box 0 moved toward box 2
    near = (
        torch.stack(
            [
                torch.stack(
                    [
                        swarm.minimum_image(env.box_positions[0, m] - env.positions[0, i], 12.0, True).norm()
                        for m in range(4)
                    ]
                ).min()
                for i in range(3)
            ]
        )
        / 12.0
    )
    base = -(
        env.velocity_coef * (actions[0] ** 2).sum(-1) + env.config.distance_coef * info["cluster_distance"] + 0.5 * near
    )
    assert per_agent[0].tolist() == pytest.approx(
        (base + 5.0 * torch.tensor([float(progress), 0.0, 0.0])).tolist(), abs=1e-5
    )
    assert float(reward) == pytest.approx(float(base.mean() + 5.0 * progress), abs=1e-5)  # shared reward unchanged
    plain = swarm.make("box_clustering", **kw)
    plain.reset(seed=0)
    assert "agent_reward" not in plain.step(torch.zeros(1, 3, 2))[4]
    assert swarm.BoxClusteringConfig().agent_rewards is False


def test_near_box_start_puts_agents_into_boxes_and_zero_keeps_the_starts():
    kw = dict(num_envs=64, num_agents=5, num_boxes=6, num_clusters=2)
    plain, zero = swarm.make("box_clustering", **kw), swarm.make("box_clustering", near_box_start=0.0, **kw)
    plain.reset(seed=3)
    zero.reset(seed=3)
    assert torch.equal(plain.positions, zero.positions) and torch.equal(plain.box_positions, zero.box_positions)
    inside = lambda env: (  # noqa: E731
        swarm.minimum_image(env.box_positions[:, None] - env.positions[:, :, None], 12.0, True).norm(dim=-1)
        < env.box_radius
    ).any(-1)
    every = swarm.make("box_clustering", near_box_start=1.0, **kw)
    every.reset(seed=3)
    assert bool(inside(every).all())
    half = swarm.make("box_clustering", near_box_start=0.5, **kw)
    half.reset(seed=3)
    assert 0.3 < float(inside(half).float().mean()) < 0.7
    every.reset(seed=3, start="circle")  # the fixed start is left alone
    plain.reset(seed=3, start="circle")
    assert torch.equal(every.positions, plain.positions)


def test_push_points_lie_behind_each_box_away_from_its_mates():
    boxes = torch.tensor([[[2.0, 2.0], [8.0, 8.0], [5.0, 2.0], [8.0, 3.0]]])  # clusters (0, 2), (1, 3)
    points = swarm.boxes.push_points(boxes, torch.tensor([0, 1, 0, 1]), 2, 0.25, 12.0, True)
    expected = [1.75, 2.0, 8.0, 8.25, 5.25, 2.0, 8.0, 2.75]
    assert points[0].flatten().tolist() == pytest.approx(expected)
    wrapped = swarm.boxes.push_points(
        torch.tensor([[[11.0, 1.0], [1.0, 1.0]]]), torch.tensor([0, 0]), 1, 0.5, 12.0, True
    )
    assert wrapped[0].flatten().tolist() == pytest.approx(
        [10.5, 1.0, 1.5, 1.0]
    )  # the mate is 2 units away across the edge


def test_behind_coef_pays_the_steps_approach_to_the_push_points():
    kw = dict(num_envs=2, num_agents=3, num_boxes=4, num_clusters=2, seed=4)
    plain = swarm.make("box_clustering", **kw)
    shaped = swarm.make("box_clustering", behind_coef=3.0, agent_rewards=True, **kw)
    plain.reset(seed=4)
    shaped.reset(seed=4)

    def gap(env):
        points = swarm.boxes.push_points(env.box_positions, env.box_clusters, 2, 0.5 * env.box_radius, 12.0, True)
        rel = swarm.minimum_image(points[:, None] - env.positions[:, :, None], 12.0, True)
        return rel.norm(dim=-1).amin(-1) / 12.0  # [B, N]

    before = gap(shaped)
    actions = torch.rand(2, 3, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
    _, r0, _, _, _ = plain.step(actions)
    _, r1, _, _, info = shaped.step(actions)
    gained = before - gap(shaped)
    assert (r1 - r0).tolist() == pytest.approx((3.0 * gained.mean(-1)).tolist(), abs=1e-5)
    plain_agent = swarm.make("box_clustering", agent_rewards=True, **kw)
    plain_agent.reset(seed=4)
    base = plain_agent.step(actions)[4]["agent_reward"]
    assert (info["agent_reward"] - base).flatten().tolist() == pytest.approx(
        (3.0 * gained).flatten().tolist(), abs=1e-5
    )
    assert swarm.BoxClusteringConfig().behind_coef == 0.0


def test_success_when_every_cluster_is_tight():
    env = swarm.make("box_clustering", num_envs=2, num_agents=2, num_boxes=4, num_clusters=2, seed=0)
    env.reset(seed=0)
    tight = [[1.0, 1.0], [6.0, 6.0], [1.5, 1.0], [6.0, 6.5]]  # clusters (0, 2) and (1, 3): 0.5 / 12 apart
    loose = [[1.0, 1.0], [6.0, 6.0], [4.0, 1.0], [6.0, 6.5]]  # cluster 0: 3 / 12 apart
    env.set_state(positions=torch.full((2, 2, 2), 9.0), box_positions=torch.tensor([tight, loose]))
    _, _, _, _, info = env.step(torch.zeros(2, 2, 2))
    assert env.episode_success(info).tolist() == [True, False]
    assert env.success_name == "clustered"


def test_observation_types_features_and_radius_culling():
    B, N, M, C = 2, 5, 6, 3
    env = swarm.make(
        "box_clustering",
        num_envs=B,
        num_agents=N,
        num_boxes=M,
        num_clusters=C,
        culling="radius",
        radius=4.0,
        obs_positions=True,
        obs_velocity=True,
        seed=3,
    )
    obs = env.reset(seed=3)
    assert obs.node_types == ("agent", BOX)
    assert set(obs.edge_types) == {swarm.AGENT_TO_AGENT, BOX_TO_AGENT}
    F = 1 + C + 2 + 2
    assert env.node_feature_sizes == {"agent": F, BOX: F}
    assert obs.nodes["agent"].shape == (B * N, F) and obs.nodes[BOX].shape == (B * M, F)
    box_one_hot = obs.nodes[BOX][:, 1 : 1 + C].reshape(B, M, C)
    assert box_one_hot.argmax(-1).tolist() == [[j % C for j in range(M)]] * B
    assert box_one_hot.sum(-1).eq(1).all() and obs.nodes["agent"][:, 1 : 1 + C].eq(0).all()
    assert torch.allclose(obs.nodes[BOX][:, 1 + C : 3 + C], env.box_positions.reshape(-1, 2) / W)
    # box -> agent edges: exactly the pairs closer than the radius, features (box - agent) / W and d / W
    s, r, f = obs.senders[BOX_TO_AGENT], obs.receivers[BOX_TO_AGENT], obs.edges[BOX_TO_AGENT]
    got = set(zip(s.tolist(), r.tolist()))
    want = set()
    for b in range(B):
        for i in range(N):
            for m in range(M):
                v = swarm.minimum_image(env.box_positions[b, m] - env.positions[b, i], W, True)
                if v.norm() < 4.0:
                    want.add((b * M + m, b * N + i))
    assert got == want and 0 < len(want) < B * N * M
    v = swarm.minimum_image(env.box_positions.reshape(-1, 2)[s] - env.positions.reshape(-1, 2)[r], W, True)
    assert torch.allclose(f, torch.cat([v, v.norm(dim=-1, keepdim=True)], 1) / W, atol=1e-6)
    assert obs.n_edge[BOX_TO_AGENT].sum() == len(want)


def test_knn_culling_gives_each_agent_its_k_nearest_boxes():
    env = swarm.make("box_clustering", num_envs=2, num_agents=3, num_boxes=6, culling="knn", k=2, seed=0)
    obs = env.reset(seed=0)
    r = obs.receivers[BOX_TO_AGENT]
    assert torch.bincount(r, minlength=6).tolist() == [2] * 6
    assert obs.nodes["agent"].shape == (6, 1 + 2)


def test_state_round_trip_is_bit_identical_across_autoresets():
    kwargs = dict(num_envs=3, num_agents=4, num_boxes=4, max_steps=3, obs_velocity=True)
    env = swarm.make("box_clustering", seed=0, **kwargs)
    env.reset(seed=5)
    g = torch.Generator().manual_seed(1)
    actions = [torch.rand(3, 4, 2, generator=g) * 2 - 1 for _ in range(7)]
    for a in actions[:2]:
        env.step(a)
    state = env.get_state()
    assert {"box_positions", "box_velocities"} <= set(state)

    def run(e):
        out = []
        for a in actions[2:]:
            obs, reward, _, _, _ = e.step(a)
            out.append((reward, e.box_positions, e.box_velocities, obs.nodes[BOX], obs.edges[BOX_TO_AGENT]))
        return out

    first = run(env)
    other = swarm.make("box_clustering", seed=99, **kwargs)
    other.load_state(state)
    for x, y in zip(first, run(other)):
        for a, b in zip(x, y):
            assert torch.equal(a, b)


def test_same_seed_same_episode_other_seed_differs():
    def episode(seed):
        env = swarm.make("box_clustering", num_envs=2, num_agents=3, max_steps=4)
        env.reset(seed=seed)
        policy = swarm.random_policy(0)
        boxes = [env.box_positions]
        for _ in range(6):  # through one autoreset
            env.step(policy(None, env))
            boxes.append(env.box_positions)
        return torch.stack(boxes)

    assert torch.equal(episode(0), episode(0))
    assert not torch.equal(episode(0), episode(1))


def test_circle_start_is_fixed_and_mixes_the_clusters():
    env = swarm.make("box_clustering", num_envs=2, num_agents=3, num_boxes=4, seed=0)
    env.reset(seed=0, start="circle")
    a = env.box_positions.clone()
    env.reset(seed=1, start="circle")
    assert torch.equal(a, env.box_positions) and torch.equal(a[0], a[1])
    centre = torch.full((2,), W / 2)
    assert torch.allclose((a[0] - centre).norm(dim=-1), torch.full((4,), W / 8))


@pytest.mark.parametrize(
    "options, field",
    [
        (dict(num_clusters=0), "num_clusters"),
        (dict(num_clusters=2.0), "num_clusters"),
        (dict(num_boxes=3, num_clusters=2), "num_boxes"),
        (dict(box_radius=0.0), "box_radius"),
        (dict(box_radius=float("nan")), "box_radius"),
        (dict(success_distance=-1.0), "success_distance"),
        (dict(approach_coef=-0.5), "approach_coef"),
        (dict(approach_coef=float("nan")), "approach_coef"),
        (dict(progress_coef=-1.0), "progress_coef"),
        (dict(progress_coef=float("inf")), "progress_coef"),
        (dict(agent_rewards=1), "agent_rewards"),
        (dict(near_box_start=1.5), "near_box_start"),
        (dict(near_box_start=-0.1), "near_box_start"),
        (dict(behind_coef=-1.0), "behind_coef"),
        (dict(num_evaders=2), "num_evaders"),
    ],
)
def test_bad_options_raise_one_line_config_errors(options, field):
    with pytest.raises(swarm.ConfigError, match=field) as e:
        swarm.make("box_clustering", **options)
    assert "\n" not in str(e.value)


def test_bad_state_fields_are_rejected():
    env = swarm.make("box_clustering", num_envs=1, num_agents=2)
    env.reset(seed=0)
    with pytest.raises(swarm.ConfigError, match="box_positions"):
        env.set_state(box_positions=torch.zeros(1, 5, 2))
    with pytest.raises(swarm.ConfigError, match="evader_positions"):
        env.set_state(evader_positions=torch.zeros(1, 1, 2))


def test_herd_policy_clusters_the_boxes():
    env = swarm.make("box_clustering", num_envs=4, num_agents=6, num_boxes=4, num_clusters=2, max_steps=100, seed=0)
    obs = env.reset(seed=0)
    start = env.cluster_distances().sum(-1)
    policy = swarm.herd_policy()
    for _ in range(60):
        obs, _, _, _, info = env.step(policy(obs, env))
    assert (info["cluster_distance"] < 0.5 * start).all()


@pytest.mark.parametrize("observation", ["local", "global"])
def test_pettingzoo_parallel_api(observation):
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test

    env = swarm.SwarmParallelEnv(task="box_clustering", num_agents=3, max_steps=8, observation=observation)
    parallel_api_test(env, num_cycles=20)


def test_gym_flattening_puts_boxes_after_agents():
    import gymnasium
    import numpy as np

    env = gymnasium.make("swarm/BoxClustering-v0", num_agents=3, num_boxes=4, num_clusters=2).unwrapped
    obs, _ = env.reset(seed=0)
    assert obs.nodes.shape == (7, 2 + 1 + 2)  # [is_agent, is_box, 1, cluster one-hot]
    assert obs.nodes[:3, 0].all() and obs.nodes[3:, 1].all()
    assert obs.nodes[3:, 3:].argmax(1).tolist() == [0, 1, 0, 1]
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(np.zeros((3, 2), np.float32))
    assert env.observation_space.contains(obs)


def test_render_png_colours_boxes_by_cluster(tmp_path):
    from swarm.render import _body_colors

    env = swarm.make("box_clustering", num_envs=1, num_agents=4, num_boxes=4, max_steps=10)
    traj = swarm.rollout(env, swarm.herd_policy(), seed=0)
    assert traj.body_groups[BOX].tolist() == [0, 1, 0, 1] and traj.task_positions[BOX].shape == (11, 4, 2)
    colours = _body_colors(traj, BOX, 4)
    assert colours[0] == colours[2] != colours[1] == colours[3]
    assert swarm.rollout(swarm.make("pursuit", num_envs=1, num_agents=2, max_steps=2)).body_groups == {}
    out = swarm.render_episode(traj, tmp_path / "boxes.png")
    assert out.is_file() and out.stat().st_size > 5_000
    frame = swarm.render.render_frame(env)
    assert frame.ndim == 3 and frame.shape[2] == 3


def test_ppo_gnn_policy_acts_on_the_box_graph():
    from ppo import GNNActorCritic
    from ppo.config import PolicyConfig

    env = swarm.make("box_clustering", num_envs=3, num_agents=4, culling="radius", radius=3.0, obs_velocity=True)
    obs = env.reset(seed=0)
    policy = GNNActorCritic(obs, 2, PolicyConfig(num_hops=3), agent_type=env.agent_type)
    action, log_prob, value = policy.act(obs)
    assert action.shape == (12, 2) and log_prob.shape == (12,) and value.shape == (3,)
    env.step(action.reshape(3, 4, 2).detach())


@pytest.mark.parametrize("options", [{}, {"culling": "radius", "radius": 3.0}], ids=["full", "radius"])
def test_ppo_graph_store_selects_box_graphs_exactly(options):
    from graphblocks import batch, get_graph
    from graphblocks.testing import assert_graphs_equal
    from ppo.algorithm import GraphStore

    env = swarm.make("box_clustering", num_envs=3, num_agents=4, max_steps=5, **options)
    steps = [env.reset(seed=0)]
    policy = swarm.herd_policy()
    for _ in range(5):
        steps.append(env.step(policy(steps[-1], env))[0])
    store, big = GraphStore(steps), batch(steps)
    for ids in ([5, 0, 11, 3], [2, 2, 17, 1], list(range(18))[::-1]):
        expected = batch([get_graph(big, i) for i in ids])
        assert_graphs_equal(store.select(torch.tensor(ids)), expected)


def test_autoreset_reports_the_final_box_positions_and_draws_new_boxes():
    env = swarm.make("box_clustering", num_envs=2, num_agents=2, max_steps=2, seed=0)
    env.reset(seed=0)
    env.step(torch.zeros(2, 2, 2))
    before = env.box_positions
    _, _, _, truncated, info = env.step(torch.zeros(2, 2, 2))  # nothing pushed: the boxes did not move
    assert truncated.all() and torch.equal(info["final_box_positions"], before)
    assert not torch.equal(env.box_positions, before)
    assert env.box_velocities.eq(0).all()
