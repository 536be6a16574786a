"""Teams with their own policies (ppo.teams): config, training, checkpoint/resume, evaluation pitting."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from test_ppo_train import kill_after_first_checkpoint

from ppo.checkpoint import load_checkpoint
from ppo.cli import main as cli_main
from ppo.config import Config, ConfigError, config_diff, config_to_toml, load_config, make_config
from ppo.teams import TeamTrainer, pit
from ppo.train import Trainer, load_run

ROOT = Path(__file__).resolve().parents[1]

#: A tiny pursuit run, episodes across iterations (the env state is checkpointed): 4 worlds x 3 agents.
TINY = [
    "env.num_envs=4",
    "env.num_agents=3",
    "env.options.max_steps=5",
    "ppo.num_steps=3",
    "policy.latent_size=4",
    "policy.actor_hidden_sizes=[4]",
    "policy.critic_hidden_sizes=[4]",
    "ppo.update_epochs=2",
    "ppo.num_minibatches=2",
    "train.num_iterations=6",
    "train.checkpoint_every=2",
    "train.eval_every=3",
    "train.reset_each_iteration=false",
    "train.num_threads=1",
    "train.progress=false",
    "train.plots=false",
    "train.tensorboard=false",
    "eval.episodes=3",
]
#: Learned pursuers against a learned evader, with the voronoi evader as the evaders' scripted stand-in.
TEAMS = [
    "env.options.evader_policy=external",
    "teams.pursuers.node_type=agent",
    "teams.evaders.node_type=evader",
    "teams.evaders.ppo.learning_rate=3e-3",
    "teams.evaders.policy.latent_size=6",
    "teams.evaders.scripted.evader_policy=voronoi",
    "teams.evaders.scripted.evader_edges=true",
]


def _config(*extra: str, task: str = "pursuit") -> Config:
    return make_config(task, overrides=TINY + list(extra))


def _quiet(config: Config, run_dir: Path) -> Trainer:
    return Trainer(config, str(run_dir), log=lambda s: None)


# ----------------------------------------------------------------------------- config


def test_teams_config_round_trips_and_a_config_without_teams_is_unchanged(tmp_path) -> None:
    plain = _config()
    assert "teams" not in plain.to_dict() and "[teams" not in config_to_toml(plain)
    c = _config(*TEAMS)
    assert list(c.teams) == ["pursuers", "evaders"]
    assert c.teams["evaders"].ppo == {"learning_rate": 3e-3} and c.teams["evaders"].policy == {"latent_size": 6}
    path = tmp_path / "c.toml"
    path.write_text(config_to_toml(c))
    again = load_config(str(path))
    assert again.teams == c.teams and config_diff(c, again) == []
    other = _config(*TEAMS, "teams.evaders.ppo.learning_rate=1e-4")
    assert config_diff(c, other) == ["teams.evaders.ppo"]
    diff = config_diff(plain, c)
    assert diff[0] == "env.options" and "teams.evaders.node_type" in diff and "teams.pursuers.node_type" in diff


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["teams.a.node_type=agent", "teams.b.node_type=agent"], "teams.b.node_type: 'agent' is already the node type"),
        (["teams.a.node_type=agent", "teams.a.ppo.num_steps=8"], "teams.a.ppo.num_steps: the teams share one rollout"),
        (["teams.a.node_type=agent", "teams.a.ppo.clip_coef=-1"], "teams.a.ppo.clip_coef: expected a value > 0"),
        (["teams.a.node_type=agent", "teams.a.policy.latnt=3"], "teams.a.policy.latnt: unknown key"),
        (["teams.a.node_type=agent", "teams.a.policy=3"], "teams.a.policy: expected a table"),
        (["teams.a.nodetype=agent"], "teams.a.nodetype: unknown key"),
        (["teams.a.ppo.learning_rate=1e-3"], "teams.a.node_type: expected the node type"),
        (["teams.a.node_type=agent", "teams.a.scripted=3"], "teams.a.scripted: expected a table"),
        (["teams.a-b.node_type=agent"], "teams.a-b: a team name must be an identifier"),
    ],
)
def test_bad_team_configs_are_one_line_config_errors(overrides, message) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        _config(*overrides)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "overrides, message",
    [
        # a scripted evader acts by itself: an evader team has nothing to act for
        (["teams.p.node_type=agent", "teams.e.node_type=evader"], r"acting node types are \['agent'\]"),
        (
            ["env.options.evader_policy=external", "teams.p.node_type=agent"],
            r"acting node types are \['agent', 'evader'\], the teams act for \['agent'\]",
        ),
        (
            [
                "env.options.evader_policy=external",
                "teams.p.node_type=agent",
                "teams.e.node_type=evader",
                "teams.e.scripted.evader_policy=voronoi",
            ],
            r"teams.e.scripted: the policy for 'agent' was trained on edge types .* evader_edges = true",
        ),
    ],
)
def test_teams_that_do_not_fit_the_env_are_refused_before_the_run_directory(tmp_path, overrides, message) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        _quiet(_config(*overrides), tmp_path / "run")
    assert "\n" not in str(info.value)
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------- training


def _numbers(rows: list[dict]) -> list[dict]:
    timing = {"time", "agent_steps_per_s", "rollout_s", "update_s"}
    return [{k: v for k, v in r.items() if k not in timing} for r in rows]


def _same(a: object, b: object) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def test_one_team_on_the_agents_trains_exactly_like_no_teams(tmp_path) -> None:
    """The team machinery reduces to the single-policy trainer bit for bit (same seed, same metrics)."""
    base = ["train.num_iterations=3", "train.eval_every=1", "env.options.max_steps=3"]
    plain = _quiet(_config(*base, task="rendezvous"), tmp_path / "plain")
    assert type(plain) is Trainer
    plain.run()
    team = _quiet(_config(*base, "teams.swarm.node_type=agent", task="rendezvous"), tmp_path / "team")
    assert isinstance(team, TeamTrainer)
    team.run()
    assert len(plain.rows) == len(team.rows) == 3
    for a, b in zip(_numbers(plain.rows), _numbers(team.rows)):
        for key, value in a.items():
            other = b.get(key, b.get(f"swarm_{key}"))  # the losses carry the team's name
            assert _same(value, other), (a["iteration"], key, value, other)
    for name, tensor in plain.policy.state_dict().items():
        assert torch.equal(tensor, team.policy.state_dict()[name]), name


def test_adversarial_pursuit_trains_both_teams_and_logs_each(tmp_path) -> None:
    trainer = _quiet(_config(*TEAMS), tmp_path / "run")
    assert [t.node_type for t in trainer.teams] == ["agent", "evader"]
    evaders = trainer.team("evader")
    assert evaders.count == 1 and evaders.policy.agent_type == "evader"
    assert evaders.config.ppo.learning_rate == 3e-3 and evaders.config.policy.latent_size == 6
    assert trainer.team("agent").config.policy.latent_size == 4
    before = {t.name: [p.detach().clone() for p in t.policy.parameters()] for t in trainer.teams}
    row = trainer.run()
    for t in trainer.teams:
        assert any(not torch.equal(p, q) for p, q in zip(before[t.name], t.policy.parameters())), t.name
    for key in ("pursuers_policy_loss", "evaders_policy_loss", "evaders_mean_reward", "pursuers_learning_rate"):
        assert math.isfinite(row[key]), key
    # zero-sum task terms: the evader earns the pursuers' distance penalty (each pays its own velocity)
    assert row["evaders_mean_reward"] > 0 > row["pursuers_mean_reward"]
    assert row["evaders_learning_rate"] == pytest.approx(3e-3 / 6)
    for key in ("eval_random_capture_rate", "eval_evaders_scripted_random_capture_rate"):
        assert 0.0 <= row[key] <= 1.0, key
    state = load_checkpoint(str(tmp_path / "run" / "checkpoint.pt"))
    assert set(state["teams"]) == {"pursuers", "evaders"}
    assert state["teams"]["evaders"]["node_type"] == "evader"


def _train_args(out: Path) -> list[str]:
    return ["-m", "ppo", "train", "pursuit", "--out", str(out)] + [a for s in TINY + TEAMS for a in ("--set", s)]


def _cli(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def test_resume_with_teams_is_bit_identical(tmp_path, monkeypatch) -> None:
    """The short version of the kill test below: interrupted in iteration 4 (checkpoint at 3), resumed anew."""
    config = _config(*TEAMS, "train.checkpoint_every=3")
    straight = _quiet(config, tmp_path / "straight")
    straight.run()
    rollout = TeamTrainer.rollout

    def interrupted(self, iteration):
        if iteration == 4:
            raise KeyboardInterrupt
        return rollout(self, iteration)

    monkeypatch.setattr(TeamTrainer, "rollout", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _quiet(config, tmp_path / "stopped").run()
    monkeypatch.setattr(TeamTrainer, "rollout", rollout)
    assert load_checkpoint(str(tmp_path / "stopped" / "checkpoint.pt"))["iteration"] == 3
    with pytest.raises(ConfigError, match="teams.evaders.ppo: the run in .* was trained with a different value"):
        _quiet(_config(*TEAMS, "train.checkpoint_every=3", "teams.evaders.ppo.gamma=0.5"), tmp_path / "stopped").run()
    # the scripted stand-in only changes what the evaluations play against: a resumable change
    ridge = _config(*TEAMS, "train.checkpoint_every=3", "teams.evaders.scripted.evader_policy=ridge")
    assert _quiet(ridge, tmp_path / "stopped").try_resume()
    resumed = _quiet(config, tmp_path / "stopped")
    resumed.run()
    assert resumed.iteration == 6
    for a, b in zip(straight.teams, resumed.teams):
        for p, q in zip(a.policy.parameters(), b.policy.parameters()):
            assert torch.equal(p, q), a.name
    for a, b in zip(_numbers(straight.rows), _numbers(resumed.rows)):
        assert all(_same(v, b[k]) for k, v in a.items()), a["iteration"]


@pytest.mark.slow
def test_kill_and_resume_with_teams_is_bit_identical(tmp_path) -> None:
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    kill_after_first_checkpoint(tmp_path, _train_args(killed)[2:], "ppo.teams", "TeamTrainer")
    interrupted_at = load_checkpoint(str(killed / "checkpoint.pt"))["iteration"]
    assert 2 <= interrupted_at < 6
    torch.set_num_threads(1)
    assert cli_main(_train_args(straight)[2:]) == 0
    p_resume = _cli(_train_args(killed))
    out, _ = p_resume.communicate(timeout=180)
    assert p_resume.returncode == 0, out

    a, b = load_checkpoint(str(straight / "checkpoint.pt")), load_checkpoint(str(killed / "checkpoint.pt"))
    assert a["iteration"] == b["iteration"] == 6
    for name in ("pursuers", "evaders"):
        ta, tb = a["teams"][name], b["teams"][name]
        for key, tensor in ta["model"].items():
            assert torch.equal(tensor, tb["model"][key]), (name, key)
        for s1, s2 in zip(ta["optimizer"]["state"].values(), tb["optimizer"]["state"].values()):
            assert all(torch.equal(s1[k], s2[k]) for k in s1), name
        for field, stats in ta["obs_normalizer"].items():
            assert torch.equal(stats["mean"], tb["obs_normalizer"][field]["mean"]), (name, field)
        assert torch.equal(ta["reward_scaler"]["rms"]["var"], tb["reward_scaler"]["rms"]["var"]), name
        assert torch.equal(ta["episode_returns"], tb["episode_returns"]), name
    assert torch.equal(a["env_state"]["state"]["evader_positions"], b["env_state"]["state"]["evader_positions"])
    rows_a = (straight / "metrics.csv").read_text().splitlines()
    rows_b = (killed / "metrics.csv").read_text().splitlines()
    assert len(rows_a) == len(rows_b) == 7
    strip = {"time", "agent_steps_per_s", "rollout_s", "update_s"}
    header = rows_a[0].split(",")
    keep = [i for i, k in enumerate(header) if k not in strip]
    for x, y in zip(rows_a[1:], rows_b[1:]):
        assert [x.split(",")[i] for i in keep] == [y.split(",")[i] for i in keep]


# ----------------------------------------------------------------------------- evaluation


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[Path, Path, Path]:
    """Two adversarial runs (other seeds) and one single-team pursuit run, 2 iterations each."""
    root = tmp_path_factory.mktemp("teams")
    short = ["train.num_iterations=2", "train.eval_every=0"]
    a, b, plain = root / "a", root / "b", root / "plain"
    _quiet(_config(*TEAMS, *short), a).run()
    _quiet(_config(*TEAMS, *short, "train.seed=7"), b).run()
    _quiet(_config(*short), plain).run()
    return a, b, plain


def test_pit_loads_two_runs_and_plays_their_teams_against_each_other(two_runs) -> None:
    a, b, _ = two_runs
    own = pit(str(a), episodes=4)
    assert own["players"] == {"agent": str(a), "evader": str(a)}
    assert own["random_capture_rate"] == load_run(str(a)).evaluate(episodes=4)["random_capture_rate"]
    mixed = pit(str(a), {"evader": str(b)}, episodes=4)
    assert mixed["players"] == {"agent": str(a), "evader": str(b)} and mixed["random_episodes"] == 4
    # the evader of run b really plays: its actions differ from run a's on the same observation
    ta, tb = load_run(str(a)), load_run(str(b))
    obs = ta.next_obs
    ea = ta.team("evader").policy.action_mean(ta.team("evader").obs_normalizer.normalize(obs, update=False))
    eb = tb.team("evader").policy.action_mean(tb.team("evader").obs_normalizer.normalize(obs, update=False))
    assert not torch.equal(ea, eb)
    for key in ("random_capture_rate", "random_capture_low", "random_capture_high", "capture_rate"):
        assert 0.0 <= mixed[key] <= 1.0, key


def test_pit_against_the_scripted_evader_matches_the_runs_own_scripted_evaluation(two_runs) -> None:
    a, _, _ = two_runs
    scripted = pit(str(a), {"evader": "scripted"}, episodes=4)
    assert scripted["players"]["evader"] == "scripted"
    own = load_run(str(a)).evaluate(episodes=4)
    assert scripted["random_mean_return"] == own["evaders_scripted_random_mean_return"]
    ridge = pit(str(a), {"evader": "scripted"}, {"evader_policy": "ridge"}, episodes=4)
    assert ridge["random_mean_return"] != scripted["random_mean_return"]


def test_pit_a_single_team_pursuer_against_a_learned_evader(two_runs) -> None:
    a, _, plain = two_runs
    # the plain run's pursuers read agent->agent and evader->agent edges only: the extra ones are left out
    result = pit(str(plain), {"evader": str(a)}, {"evader_policy": "external"}, episodes=4)
    assert result["players"] == {"agent": str(plain), "evader": str(a)}
    with pytest.raises(ConfigError, match=r"acting node types are \['agent'\], the policies act for"):
        pit(str(plain), {"evader": str(a)}, episodes=4)  # the plain run's env has a scripted evader
    with pytest.raises(ConfigError, match="trained on edge types the env's observation lacks"):
        pit(str(a), {"evader": "scripted"}, {"evader_edges": False}, episodes=4)
    with pytest.raises(ConfigError, match="not a run directory"):
        pit(str(a), {"evader": str(a / "nowhere")}, episodes=4)


def test_cli_evaluate_pits_two_runs(two_runs, capsys, tmp_path) -> None:
    a, b, _ = two_runs
    out = tmp_path / "pit.json"
    assert cli_main(["evaluate", str(a), "--team", f"evader={b}", "--episodes", "3", "--output", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["players"] == {"agent": str(a), "evader": str(b)} and result["random_episodes"] == 3
    assert "capture rate" in capsys.readouterr().out
    assert cli_main(["evaluate", str(a), "--team", "evader"]) == 1
    assert "--team 'evader': expected KEY=VALUE" in capsys.readouterr().err


def test_sweeps_expand_grids_over_team_keys(tmp_path) -> None:
    from ppo.sweeps import expand_spec, load_spec
    from ppo.sweeps.spec import SpecError

    config = ROOT / "experiments" / "configs" / "pursuit-teams.toml"
    spec_path = tmp_path / "teams.toml"
    spec_path.write_text(
        f'task = "pursuit"\nconfig = "{config}"\nseeds = [0, 1]\n'
        '[grid]\n"teams.evaders.ppo.learning_rate" = [1e-3, 3e-4]\n'
    )
    plans = expand_spec(load_spec(str(spec_path)), out=str(tmp_path / "out"))
    assert len(plans) == 4 and len({p.name for p in plans}) == 4
    assert sorted({p.config.teams["evaders"].ppo["learning_rate"] for p in plans}) == [3e-4, 1e-3]
    assert all(list(p.config.teams) == ["pursuers", "evaders"] for p in plans)
    spec_path.write_text('task = "pursuit"\n[grid]\n"teams.evaders.learning_rate" = [1e-3]\n')
    with pytest.raises(SpecError, match=r"expected teams.<name>.node_type or teams.<name>.<policy\|ppo\|scripted>"):
        load_spec(str(spec_path))


def test_arms_race_experiment_runs_small(tmp_path) -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("teams_arms_race", ROOT / "experiments" / "teams_arms_race.py")
    assert spec is not None and spec.loader is not None
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    small = [
        "env.num_envs=2",
        "env.num_agents=3",
        "env.options.max_steps=4",
        "ppo.num_steps=4",
        "ppo.update_epochs=1",
        "ppo.num_minibatches=1",
        "policy.latent_size=4",
        "train.num_iterations=2",
        "train.eval_every=1",
        "train.checkpoint_every=1",
        "train.progress=false",
        "train.plots=false",
        "eval.episodes=2",
    ]
    out, figure, table = tmp_path / "run", tmp_path / "f.png", tmp_path / "t.csv"
    args = ["--out", str(out), "--figure", str(figure), "--csv", str(table), "--crossplay", "2"]
    assert script.main(args + [a for s in small for a in ("--set", s)]) == 0
    assert figure.stat().st_size > 0
    rows = table.read_text().splitlines()
    assert rows[0].startswith("iteration,agent_steps,vs_learned_capture_rate") and len(rows) == 3
    assert rows[0].endswith("chase_vs_learned_capture_rate,chase_vs_learned_low,chase_vs_learned_high")
    cross = (tmp_path / "t_crossplay.csv").read_text().splitlines()
    assert len(cross) == 1 + 4 and sorted(os.listdir(out / "snapshots")) == ["iter_0001", "iter_0002"]
