"""Config: TOML round trip, presets, --set overrides, validation errors that name the key."""

from __future__ import annotations

import tomllib

import pytest

from ppo.config import (
    Config,
    ConfigError,
    PPOConfig,
    apply_overrides,
    config_to_toml,
    load_config,
    make_config,
    save_config,
)


def test_toml_round_trip(tmp_path) -> None:
    config = make_config(
        "rendezvous",
        overrides=[
            "ppo.learning_rate=1e-3",
            "policy.actor_hidden_sizes=[32, 8]",
            "env.options.max_speed=0.3",
            "train.stop_metric=final_mean_pairwise_distance",
            'env.options.culling="knn"',
            "env.options.k=3",
        ],
    )
    path = tmp_path / "c.toml"
    save_config(config, str(path))
    assert load_config(str(path)) == config
    assert Config.from_dict(tomllib.loads(config_to_toml(config, comments=False))) == config
    assert config.policy.actor_hidden_sizes == (32, 8)
    assert config.env.options == {
        "world_size": 12.0,
        "max_steps": 24,
        "torus": True,
        "max_speed": 0.3,
        "culling": "knn",
        "k": 3,
    }


def test_defaults_are_documented() -> None:
    text = config_to_toml(Config())
    for line in text.splitlines():
        if " = " in line and not line.startswith("#"):
            key = line.split(" = ")[0]
            previous = text.splitlines()[text.splitlines().index(line) - 1]
            assert previous.startswith("# ") and "default" in previous, key


def test_file_then_overrides(tmp_path) -> None:
    path = tmp_path / "f.toml"
    path.write_text("[ppo]\nupdate_epochs = 3\n[env]\nnum_envs = 8\n")
    config = make_config("rendezvous", str(path), ["ppo.update_epochs=5"])
    assert config.ppo.update_epochs == 5 and config.env.num_envs == 8 and config.env.task == "rendezvous"
    assert make_config(None, str(path)).env.num_envs == 8


@pytest.mark.parametrize(
    "overrides,message",
    [
        (["ppo.nope=1"], "ppo.nope: unknown key"),
        (["nope.x=1"], "nope.x: unknown section"),
        (["ppo.clip_coef=-0.1"], "ppo.clip_coef: expected a value > 0"),
        (["ppo.gamma=1.5"], "ppo.gamma: expected a value <= 1"),
        (["ppo.num_steps=2.5"], "ppo.num_steps: expected an int"),
        (["ppo.max_minibatch_agents=-1"], "ppo.max_minibatch_agents: expected a value >= 0"),
        (["eval.max_batch_agents=1.5"], "eval.max_batch_agents: expected an int"),
        (["ppo.num_steps=true"], "ppo.num_steps: expected an int"),
        (["ppo.norm_adv=1"], "ppo.norm_adv: expected a bool"),
        (["policy.value_mode=sum"], "policy.value_mode: expected one of"),
        (["policy.reducer=softmax"], "policy.reducer: expected one of .*'attention'"),
        (["policy.actor_hidden_sizes=[0]"], "policy.actor_hidden_sizes: expected positive ints"),
        (["ppo.learning_rate"], "expected key=value"),
        (["ppo.a.b=1"], "only env.options takes deeper keys"),
    ],
)
def test_validation_errors_name_the_key(overrides, message) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
        make_config("rendezvous", overrides=overrides)
    assert issubclass(ConfigError, ValueError)


def test_direct_construction_is_validated_too() -> None:
    with pytest.raises(ConfigError, match="ppo.update_epochs"):
        PPOConfig(update_epochs=0)
    assert PPOConfig(learning_rate=1).learning_rate == 1.0  # ints are fine for floats


def test_bad_toml_and_task_mismatch(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[ppo\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(str(bad))
    other = tmp_path / "other.toml"
    other.write_text('[env]\ntask = "pursuit"\n')
    with pytest.raises(ConfigError, match="env.task"):
        make_config("rendezvous", str(other))


def test_overrides_parse_toml_values_and_bare_strings() -> None:
    d = apply_overrides({}, ["train.stop_metric=final_caught", "ppo.gamma=0.9", "env.options.torus=false"])
    assert d == {"train": {"stop_metric": "final_caught"}, "ppo": {"gamma": 0.9}, "env": {"options": {"torus": False}}}
