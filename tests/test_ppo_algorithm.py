"""GAE and the PPO loss against hand-computed examples; the rollout graph store."""

from __future__ import annotations

import math

import pytest
import torch

from graphblocks import batch, get_graph
from graphblocks.testing import assert_graphs_equal, corner_case_batch, hetero_corner_case_batch
from ppo.algorithm import GraphStore, compute_gae, normalize_advantages, ppo_loss


def test_gae_hand_computed() -> None:
    # World 0: step 1 is truncated (bootstrap from V(final_obs) = 4.0), step 2 terminates.
    # World 1: no episode end inside the rollout; the last step bootstraps from V(o_T) = 2.0.
    rewards = torch.tensor([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])
    values = torch.tensor([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0]])
    next_values = torch.tensor([[1.0, 0.0], [4.0, 0.0], [9.0, 2.0]])
    terminated = torch.tensor([[False, False], [False, False], [True, False]])
    dones = torch.tensor([[False, False], [True, False], [True, False]])
    adv, ret = compute_gae(rewards, values, next_values, terminated, dones, gamma=0.9, gae_lambda=0.8)
    # world 0: A2 = 3 - 1.5 = 1.5 (terminal: no bootstrap); A1 = 2 + 0.9 * 4 - 1 = 4.6 (episode end:
    # no accumulation); A0 = (1 + 0.9 * 1 - 0.5) + 0.72 * 4.6 = 4.712
    # world 1: A2 = 1 + 0.9 * 2 = 2.8; A1 = 1 + 0.72 * 2.8 = 3.016; A0 = 1 + 0.72 * 3.016 = 3.17152
    expected = torch.tensor([[4.712, 3.17152], [4.6, 3.016], [1.5, 2.8]])
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(ret, expected + values)


def test_gae_per_agent_shapes_broadcast() -> None:
    T, B, N = 4, 2, 3
    rewards = torch.randn(T, B)
    values, next_values = torch.randn(T, B, N), torch.randn(T, B, N)
    flags = torch.zeros(T, B, N, dtype=torch.bool)
    adv, _ = compute_gae(rewards[..., None].expand(T, B, N), values, next_values, flags, flags, 0.99, 0.95)
    # each agent column equals a world-level GAE on that agent's values
    adv0, _ = compute_gae(rewards, values[..., 1], next_values[..., 1], flags[..., 0], flags[..., 0], 0.99, 0.95)
    torch.testing.assert_close(adv[..., 1], adv0)


def test_ppo_loss_hand_computed() -> None:
    new_lp = torch.tensor([math.log(1.5), math.log(0.5)], requires_grad=True)
    old_lp = torch.zeros(2)
    adv = torch.tensor([1.0, -1.0])
    entropy = torch.tensor([1.0, 2.0])
    new_v = torch.tensor([1.0, 0.0], requires_grad=True)
    old_v = torch.tensor([0.5, 0.5])
    returns = torch.tensor([2.0, 0.0])
    loss, stats = ppo_loss(
        new_lp, old_lp, adv, entropy, new_v, old_v, returns, clip_coef=0.2, clip_vloss=True, vf_coef=0.5, ent_coef=0.01
    )
    # policy: max(-1 * 1.5, -1 * 1.2) = -1.2; max(1 * 0.5, 1 * 0.8) = 0.8 -> mean -0.2
    # value: clipped values [0.7, 0.3]: max(1, 1.69) = 1.69, max(0, 0.09) = 0.09 -> 0.5 * 0.89 = 0.445
    torch.testing.assert_close(stats["policy_loss"], torch.tensor(-0.2))
    torch.testing.assert_close(stats["value_loss"], torch.tensor(0.445))
    torch.testing.assert_close(loss, torch.tensor(-0.2 - 0.01 * 1.5 + 0.5 * 0.445))
    kl = ((0.5 - math.log(1.5)) + (-0.5 - math.log(0.5))) / 2
    torch.testing.assert_close(stats["approx_kl"], torch.tensor(kl))
    assert float(stats["clipfrac"]) == 1.0
    loss.backward()
    # both ratios are outside the clip range on the side the advantage pushes: no policy gradient
    torch.testing.assert_close(new_lp.grad, torch.zeros(2))
    # value gradient: both agents take the (larger) clipped branch, constant in new_v
    torch.testing.assert_close(new_v.grad, torch.zeros(2))

    loss2, stats2 = ppo_loss(
        new_lp, old_lp, adv, entropy, new_v, old_v, returns, clip_coef=0.2, clip_vloss=False, vf_coef=0.5, ent_coef=0.0
    )
    torch.testing.assert_close(stats2["value_loss"], torch.tensor(0.25))  # 0.5 * mean([1, 0])


def test_ppo_loss_inside_the_clip_range_is_the_plain_surrogate() -> None:
    new_lp = torch.tensor([0.05, -0.05], requires_grad=True)
    adv = torch.tensor([2.0, 3.0])
    loss, _ = ppo_loss(
        new_lp, torch.zeros(2), adv, torch.zeros(2), torch.zeros(2), torch.zeros(2), torch.zeros(2), 0.2, True, 0.5, 0.0
    )
    loss.backward()
    torch.testing.assert_close(new_lp.grad, -adv * new_lp.detach().exp() / 2)


def test_normalize_advantages() -> None:
    a = torch.tensor([1.0, 2.0, 3.0, 6.0])
    n = normalize_advantages(a)
    torch.testing.assert_close(n.mean(), torch.tensor(0.0))
    torch.testing.assert_close(n.std(), torch.tensor(1.0), atol=1e-6, rtol=0)
    assert normalize_advantages(torch.tensor([5.0])).item() == 0.0


@pytest.mark.parametrize("make", [corner_case_batch, hetero_corner_case_batch])
def test_graph_store_select_equals_batching_the_graphs(make) -> None:
    steps = [make(seed=s) for s in range(3)]  # 3 "time steps" of 4 graphs each
    store = GraphStore(steps)
    big = batch(steps)
    for ids in ([5, 0, 11, 3], [7], [2, 2, 9], list(range(12))[::-1]):
        expected = batch([get_graph(big, i) for i in ids])
        assert_graphs_equal(store.select(torch.tensor(ids)), expected)


def _swarm_steps(task: str, steps: int = 3, **options) -> list:
    """``steps`` observation graphs of 4 worlds of a real swarm env under random actions."""
    import swarm

    env = swarm.make(task, num_envs=4, num_agents=5, **options)
    obs = [env.reset(seed=0)]
    generator = torch.Generator().manual_seed(0)
    for _ in range(steps - 1):
        obs.append(env.step(torch.rand(4, 5, 2, generator=generator) * 2 - 1)[0])
    return obs


@pytest.mark.parametrize(
    "task, options, uniform, same_structure",
    [
        ("rendezvous", {}, True, True),  # fully connected: one structure for all graphs
        ("rendezvous", {"culling": "knn", "k": 2}, True, False),  # k in-edges each, other senders per graph
        ("rendezvous", {"culling": "radius", "radius": 4.0}, False, False),  # edge counts differ between graphs
        ("pursuit", {"max_steps": 8}, True, True),  # heterogeneous, fully connected
    ],
    ids=["full", "knn", "radius", "pursuit"],
)
def test_graph_store_fast_paths_select_the_same_graphs(task, options, uniform, same_structure) -> None:
    """The block gathers (equal sizes) and the shared minibatch structure (one structure) give exactly the
    graphs of the generic path and of batching the graphs, also when a structure is reused."""
    steps = _swarm_steps(task, **options)
    store = GraphStore(steps)
    assert (store.uniform, store.same_structure) == (uniform, same_structure)
    big = batch(steps)
    for ids in ([5, 0, 11, 3], [2, 2, 9, 1], [7], list(range(12))[::-1], [4, 8, 10, 6]):
        ids = torch.tensor(ids)
        expected = batch([get_graph(big, int(i)) for i in ids])
        assert_graphs_equal(store.select(ids), expected)
        assert_graphs_equal(store._select_any(ids), expected)
    if same_structure:  # minibatches of one size share one structure (and so its cache)
        a, b = store.select(torch.tensor([1, 2, 3, 4])), store.select(torch.tensor([9, 8, 7, 6]))
        pairs = [(a.senders, b.senders)] if torch.is_tensor(a.senders) else zip(a.senders.values(), b.senders.values())
        assert all(x is y for x, y in pairs)
        a.cached("probe", lambda: 1)
        assert b.peek_cached("probe") == 1
