"""Running mean/std (Chan update), graph feature normalization, reward scaling; save/load."""

from __future__ import annotations

import io

import torch
from test_ppo_fake_env import make as fake_make

import graphblocks as gb
from graphblocks.testing import hetero_corner_case_batch
from ppo.normalization import GraphNormalizer, RewardScaler, RunningMeanStd, ValueNormalizer


def test_running_mean_std_matches_the_pooled_moments() -> None:
    rms = RunningMeanStd((3,))
    batches = [torch.randn(n, 3) * 2 + 5 for n in (7, 1, 30)]
    for b in batches:
        rms.update(b)
    pooled = torch.cat(batches).double()
    eps = 1e-4  # the prior count: mean 0, var 1 weighted by 1e-4
    n = pooled.shape[0]
    mean = pooled.sum(0) / (n + eps)
    torch.testing.assert_close(rms.mean, mean)
    # total second moment about the new mean: prior (var 1 + mean^2) * eps + data
    m2 = eps * (1.0 + mean.pow(2)) + (pooled - mean).pow(2).sum(0)
    torch.testing.assert_close(rms.var, m2 / (n + eps))
    assert abs(rms.count - (n + eps)) < 1e-9


def test_graph_normalizer_is_shared_over_agents_and_clipped() -> None:
    env = fake_make("rendezvous", num_envs=4, num_agents=5)
    obs = env.reset(seed=0)
    norm = GraphNormalizer(obs, clip=10.0)
    assert set(norm.stats) == {"nodes", "edges"}  # globals are None
    out = norm.normalize(obs)
    # one sample per edge row: after one update the edge features are standardized (up to the prior)
    torch.testing.assert_close(out.edges.mean(0), torch.zeros(3), atol=1e-3, rtol=0)
    torch.testing.assert_close(out.edges.std(0, unbiased=False), torch.ones(3), atol=1e-3, rtol=0)
    # the constant node column: variance ~0 -> (1 - 1) / sqrt(eps) = 0, never inf/NaN
    assert torch.isfinite(out.nodes).all()
    big = obs.replace(edges=obs.edges * 1e6)
    assert float(norm.normalize(big, update=False).edges.abs().max()) == 10.0
    assert torch.equal(out.senders, obs.senders)


def test_graph_normalizer_hetero_and_state_round_trip() -> None:
    g = hetero_corner_case_batch()
    norm = GraphNormalizer(g)
    norm.normalize(g)
    assert {"nodes/a", "nodes/b", "nodes/source", "globals"} <= set(norm.stats)
    buffer = io.BytesIO()
    torch.save(norm.state_dict(), buffer)
    buffer.seek(0)
    other = GraphNormalizer(g)
    other.load_state_dict(torch.load(buffer))
    a, b = norm.normalize(g, update=False), other.normalize(g, update=False)
    for t in g.node_types:
        assert torch.equal(a.nodes[t], b.nodes[t])
    for et in g.edge_types:
        assert torch.equal(a.edges[et], b.edges[et])


def test_graph_normalizer_edge_keys_are_edge_type_keys_and_old_checkpoints_load() -> None:
    g = hetero_corner_case_batch()
    norm = GraphNormalizer(g)
    norm.normalize(g)
    assert {f"edges/{gb.edge_type_key(et)}" for et in g.edge_types if g.edges.get(et) is not None} <= set(norm.stats)
    # a checkpoint from before: edges spelled "edges/src-rel->dst"
    new_to_old = {f"edges/{gb.edge_type_key(et)}": f"edges/{et.src}-{et.rel}->{et.dst}" for et in g.edge_types}
    old = {new_to_old.get(name, name): value for name, value in norm.state_dict().items()}
    assert set(old) != set(norm.state_dict())
    other = GraphNormalizer(g)
    other.load_state_dict(old)
    a, b = norm.normalize(g, update=False), other.normalize(g, update=False)
    for et in g.edge_types:
        assert torch.equal(a.edges[et], b.edges[et])


def test_reward_scaler_hand_computed() -> None:
    scaler = RewardScaler(num_envs=2, gamma=0.5, clip=10.0, epsilon=0.0)
    r1 = torch.tensor([1.0, 3.0])
    out1 = scaler(r1, done=torch.tensor([False, True]))
    # returns [1, 3]; statistics of {prior, 1, 3}
    rms = RunningMeanStd(())
    rms.update(torch.tensor([1.0, 3.0]))
    torch.testing.assert_close(out1, (r1 / rms.var.sqrt()).float())
    # world 1 ended: its accumulator restarts; world 0: 0.5 * 1 + 2 = 2.5
    out2 = scaler(torch.tensor([2.0, 2.0]), done=torch.tensor([False, False]))
    rms.update(torch.tensor([2.5, 2.0]))
    torch.testing.assert_close(scaler.returns, torch.tensor([2.5, 2.0], dtype=torch.float64))
    torch.testing.assert_close(out2, (torch.tensor([2.0, 2.0]) / rms.var.sqrt()).float())
    state = scaler.state_dict()
    other = RewardScaler(2, 0.5, epsilon=0.0)
    other.load_state_dict(state)
    assert torch.equal(other.returns, scaler.returns) and torch.equal(other.rms.var, scaler.rms.var)
    disabled = RewardScaler(2, 0.5, enabled=False)
    assert torch.equal(disabled(r1, torch.tensor([True, True])), r1)


def test_value_normalizer_standardizes_targets_and_maps_outputs_back() -> None:
    returns = torch.tensor([[-3.0, -5.0], [-4.0, -8.0]])
    norm = ValueNormalizer(epsilon=1e-8)
    norm.update(returns)
    mean, std = returns.double().mean(), returns.double().std(unbiased=False)
    # the prior (mean 0, var 1, count 1e-4) weighs next to nothing
    torch.testing.assert_close(norm.normalize(returns).double(), (returns.double() - mean) / std, atol=1e-3, rtol=0)
    torch.testing.assert_close(norm.denormalize(norm.normalize(returns)), returns)
    state = norm.state_dict()
    again = ValueNormalizer(epsilon=1e-8)
    again.load_state_dict(state)
    assert torch.equal(again.normalize(returns), norm.normalize(returns))
    off = ValueNormalizer(enabled=False)
    off.update(returns)
    assert off.normalize(returns) is returns and off.denormalize(returns) is returns  # exactly the old numbers
