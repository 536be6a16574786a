"""Devices: train.device, no tensor created without a device, checkpoints across devices, policy.compile.

The CPU suite cannot run CUDA, so it catches the usual CUDA bug -- a tensor created without a
device, which lands on the CPU next to CUDA tensors -- with the meta device: inside
``with torch.device("meta")`` (what ``torch.set_default_device("meta")`` installs, undone at the end
of the block) every factory call without an explicit device makes a meta tensor, which holds no
data, while the trainer's own device stays "cpu". Mixing it with a real tensor, or reading a number
from it, raises; and where torch lets it through silently, the numbers no longer equal those of the
same run outside the block. The CUDA tests at the end skip without a GPU.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest
import torch
from test_ppo_fake_env import make as fake_make
from test_ppo_train import FAKE_TINY, TINY, TINY_PURSUIT

import graphblocks.utils
import ppo.checkpoint as ppo_checkpoint
import ppo.train as ppo_train
from ppo.checkpoint import load_checkpoint, save_checkpoint
from ppo.cli import main as cli_main
from ppo.config import ConfigError, PolicyConfig, make_config
from ppo.policy import GNNActorCritic
from ppo.train import Trainer, generator_seed, load_run, reset_seed, resolve_device

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")

#: (task, overrides): homogeneous graphs with per-agent values and kNN culling (graphs of equal sizes:
#: the block gathers of the GraphStore); radius culling (graphs of different sizes: its generic gathers);
#: heterogeneous graphs whose episodes run across iterations (the env state goes into the checkpoint).
RUNS = {
    "rendezvous-knn-node-values": (
        "rendezvous",
        TINY + ['env.options.culling="knn"', "env.options.k=1", 'policy.value_mode="node"'],
    ),
    "rendezvous-radius": ("rendezvous", TINY + ['env.options.culling="radius"', "env.options.radius=5.0"]),
    "pursuit-across-iterations": ("pursuit", TINY_PURSUIT),
}


def one_iteration(task: str, overrides: list[str], run_dir: str) -> tuple[Trainer, dict, Trainer]:
    """Build a trainer, roll out, update, evaluate, checkpoint, and resume a second trainer from it."""
    config = make_config(task, overrides=overrides)
    trainer = Trainer(config, run_dir, log=lambda _: None)
    trainer.update(trainer.rollout(1))
    trainer.iteration = 1
    metrics = trainer.evaluate()
    trainer.save()
    resumed = Trainer(config, run_dir, log=lambda _: None)
    assert resumed.try_resume()
    return trainer, metrics, resumed


def same_metrics(metrics: dict) -> object:
    """Compares equal to metrics with exactly these values (NaN equal to NaN: no catch, no capture time)."""
    return pytest.approx(metrics, rel=0, abs=0, nan_ok=True)


def assert_same_learning_state(a: Trainer, b: Trainer) -> None:
    for (name, x), y in zip(a.policy.state_dict().items(), b.policy.state_dict().values()):
        assert y.device == x.device and torch.equal(x, y), name
    for field, rms in a.obs_normalizer.stats.items():
        assert torch.equal(rms.mean, b.obs_normalizer.stats[field].mean), field
        assert torch.equal(rms.var, b.obs_normalizer.stats[field].var), field
    assert torch.equal(a.reward_scaler.returns, b.reward_scaler.returns)
    assert torch.equal(a.generator.get_state(), b.generator.get_state())


# ----------------------------------------------------------------------------- no tensor without a device


@pytest.mark.parametrize("run", RUNS)
def test_no_tensor_is_created_without_a_device(tmp_path, run) -> None:
    task, overrides = RUNS[run]
    reference, reference_metrics, _ = one_iteration(task, overrides, str(tmp_path / "plain"))
    with torch.device("meta"):
        # Self-check: here a constructor without a device makes a meta tensor, and using it fails.
        # A stray `torch.zeros(3)` in ppo or swarm fails the same way (see the next test).
        stray = torch.zeros(3)
        assert stray.is_meta
        with pytest.raises(RuntimeError):
            float(stray.sum())
        with pytest.raises(RuntimeError):
            torch.ones(3, device="cpu") + stray
        trainer, metrics, resumed = one_iteration(task, overrides, str(tmp_path / "meta"))
    assert trainer.device == torch.device("cpu")
    # The same numbers as outside the meta block: nothing went to meta silently.
    assert_same_learning_state(reference, trainer)
    assert metrics == same_metrics(reference_metrics)
    assert_same_learning_state(trainer, resumed)


def test_the_meta_check_catches_a_stray_constructor(tmp_path, monkeypatch) -> None:
    def segment_rows_with_a_stray_arange(starts, counts):  # segment_rows as it was before devices
        new_offsets = torch.cumsum(counts, 0) - counts
        total = int(counts.sum())
        segment = torch.repeat_interleave(
            torch.arange(counts.shape[0], device=counts.device), counts, output_size=total
        )
        stray = torch.arange(total)  # no device
        return starts.index_select(0, segment) + stray - new_offsets.index_select(0, segment), segment, new_offsets

    monkeypatch.setattr(graphblocks.utils, "segment_rows", segment_rows_with_a_stray_arange)  # GraphStore's path
    task, overrides = RUNS["rendezvous-radius"]
    one_iteration(task, overrides, str(tmp_path / "plain"))  # harmless outside the meta block
    with torch.device("meta"), pytest.raises(RuntimeError, match="meta"):
        one_iteration(task, overrides, str(tmp_path / "meta"))


#: torch functions that make a new tensor (or generator) on the default device unless told otherwise.
FACTORIES = {
    "arange",
    "as_tensor",
    "asarray",
    "empty",
    "empty_strided",
    "eye",
    "full",
    "Generator",
    "linspace",
    "logspace",
    "normal",
    "ones",
    "rand",
    "randint",
    "randn",
    "randperm",
    "scalar_tensor",
    "tensor",
    "zeros",
}


def test_every_factory_call_in_ppo_and_swarm_names_its_device() -> None:
    # The static half of the check: it also covers paths the runs above do not take (the cell-list
    # radius culling, the gymnasium and PettingZoo adapters). `*_like` and `Tensor.new_*` follow their
    # argument's device and need no keyword.
    root = Path(__file__).resolve().parents[1]
    missing = []
    for path in sorted([*root.glob("ppo/*.py"), *root.glob("swarm/*.py")]):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in FACTORIES
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "torch"
                and not any(k.arg == "device" for k in node.keywords)
            ):
                missing.append(f"{path.relative_to(root)}:{node.lineno}: torch.{node.func.attr}(...) without device=")
    assert not missing, "\n".join(missing)


# ----------------------------------------------------------------------------- train.device


def test_train_device_is_validated_and_resolved(tmp_path, monkeypatch) -> None:
    with pytest.raises(ConfigError, match="^train.device: expected one of"):
        make_config("rendezvous", overrides=["train.device=tpu"])
    assert resolve_device(make_config("rendezvous")) == torch.device("cpu")  # the default
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device(make_config("rendezvous", overrides=["train.device=auto"])) == torch.device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device(make_config("rendezvous", overrides=["train.device=auto"])) == torch.device("cpu")

    # cuda without CUDA: a one-line ConfigError before any run directory is written
    run = tmp_path / "run"
    with pytest.raises(ConfigError, match="^train.device: 'cuda' was asked for"):
        Trainer(make_config("rendezvous", overrides=TINY + ["train.device=cuda"]), str(run))
    assert not run.exists()
    assert cli_main(["train", "rendezvous", "--out", str(run), "--set", "train.device=cuda"]) == 1
    assert not run.exists()


def test_env_device_comes_from_train_device(tmp_path) -> None:
    seen = {}

    def factory(*args, **kwargs):
        seen.update(kwargs)
        return fake_make(*args, **kwargs)

    Trainer(make_config("rendezvous", overrides=FAKE_TINY), str(tmp_path / "a"), env_factory=factory)
    assert seen["device"] == "cpu"
    trainer = Trainer(make_config("rendezvous", overrides=TINY + ['env.options.device="cpu"']), str(tmp_path / "b"))
    assert trainer.env.device == torch.device("cpu")  # repeating train.device is fine
    for device, message in (
        ('"meta"', "contradicts train.device"),
        ('"cuda:1"', "contradicts train.device"),
        ('"gpu!"', "expected a device name"),
    ):
        with pytest.raises(ConfigError, match=f"^env.options.device: .*{message}"):
            Trainer(make_config("rendezvous", overrides=TINY + [f"env.options.device={device}"]), str(tmp_path / "c"))


# ----------------------------------------------------------------------------- checkpoints


def test_checkpoints_honour_map_location(tmp_path, monkeypatch) -> None:
    config = make_config("rendezvous", overrides=FAKE_TINY)
    trainer = Trainer(config, str(tmp_path), env_factory=fake_make)
    trainer.update(trainer.rollout(1))
    trainer.save()
    state = load_checkpoint(str(tmp_path / "checkpoint.pt"), map_location="meta")
    assert state["device"] == "cpu"
    assert all(t.is_meta for t in state["model"].values())
    assert all(t.is_meta for s in state["optimizer"]["state"].values() for t in s.values())
    assert all(s["mean"].is_meta for s in state["obs_normalizer"].values())
    assert state["reward_scaler"]["returns"].is_meta and state["rng"]["generator"].is_meta

    # resume loads straight onto the trainer's device
    calls = []

    def recording_load(path, map_location="cpu"):
        calls.append(map_location)
        return load_checkpoint(path, map_location)

    monkeypatch.setattr(ppo_checkpoint, "load_checkpoint", recording_load)
    resumed = Trainer(config, str(tmp_path), env_factory=fake_make)
    assert resumed.try_resume() and calls == [torch.device("cpu")]
    assert_same_learning_state(trainer, resumed)


@pytest.mark.parametrize("run", ["pursuit-across-iterations", "fake-rendezvous-across-iterations"])
def test_a_checkpoint_from_another_device_type_resumes_with_reseeded_generators(tmp_path, run) -> None:
    # Generator states of one device type do not fit another's generators (a CPU state is 5056
    # bytes, a CUDA one 16): a CPU checkpoint relabelled as a CUDA one takes that path on the CPU.
    if run == "pursuit-across-iterations":
        task, overrides, factory = *RUNS[run], None  # swarm env: get_state / load_state
    else:
        task, overrides, factory = "rendezvous", FAKE_TINY + ["train.reset_each_iteration=false"], fake_make  # fields
    config = make_config(task, overrides=overrides)
    trainer = Trainer(config, str(tmp_path), env_factory=factory)
    trainer.update(trainer.rollout(1))
    trainer.iteration = 1
    state = trainer.state_dict()
    state["device"] = "cuda:0"
    save_checkpoint(str(tmp_path / "checkpoint.pt"), state)
    resumed = Trainer(config, str(tmp_path), env_factory=factory)
    with pytest.warns(UserWarning, match="reseeded"):
        assert resumed.try_resume()
    seeded = lambda seed: torch.Generator().manual_seed(seed).get_state()  # noqa: E731
    assert torch.equal(resumed.generator.get_state(), seeded(generator_seed(config.train.seed, 1)))
    assert torch.equal(resumed.env.generator.get_state(), seeded(reset_seed(config.train.seed, 1)))
    assert torch.equal(resumed.env.positions, trainer.env.positions)  # the rest of the env state is restored
    for (name, x), y in zip(trainer.policy.state_dict().items(), resumed.policy.state_dict().values()):
        assert torch.equal(x, y), name
    resumed.update(resumed.rollout(2))  # and it trains on


def test_a_run_evaluates_on_another_device(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(ppo_train, "_swarm_make", fake_make)
    config = make_config("rendezvous", overrides=FAKE_TINY)
    trainer = Trainer(config, str(tmp_path), env_factory=fake_make)
    trainer.save()
    state = load_checkpoint(str(tmp_path / "checkpoint.pt"))
    state["config"]["train"]["device"] = "cuda"  # as if trained on a GPU machine
    save_checkpoint(str(tmp_path / "checkpoint.pt"), state)
    with pytest.raises(ConfigError, match="^train.device: 'cuda'"):
        load_run(str(tmp_path), env_factory=fake_make)
    loaded = load_run(str(tmp_path), env_factory=fake_make, device="cpu")
    assert loaded.device == torch.device("cpu") and loaded.evaluate() == same_metrics(trainer.evaluate())
    assert cli_main(["evaluate", str(tmp_path), "--device", "cpu", "--episodes", "2"]) == 0


# ----------------------------------------------------------------------------- policy.compile


def test_policy_compile_keeps_the_numbers_and_the_checkpoint_format(monkeypatch) -> None:
    # inductor takes about a minute to compile the trunks on this machine: the eager backend still
    # traces them with dynamo, which is what the option adds (graphblocks' own tests run inductor).
    compile_module = torch.nn.Module.compile
    compiled = []

    def eager_compile(self, *args, **kwargs):
        compiled.append(type(self).__name__)
        compile_module(self, backend="eager")

    monkeypatch.setattr(torch.nn.Module, "compile", eager_compile)
    torch._dynamo.reset()
    obs = fake_make("rendezvous", num_envs=2, num_agents=3).reset(seed=0)
    torch.manual_seed(0)
    plain = GNNActorCritic(obs, 2, PolicyConfig(latent_size=4))
    torch.manual_seed(0)
    fast = GNNActorCritic(obs, 2, PolicyConfig(latent_size=4, compile=True))
    assert compiled == ["GraphTrunk", "GraphTrunk"]
    assert list(fast.state_dict()) == list(plain.state_dict())  # checkpoints do not depend on compile
    fast.load_state_dict(plain.state_dict())
    for x, y in zip(plain.mean_and_value(obs), fast.mean_and_value(obs)):
        # up to float rounding: compiled code on one thread takes graphblocks' generic path (gb.fast_paths)
        torch.testing.assert_close(x, y)


# ----------------------------------------------------------------------------- CUDA (skipped without a GPU)


@CUDA
@pytest.mark.parametrize("run", RUNS)
def test_cuda_run_keeps_everything_on_the_gpu(tmp_path, run) -> None:
    task, overrides = RUNS[run]
    with torch.device("meta"):  # no tensor without a device on the CUDA path either
        trainer, metrics, resumed = one_iteration(task, overrides + ["train.device=cuda"], str(tmp_path))
    assert trainer.device.type == "cuda" and trainer.env.device.type == "cuda"
    assert trainer.generator.device.type == "cuda"
    assert all(p.is_cuda for p in trainer.policy.parameters())
    assert all(rms.mean.is_cuda for rms in trainer.obs_normalizer.stats.values())
    assert trainer.reward_scaler.returns.is_cuda and trainer.episode_returns.is_cuda
    assert math.isfinite(metrics["mean_return"])
    assert_same_learning_state(trainer, resumed)  # a CUDA run resumes bit-identically on CUDA


@CUDA
def test_cuda_checkpoint_round_trip(tmp_path) -> None:
    task, overrides = RUNS["pursuit-across-iterations"]
    cpu = Trainer(make_config(task, overrides=overrides), str(tmp_path), log=lambda _: None)
    cpu.update(cpu.rollout(1))
    cpu.iteration = 1
    cpu.save()
    # a CPU checkpoint resumes on CUDA (train.device may change on resume), reseeding the generators
    gpu = Trainer(make_config(task, overrides=overrides + ["train.device=cuda"]), str(tmp_path), log=lambda _: None)
    with pytest.warns(UserWarning, match="reseeded"):
        assert gpu.try_resume()
    for (name, x), y in zip(cpu.policy.state_dict().items(), gpu.policy.state_dict().values()):
        assert y.is_cuda and torch.equal(x, y.cpu()), name
    gpu.update(gpu.rollout(2))
    gpu.iteration = 2
    gpu.save()
    state = load_checkpoint(str(tmp_path / "checkpoint.pt"))  # map_location="cpu" by default
    assert state["device"].startswith("cuda") and all(not t.is_cuda for t in state["model"].values())
    # the CUDA checkpoint evaluates on the CPU and resumes on CUDA
    on_cpu = load_run(str(tmp_path), device="cpu")
    assert on_cpu.device.type == "cpu" and all(not p.is_cuda for p in on_cpu.policy.parameters())
    assert set(on_cpu.evaluate()) == set(gpu.evaluate())
    again = Trainer(make_config(task, overrides=overrides + ["train.device=cuda"]), str(tmp_path), log=lambda _: None)
    assert again.try_resume()
    assert_same_learning_state(gpu, again)


@CUDA
def test_cuda_sampled_evaluation_is_seeded(tmp_path) -> None:
    config = make_config("rendezvous", overrides=TINY + ["train.device=cuda", "eval.deterministic=false"])
    trainer = Trainer(config, str(tmp_path), log=lambda _: None)
    a, b = trainer.evaluate(), trainer.evaluate()
    assert a == same_metrics(b)  # the sampled evaluation is seeded (eval.seed) on the GPU too
