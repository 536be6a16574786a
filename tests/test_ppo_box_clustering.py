"""PPO on box clustering (TASK_PRESETS["box_clustering"]): the preset, its validation, a CI-sized run end to
end through the CLI (metrics, the "clustered" success rule in the evaluation protocol, evaluate), the
heterogeneous policy on the agent nodes, determinism and bit-identical resume across episodes."""

from __future__ import annotations

import csv
import json

import pytest
import torch

import swarm
from ppo.checkpoint import load_checkpoint
from ppo.cli import main as cli_main
from ppo.config import ConfigError, make_config
from ppo.train import Trainer

#: A tiny box-clustering run: 3 worlds x 3 agents, 4 boxes of 2 clusters, 6-step episodes, radius culling.
TINY_BOXES = [
    "env.num_envs=3",
    "env.num_agents=3",
    "env.options.max_steps=6",
    "env.options.num_boxes=4",
    'env.options.culling="radius"',
    "env.options.radius=4.0",
    "ppo.num_steps=6",
    "policy.latent_size=4",
    "policy.actor_hidden_sizes=[4]",
    "policy.critic_hidden_sizes=[4]",
    "ppo.update_epochs=2",
    "ppo.num_minibatches=2",
    "train.num_iterations=4",
    "train.checkpoint_every=2",
    "train.eval_every=2",
    "train.num_threads=1",
    "train.progress=false",
    "train.plots=false",
    "train.tensorboard=false",
    "eval.episodes=4",
]


def test_preset_is_hetero_box_clustering_from_random_starts() -> None:
    config = make_config("box_clustering")
    assert config.env.task == "box_clustering"
    assert config.train.start == "random" and config.train.reset_each_iteration
    # one episode per rollout
    assert config.ppo.num_steps == config.env.options["max_steps"]
    env = swarm.make(config.env.task, num_envs=1, num_agents=config.env.num_agents, **config.env.options)
    assert env.is_hetero and env.agent_type == "agent" and env.success_name == "clustered"
    assert set(env.observe().nodes) == {"agent", "box"}


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["env.options.num_boxes=3"], "num_boxes"),  # 2 clusters need >= 4 boxes
        (["env.options.success_distance=-1.0"], "success_distance"),
        (["env.options.box_radius=0"], "box_radius"),
        (["env.options.num_crates=1"], "num_crates"),
    ],
)
def test_bad_env_options_are_one_line_errors_before_anything_is_written(tmp_path, capsys, overrides, message) -> None:
    out = tmp_path / "run"
    args = ["train", "box_clustering", "--out", str(out)] + [a for s in TINY_BOXES + overrides for a in ("--set", s)]
    assert cli_main(args) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and message in err and "\n" not in err
    assert not (out / "checkpoint.pt").exists() and not (out / "metrics.csv").exists()


def test_task_choice_is_validated() -> None:
    assert make_config(overrides=['env.task="box_clustering"']).env.task == "box_clustering"
    with pytest.raises(ConfigError, match="env.task"):
        make_config(overrides=['env.task="box_pushing"'])


def test_cli_train_and_evaluate_end_to_end(tmp_path, capsys) -> None:
    torch.set_num_threads(1)
    out = tmp_path / "run"
    assert cli_main(["train", "box_clustering", "--out", str(out)] + [a for s in TINY_BOXES for a in ("--set", s)]) == 0
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    last = rows[-1]
    # the success rule "clustered" in the random-start protocol, with its Wilson interval
    rate, low, high = (float(last[f"eval_random_clustered_{k}"]) for k in ("rate", "low", "high"))
    assert 0.0 <= low <= rate <= high <= 1.0
    assert float(last["eval_clustered_rate"]) in (0.0, 1.0)  # the circle start: one trajectory
    assert 0.0 < float(last["eval_random_final_cluster_distance"]) < 2.0
    assert float(last["episode_cluster_distance"]) > 0.0  # the env's metrics reach the training log
    assert cli_main(["evaluate", str(out), "--episodes", "5"]) == 0
    result = json.loads(next(out.glob("eval-*agents.json")).read_text())
    assert result["random_episodes"] == 5 and result["success_name"] == "clustered"
    assert "clustered rate" in capsys.readouterr().out


def test_policy_acts_on_agent_nodes_and_reads_the_boxes(tmp_path) -> None:
    """The actor outputs one action per agent node (not per box), and moving the boxes the agents see
    changes the actions (the box -> agent edges reach the agents' latents)."""
    torch.manual_seed(0)
    config = make_config("box_clustering", overrides=TINY_BOXES + ["policy.num_hops=2"])
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    env, policy = trainer.env, trainer.policy
    assert policy.agent_type == "agent"
    assert policy.action_mean(env.observe()).shape == (env.num_envs * env.num_agents, 2)
    env.set_state(positions=torch.full((3, 3, 2), 6.0), box_positions=torch.tensor([[[6.5, 6.0]] * 4] * 3))
    a = policy.action_mean(env.observe())
    env.set_state(box_positions=torch.tensor([[[6.0, 6.5]] * 4] * 3))
    b = policy.action_mean(env.observe())
    assert not torch.allclose(a, b)


def _train(config, out) -> dict:
    torch.set_num_threads(1)
    Trainer(config, str(out), log=lambda s: None).run()
    return load_checkpoint(str(out / "checkpoint.pt"))


def test_same_seed_same_numbers_other_seed_others(tmp_path) -> None:
    config = make_config("box_clustering", overrides=TINY_BOXES + ["train.num_iterations=2", "train.eval_every=0"])
    a, b = _train(config, tmp_path / "a"), _train(config, tmp_path / "b")
    for name, tensor in a["model"].items():
        assert torch.equal(tensor, b["model"][name]), name
    other = make_config(
        "box_clustering", overrides=TINY_BOXES + ["train.num_iterations=2", "train.eval_every=0", "train.seed=2"]
    )
    c = _train(other, tmp_path / "c")
    assert any(not torch.equal(t, c["model"][k]) for k, t in a["model"].items())


def _stopped_after_checkpoint_2(config, out, monkeypatch) -> None:
    """Train ``config`` in ``out`` until the checkpoint of iteration 2 is written, then stop (as a kill would)."""
    save = Trainer.save

    def save_then_die(self: Trainer) -> None:
        save(self)
        if self.iteration == 2:
            raise _Killed

    monkeypatch.setattr(Trainer, "save", save_then_die)
    with pytest.raises(_Killed):
        Trainer(config, str(out), log=lambda s: None).run()
    monkeypatch.setattr(Trainer, "save", save)


class _Killed(Exception):
    pass


def test_resume_across_episodes_is_bit_identical(tmp_path, monkeypatch) -> None:
    """Episodes running across iterations (the box state is checkpointed): stopped after the checkpoint
    of iteration 2, mid-episode, and resumed by a fresh Trainer, the run ends as an uninterrupted one."""
    overrides = TINY_BOXES + ["train.reset_each_iteration=false", "ppo.num_steps=4", "train.eval_every=0"]
    config = make_config("box_clustering", overrides=overrides)
    a = _train(config, tmp_path / "straight")
    _stopped_after_checkpoint_2(config, tmp_path / "killed", monkeypatch)
    state = load_checkpoint(str(tmp_path / "killed" / "checkpoint.pt"))
    assert state["env_state"]["kind"] == "get_state" and bool((state["env_state"]["state"]["elapsed"] > 0).any())
    b = _train(config, tmp_path / "killed")
    assert a["iteration"] == b["iteration"] == 4
    for name, tensor in a["model"].items():
        assert torch.equal(tensor, b["model"][name]), name
    ea, eb = a["env_state"]["state"], b["env_state"]["state"]
    assert torch.equal(ea["box_positions"], eb["box_positions"])


AGENT_REWARDS = ["env.options.agent_rewards=true", "env.options.progress_coef=5.0", 'policy.value_mode="node"']


def test_agent_rewards_train_resume_bit_identical_and_change_the_update(tmp_path, monkeypatch) -> None:
    """ppo.agent_rewards: GAE on info["agent_reward"] [B, N] (difference rewards); one reward scaler
    stream per agent, checkpointed, so a resumed run ends as an uninterrupted one; other numbers than
    the shared reward's."""
    overrides = (
        TINY_BOXES + AGENT_REWARDS + ["train.reset_each_iteration=false", "ppo.num_steps=4", "train.eval_every=0"]
    )
    shared = _train(make_config("box_clustering", overrides=overrides), tmp_path / "shared")
    config = make_config("box_clustering", overrides=overrides + ["ppo.agent_rewards=true"])
    a = _train(config, tmp_path / "straight")
    assert a["reward_scaler"]["returns"].shape == (3 * 3,)
    assert any(not torch.equal(t, shared["model"][k]) for k, t in a["model"].items())
    _stopped_after_checkpoint_2(config, tmp_path / "killed", monkeypatch)
    b = _train(config, tmp_path / "killed")
    for name, tensor in a["model"].items():
        assert torch.equal(tensor, b["model"][name]), name


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["ppo.agent_rewards=true", "env.options.agent_rewards=true"], "value_mode"),  # the preset's: mean
        (["ppo.agent_rewards=true", 'policy.value_mode="node"'], "env.options.agent_rewards"),
    ],
)
def test_agent_rewards_need_node_values_and_the_envs_rewards(tmp_path, overrides, message) -> None:
    config = make_config("box_clustering", overrides=TINY_BOXES + overrides)
    with pytest.raises(ConfigError, match=message) as e:
        Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    assert "\n" not in str(e.value)
    assert not (tmp_path / "run").exists()
