"""The trainer's speed levers: the optimizations that must not change a number do not, and the bench
that measures the levers runs (bench/bench_ppo.py, in-process, at tiny sizes)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch
from test_ppo_train import TINY

import ppo.train as ppo_train
from ppo.config import make_config
from ppo.train import Trainer

ROOT = Path(__file__).resolve().parents[1]


def _train(tmp_path, name: str, extra: tuple = ()) -> Trainer:
    torch.set_num_threads(1)
    config = make_config("rendezvous", overrides=TINY + ["train.num_iterations=3", *extra])
    trainer = Trainer(config, str(tmp_path / name), log=lambda s: None)
    trainer.run()
    return trainer


_ADAM = torch.optim.Adam


def _loop_adam(params, **kwargs):
    """torch's Adam with its per-parameter loop (the CPU default before the trainer asked for foreach)."""
    return _ADAM(params, **{**kwargs, "foreach": False})


def test_foreach_adam_gives_the_numbers_of_the_per_parameter_loop(tmp_path, monkeypatch) -> None:
    fast = _train(tmp_path, "foreach")
    assert fast.optimizer.defaults["foreach"] is True
    monkeypatch.setattr(torch.optim, "Adam", _loop_adam)
    loop = _train(tmp_path, "loop")
    assert loop.optimizer.defaults["foreach"] is False
    for (name, a), b in zip(fast.policy.state_dict().items(), loop.policy.state_dict().values()):
        assert torch.equal(a, b), name


def test_update_statistics_are_the_means_over_minibatches(tmp_path, monkeypatch) -> None:
    """The diagnostics, kept as tensors until the end of the update, are the plain means of the
    per-minibatch values (as the Python float sums they replace)."""
    config = make_config("rendezvous", overrides=TINY)
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    seen: dict[str, list[float]] = {}
    loss_fn, clip = ppo_train.ppo_loss, torch.nn.utils.clip_grad_norm_

    def recording_loss(*args, **kwargs):
        loss, stats = loss_fn(*args, **kwargs)
        for k, v in stats.items():
            seen.setdefault(k, []).append(float(v))
        return loss, stats

    def recording_clip(*args, **kwargs):
        norm = clip(*args, **kwargs)
        seen.setdefault("grad_norm", []).append(float(norm))
        return norm

    monkeypatch.setattr(ppo_train, "ppo_loss", recording_loss)
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", recording_clip)
    out = trainer.update(trainer.rollout(1))
    count = config.ppo.update_epochs * config.ppo.num_minibatches
    assert out["epochs"] == config.ppo.update_epochs
    for key, values in seen.items():
        assert len(values) == count
        assert out[key] == sum(values) / count, key


def test_rollout_computes_no_value_it_does_not_use(tmp_path) -> None:
    """With every episode ending at the last step, V(o_T) would be replaced by V(final_obs): it is not
    computed, and the successor values are V(o_{t+1}) inside the episodes and V(final_obs) at their end."""
    config = make_config("rendezvous", overrides=TINY)
    trainer = Trainer(config, str(tmp_path / "run"), log=lambda s: None)
    outputs = []
    value = trainer.policy.value

    def recording_value(graph):
        outputs.append(value(graph))
        return outputs[-1]

    trainer.policy.value = recording_value
    data = trainer.rollout(1)
    assert bool(data["dones"][-1].all()) and not bool(data["dones"][:-1].any())
    assert len(outputs) == 1  # V(final_obs) of the last step only
    assert torch.equal(data["next_values"][:-1], data["values"][1:])
    assert torch.equal(data["next_values"][-1], outputs[0].view(data["values"][-1].shape))


def _bench():
    spec = importlib.util.spec_from_file_location("bench_ppo", ROOT / "bench" / "bench_ppo.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: bench overrides for a tiny, quick run of the real rendezvous env
TINY_BENCH = [
    "--envs",
    "2",
    "--set",
    "env.num_agents=3",
    "--set",
    "policy.latent_size=4",
    "--set",
    "policy.actor_hidden_sizes=[4]",
    "--set",
    "policy.critic_hidden_sizes=[4]",
    "--set",
    "ppo.update_epochs=1",
    "--set",
    "ppo.num_minibatches=2",
    "--in-process",
]


def test_bench_speed_table_has_every_lever_column(capsys) -> None:
    _bench().main(["--rows", "thesis", "share_gnn", "--agents", "3", "--iterations", "2", "--rounds", "1"] + TINY_BENCH)
    out = capsys.readouterr().out
    assert "| lever | rollout s | update s | bare s | update / bare |" in out and "peak RSS MB" in out
    rows = [line.split(" | ") for line in out.splitlines() if line.startswith(("| thesis", "| share_gnn"))]
    assert len(rows) == 2 and rows[0][6] == "1.00"  # the thesis row is its own baseline
    assert all(float(r[4]) > 0 and float(r[7].replace(",", "")) > 100 for r in rows)  # ratio, RSS in MB


def test_bench_solve_table_reports_each_seed(capsys) -> None:
    bench = _bench()
    bench.main(
        ["--solve", "--rows", "share_gnn", "--seeds", "1", "2", "--set", "train.num_iterations=2", "--eval-every", "1"]
        + TINY_BENCH
    )
    out = capsys.readouterr().out
    assert "| lever | seed 1: circle / random, iteration (s) | seed 2: circle / random, iteration (s) |" in out
    assert "| share_gnn |" in out
    rows = [
        {"iteration": 1, "eval_final_mean_pairwise_distance": 0.5, "eval_random_solved_rate": 0.0},
        {"iteration": 2},
        {"iteration": 3, "eval_final_mean_pairwise_distance": 0.01, "eval_random_solved_rate": 0.5},
        {"iteration": 4, "eval_final_mean_pairwise_distance": 0.03, "eval_random_solved_rate": 0.95},
    ]
    assert bench.first_solved(rows, 0.02)["iteration"] == 3
    assert bench.first_solved(rows, 0.9, "random_solved_rate", below=False)["iteration"] == 4
    assert bench.first_solved(rows, 0.99, "random_solved_rate", below=False) is None


def test_bench_rejects_a_bad_override(capsys) -> None:
    with pytest.raises(SystemExit):
        _bench().main(["--rows", "thesis", "--set", "ppo.update_epochs=0", "--in-process"])
    assert "ppo.update_epochs" in capsys.readouterr().err


def test_a_run_stopped_when_solved_is_complete_on_rerun(tmp_path) -> None:
    """The early stop (``train.stop_metric``, on in the rendezvous preset) ends the run: rerunning it
    reports it complete, unless the stop is switched off (then it goes on to num_iterations)."""
    stop = TINY + [
        "train.eval_every=1",
        "train.stop_metric=final_mean_pairwise_distance",
        "train.stop_below=true",
        "train.stop_threshold=10.0",
    ]
    logs: list[str] = []
    first = Trainer(make_config("rendezvous", overrides=stop), str(tmp_path), log=logs.append)
    first.run()
    assert first.iteration == 1 and "stopping" in logs[-1]
    again = Trainer(make_config("rendezvous", overrides=stop), str(tmp_path), log=logs.append)
    again.run()
    assert again.iteration == 1 and "already complete" in logs[-1]
    on = Trainer(make_config("rendezvous", overrides=stop + ['train.stop_metric=""']), str(tmp_path), log=logs.append)
    on.run()
    assert on.iteration == 6


def test_the_thesis_settings_stay_reachable(tmp_path) -> None:
    """experiments/configs/rendezvous-thesis.toml pins the thesis reproduction's settings (today the
    preset's), and the chapter-6 rendezvous specs use it."""
    from ppo.config import config_diff
    from ppo.sweeps import expand_spec, load_spec

    thesis_file = str(ROOT / "experiments" / "configs" / "rendezvous-thesis.toml")
    preset, thesis = make_config("rendezvous"), make_config("rendezvous", thesis_file)
    assert (
        preset.policy.share_gnn,
        preset.ppo.normalize_value,
        preset.train.stop_metric,
        preset.train.stop_below,
        preset.train.stop_threshold,
    ) == (True, True, "random_solved_rate", False, 0.9)
    assert (
        thesis.policy.share_gnn,
        thesis.ppo.update_epochs,
        thesis.ppo.num_minibatches,
        thesis.ppo.normalize_value,
        thesis.train.eval_every,
        thesis.train.stop_metric,
    ) == (False, 4, 4, False, 10, "")
    assert config_diff(preset, thesis) == [
        "policy.share_gnn",
        "ppo.normalize_value",
        "ppo.update_epochs",
        "train.eval_every",
        "train.stop_below",
        "train.stop_metric",
        "train.stop_threshold",
    ]
    for name in ("6.1-rendezvous-hops-latent", "6.2-rendezvous-ablation-agents", "6.4-rendezvous-culling-hops"):
        spec = load_spec(str(ROOT / "experiments" / f"{name}.toml"))
        for plan in expand_spec(spec, out=str(tmp_path / name)):
            assert not plan.config.policy.share_gnn and plan.config.train.stop_metric == "", name


def test_normalized_values_feed_gae_in_return_units_and_resume_bit_identically(tmp_path, monkeypatch) -> None:
    """``ppo.normalize_value``: the rollout stores de-normalized values (the critic's outputs times the
    running std plus mean), the statistics follow the returns, and a resumed run ends bit-identical."""
    on = TINY + ["ppo.normalize_value=true", "train.num_iterations=4"]
    trainer = Trainer(make_config("rendezvous", overrides=on), str(tmp_path / "check"), log=lambda s: None)
    trainer.update(trainer.rollout(1))  # the statistics now hold the first returns
    norm = trainer.value_normalizer
    assert float(norm.rms.mean) < 0 and norm.rms.count > 1  # rendezvous returns are negative
    outputs = []
    value = trainer.policy.value

    def recording_value(graph):
        outputs.append(value(graph))
        return outputs[-1]

    trainer.policy.value = recording_value
    data = trainer.rollout(2)
    std = torch.sqrt(norm.rms.var + trainer.config.ppo.norm_epsilon).float()
    torch.testing.assert_close(data["next_values"][-1], outputs[-1] * std + norm.rms.mean.float())

    straight = Trainer(make_config("rendezvous", overrides=on), str(tmp_path / "straight"), log=lambda s: None)
    straight.run()
    save = Trainer.save

    def save_then_stop(self: Trainer) -> None:
        save(self)
        if self.iteration == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "save", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        Trainer(make_config("rendezvous", overrides=on), str(tmp_path / "resumed"), log=lambda s: None).run()
    monkeypatch.setattr(Trainer, "save", save)
    resumed = Trainer(make_config("rendezvous", overrides=on), str(tmp_path / "resumed"), log=lambda s: None)
    resumed.run()
    assert resumed.resumed and resumed.iteration == straight.iteration == 4
    for (name, a), b in zip(straight.policy.state_dict().items(), resumed.policy.state_dict().values()):
        assert torch.equal(a, b), name
    assert torch.equal(straight.value_normalizer.rms.mean, resumed.value_normalizer.rms.mean)
    assert torch.equal(straight.value_normalizer.rms.var, resumed.value_normalizer.rms.var)
