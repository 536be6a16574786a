"""The GNN actor-critic: shapes, gradient flow, permutation symmetry, agent-count independence, init."""

from __future__ import annotations

import math

import attrs
import pytest
import torch
from test_ppo_fake_env import make as fake_make

import graphblocks as gb
import swarm
from graphblocks import AttentionReducer, GraphsTuple, HeteroGraphsTuple, batch
from graphblocks.testing import assert_permutation_equivariant
from ppo.config import ConfigError, PolicyConfig
from ppo.policy import GNNActorCritic, gaussian_entropy, gaussian_log_prob

torch.set_num_threads(1)


def obs_of(task: str, num_envs: int = 3, num_agents: int = 4, seed: int = 0):
    env = fake_make(task, num_envs=num_envs, num_agents=num_agents)
    return env, env.reset(seed=seed)


def policy_for(task: str, obs, **options) -> GNNActorCritic:
    torch.manual_seed(0)
    config = attrs.evolve(PolicyConfig(latent_size=8, actor_hidden_sizes=(8,), critic_hidden_sizes=(8,)), **options)
    return GNNActorCritic(obs, 2, config, agent_type="agent" if task == "pursuit" else None)


CASES = [
    ("rendezvous", {}),
    ("rendezvous", {"value_mode": "node"}),
    ("rendezvous", {"value_mode": "max", "share_gnn": True, "reducer": "max"}),
    ("rendezvous", {"num_hops": 0}),
    ("rendezvous", {"residual": False, "num_hops": 3, "value_mode": "min"}),
    ("rendezvous", {"message": "linear"}),
    ("rendezvous", {"message": "linear", "share_gnn": True, "reducer": "sum", "value_mode": "node"}),
    ("rendezvous", {"message": "linear_edge_mlp"}),
    ("pursuit", {}),
    ("pursuit", {"type_combine": "mean", "value_mode": "node", "share_gnn": True}),
    ("pursuit", {"num_hops": 0}),
    ("rendezvous", {"reducer": "attention", "num_hops": 2}),
    ("pursuit", {"reducer": "attention"}),
]


@pytest.mark.parametrize("task", ["rendezvous", "pursuit"])
def test_untrained_attention_is_the_mean_policy(task: str) -> None:
    # zero logits weight every message equally, and the attention weights draw no random numbers,
    # so under one seed the two policies are the same network
    _, obs = obs_of(task)
    attention = policy_for(task, obs, reducer="attention")
    mean = policy_for(task, obs, reducer="mean")
    assert sum(isinstance(m, AttentionReducer) for m in attention.modules()) == 2 * 2  # 2 hops x 2 trunks
    for (name, p), (_, q) in zip(
        mean.named_parameters(), (x for x in attention.named_parameters() if "logit" not in x[0])
    ):
        torch.testing.assert_close(p, q, msg=name)
    for a, b in zip(attention.mean_and_value(obs), mean.mean_and_value(obs)):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("task,options", CASES)
def test_shapes_and_gradient_flow(task: str, options: dict) -> None:
    env, obs = obs_of(task)
    policy = policy_for(task, obs, **options)
    B, N = env.num_envs, env.num_agents
    action, log_prob, value = policy.act(obs)
    assert action.shape == (B * N, 2) and log_prob.shape == (B * N,)
    assert value.shape == ((B * N,) if options.get("value_mode") == "node" else (B,))
    new_log_prob, entropy, new_value = policy.evaluate_actions(obs, action)
    torch.testing.assert_close(new_log_prob, log_prob)
    assert entropy.shape == (B * N,)
    (new_log_prob.mean() + new_value.pow(2).mean()).backward()
    no_grad = [name for name, p in policy.named_parameters() if p.grad is None or not bool(p.grad.abs().sum() > 0)]
    assert not no_grad, f"parameters without gradient: {no_grad}"


def test_hetero_gradient_reaches_the_evader_encoder() -> None:
    _, obs = obs_of("pursuit")
    policy = policy_for("pursuit", obs)
    policy.action_mean(obs).sum().backward()
    grads = {n: p.grad for n, p in policy.named_parameters() if "actor_trunk.encoder" in n}
    assert any("evader" in n and g is not None and g.abs().sum() > 0 for n, g in grads.items()), list(grads)


@pytest.mark.parametrize("task,options", [CASES[0], CASES[1], CASES[5], CASES[6], CASES[8], CASES[9]])
def test_permutation_equivariance(task: str, options: dict) -> None:
    _, obs = obs_of(task)
    policy = policy_for(task, obs, **options).double()
    with torch.no_grad():  # attention: non-zero logits, so that the weights are not uniform
        for module in policy.modules():
            if isinstance(module, AttentionReducer):
                module.logit_weight.normal_()
    obs = obs.to(torch.float64)
    node_value = options.get("value_mode") == "node"
    agents = "nodes" if task == "rendezvous" else ("nodes", "agent")
    kinds = (agents, agents if node_value else "globals")
    assert_permutation_equivariant(policy.mean_and_value, obs, output_kinds=kinds, graphs=True, trials=2)


def test_any_number_of_agents() -> None:
    _, obs = obs_of("rendezvous", num_agents=4)
    policy = policy_for("rendezvous", obs)
    _, obs7 = obs_of("rendezvous", num_envs=2, num_agents=7)
    mean, value = policy.mean_and_value(obs7)
    assert mean.shape == (14, 2) and value.shape == (2,)
    # a batch of worlds of different sizes: every world is processed on its own
    _, one = obs_of("rendezvous", num_envs=1, num_agents=5)
    mixed = batch([one, obs7])
    mean_mixed, value_mixed = policy.mean_and_value(mixed)
    torch.testing.assert_close(mean_mixed[5:], mean, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(value_mixed[1:], value, rtol=1e-5, atol=1e-6)


def test_deterministic_orthogonal_init() -> None:
    _, obs = obs_of("rendezvous")
    a, b = policy_for("rendezvous", obs), policy_for("rendezvous", obs)
    for (name, p), q in zip(a.named_parameters(), b.parameters()):
        assert torch.equal(p, q), name
    assert torch.equal(a.log_std, torch.zeros(2))
    out = a.actor_head.linear_layers[-1].weight
    # orthogonal rows scaled by 0.01: W W^T = 0.01^2 I
    torch.testing.assert_close(out @ out.T, 1e-4 * torch.eye(2), atol=1e-7, rtol=0)
    for name, p in a.named_parameters():
        if name.endswith("bias"):
            assert torch.equal(p, torch.zeros_like(p)), name
    hidden = a.actor_trunk.encoder.node_model.weight  # [8, 1]: one orthogonal column of norm sqrt(2)
    torch.testing.assert_close(hidden.norm(), torch.tensor(math.sqrt(2.0)))


def test_gaussian_helpers_match_torch_distributions() -> None:
    mean, log_std = torch.randn(5, 2), torch.randn(2)
    action = torch.randn(5, 2)
    dist = torch.distributions.Normal(mean, log_std.exp())
    torch.testing.assert_close(gaussian_log_prob(action, mean, log_std), dist.log_prob(action).sum(-1))
    torch.testing.assert_close(gaussian_entropy(log_std, 5), dist.entropy().sum(-1))


def test_hetero_needs_agent_type() -> None:
    _, obs = obs_of("pursuit")
    with pytest.raises(ValueError, match="agent_type"):
        GNNActorCritic(obs, 2, PolicyConfig())
    assert isinstance(obs, HeteroGraphsTuple) and not isinstance(obs, GraphsTuple)


def test_linear_messages_build_graph_conv_hops_without_an_edge_encoder() -> None:
    _, obs = obs_of("rendezvous")
    policy = policy_for("rendezvous", obs, message="linear")
    assert policy.actor_trunk.encoder.edge_model is None  # raw edge features go into the aggregation
    assert all(isinstance(hop, gb.GraphConv) for hop in policy.actor_trunk.gnn.blocks)
    assert not any(isinstance(m, gb.GraphNetwork) for m in policy.modules())
    edge_mlp = policy_for("rendezvous", obs, message="linear_edge_mlp")
    assert isinstance(edge_mlp.actor_trunk.encoder.edge_model, gb.MLP)  # the edges' one nonlinearity


@pytest.mark.parametrize("message, share_gnn", [("linear", False), ("linear", True), ("linear_edge_mlp", False)])
def test_linear_messages_on_fully_connected_worlds_equal_the_generic_path(message: str, share_gnn: bool) -> None:
    # The swarm observation without culling is complete: the O(N) sender aggregation must give what the
    # per-edge gather gives (outputs and gradients).
    env = swarm.make("rendezvous", num_envs=3, num_agents=5)
    obs = env.reset(seed=0)
    policy = policy_for("rendezvous", obs, message=message, share_gnn=share_gnn).double()
    graph = obs.replace(nodes=obs.nodes.double(), edges=obs.edges.double())
    assert gb.complete_graph_size(graph) == 5

    def run(fast: bool):
        policy.zero_grad()
        with gb.fast_paths(fast):
            mean, value = policy.mean_and_value(graph)
        (mean.square().sum() + value.sum()).backward()
        return [mean, value] + [p.grad.clone() for p in policy.parameters() if p.grad is not None]

    for fast, generic in zip(run(True), run(False)):
        torch.testing.assert_close(fast, generic)


def test_linear_messages_need_a_linear_reducer_and_a_homogeneous_graph() -> None:
    with pytest.raises(ConfigError, match="policy.message: 'linear' needs policy.reducer 'sum' or 'mean'"):
        PolicyConfig(message="linear", reducer="max")
    with pytest.raises(ConfigError, match="policy.message: expected one of"):
        PolicyConfig(message="attention")
    _, obs = obs_of("pursuit")
    with pytest.raises(ConfigError, match="policy.message: 'linear' supports homogeneous observation graphs only"):
        policy_for("pursuit", obs, message="linear")
