"""Memory limits that keep large swarms bounded: ``ppo.max_minibatch_agents`` (smaller, more minibatches
where a world is huge; the proof of concept keeps its 4 minibatches of 384 graphs) and
``eval.max_batch_agents`` (the evaluation's policy runs on chunks of worlds; the same actions)."""

from __future__ import annotations

import pytest
import torch
from test_ppo_train import TINY

from ppo.config import make_config
from ppo.evaluate import evaluate_policy, policy_action_fn
from ppo.train import Trainer, make_env, minibatch_graphs


def test_minibatch_graphs_caps_agent_samples() -> None:
    assert minibatch_graphs(24 * 64, 10, 4, 16384) == 384  # the PoC: unchanged
    assert minibatch_graphs(24, 10000, 4, 16384) == 1  # one world of 10,000 agents per minibatch
    assert minibatch_graphs(24, 1000, 4, 16384) == 6  # 6,000 agents: below the limit
    assert minibatch_graphs(24, 1000, 2, 4000) == 4
    assert minibatch_graphs(24, 10000, 4, 0) == 6  # 0: no limit
    assert minibatch_graphs(24, 20000, 4, 16384) == 1  # at least one graph
    assert minibatch_graphs(3, 10, 8, 16384) == 1


def _run_update(tmp_path, extra: list[str], name: str) -> tuple[list[int], dict[str, torch.Tensor], list[str]]:
    """Minibatch sizes (graphs per optimizer step) of one iteration, the parameters after it, the log."""
    logs: list[str] = []
    config = make_config("rendezvous", overrides=TINY + ['train.stop_metric=""'] + extra)
    trainer = Trainer(config, str(tmp_path / name), log=logs.append)
    sizes: list[int] = []
    select = type(trainer.policy).evaluate_actions

    def counting(policy, graph, actions):
        sizes.append(int(graph.num_graphs))
        return select(policy, graph, actions)

    trainer.policy.evaluate_actions = counting.__get__(trainer.policy)
    trainer.update(trainer.rollout(1))
    return sizes, {k: v.clone() for k, v in trainer.policy.state_dict().items()}, logs


def test_max_minibatch_agents_splits_minibatches_of_large_worlds(tmp_path) -> None:
    # TINY: 4 steps x 4 worlds = 16 graphs of 3 agents, 2 epochs x 2 minibatches of 8 graphs (24 agents)
    sizes, _, logs = _run_update(tmp_path, ["ppo.max_minibatch_agents=10"], "capped")
    assert sizes == [3, 3, 3, 3, 3, 1] * 2  # 3 graphs of 3 agents <= 10 agent-samples
    assert any("6 minibatches of 3 graph(s)" in line for line in logs), logs


def test_max_minibatch_agents_above_the_minibatch_changes_nothing(tmp_path) -> None:
    sizes, params, logs = _run_update(tmp_path, ["ppo.max_minibatch_agents=24"], "at_limit")
    sizes_off, params_off, _ = _run_update(tmp_path, ["ppo.max_minibatch_agents=0"], "off")
    assert sizes == sizes_off == [8, 8] * 2
    assert not any("max_minibatch_agents" in line for line in logs)
    for k in params:
        assert torch.equal(params[k], params_off[k]), k


@pytest.mark.parametrize(
    "options",
    [
        [],  # fully connected: graphs of one structure
        ['env.options.culling="knn"', "env.options.k=2"],
        ['env.options.culling="radius"', "env.options.radius=3.0"],  # graphs of different sizes
    ],
)
def test_chunked_evaluation_acts_like_one_batch(tmp_path, options) -> None:
    config = make_config("rendezvous", overrides=TINY + ['train.stop_metric=""', "env.num_agents=5"] + options)
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    trainer.update(trainer.rollout(1))  # normalizer statistics and parameters away from their initial values
    env = make_env(config, num_envs=5)
    obs = env.reset(seed=3, start="random")
    whole = policy_action_fn(trainer.policy, trainer.obs_normalizer)(obs, env)
    forward = trainer.policy.action_mean
    passes: list[int] = []
    trainer.policy.action_mean = lambda graph: passes.append(int(graph.num_graphs)) or forward(graph)
    for max_agents, worlds in ((1, [1] * 5), (5, [1] * 5), (12, [2, 2, 1]), (25, [5]), (0, [5])):
        passes.clear()
        chunked = policy_action_fn(trainer.policy, trainer.obs_normalizer, max_batch_agents=max_agents)(obs, env)
        assert passes == worlds
        torch.testing.assert_close(chunked, whole, rtol=1e-6, atol=1e-6)
    del trainer.policy.action_mean
    one = evaluate_policy(trainer.policy, trainer.obs_normalizer, env, start="random", seed=4)
    chunks = evaluate_policy(trainer.policy, trainer.obs_normalizer, env, start="random", seed=4, max_batch_agents=5)
    assert chunks["mean_return"] == pytest.approx(one["mean_return"], rel=1e-5)
    assert chunks["episode_length"] == one["episode_length"]
