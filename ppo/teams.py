"""Teams with their own policies: one actor-critic per team, each acting for (and reading) its own node type.

A config with a ``[teams]`` section (:mod:`ppo.team_config`) trains a :class:`TeamTrainer` (``Trainer(config,
...)`` returns one). Each team has its own :class:`~ppo.policy.GNNActorCritic` built with
``agent_type = node_type`` (the thesis' architecture reads the latent of the node type it acts for), its
own Adam optimizer, observation normalizer, reward scaler and value normalizer, and its own ``[policy]`` /
``[ppo]`` settings (the config's, with the team's overrides). The teams must cover the env's acting node
types exactly (``env.action_nodes``: pursuit with ``evader_policy = "external"`` gives ``agent`` and
``evader``).

One iteration: the rollout steps all teams on the same observation (each normalizes it with its own
statistics and samples its actions from the shared training generator, teams in config order); the env
steps on the dict of actions; each team's reward is the env's ``reward`` for the agents and
``info["<node_type>_reward"]`` for other node types (pursuit: ``evader_reward``). Then each team is
updated with its own PPO (or TRL) loss on its own data (:meth:`ppo.train.Trainer.update` run for the
team), teams in config order. Metrics: the env's (``mean_reward``: the agents' reward, ``episode_*``)
plus per team ``<team>_mean_reward``, ``<team>_episode_return``, ``<team>_learning_rate`` and its losses
``<team>_<loss>``. Evaluations play all teams together (plain metric names) and, for each team with a
``scripted`` table, the other teams against that scripted stand-in (``<team>_scripted_<metric>``).

The checkpoint holds every team's state (``state["teams"][name]``), so resume after a kill is bit-identical
as for one policy. :func:`pit` plays the teams of saved runs against each other or against scripted
policies (``python -m ppo evaluate RUN --team evader=OTHER_RUN``).
"""

from __future__ import annotations

import contextlib
import functools
import os
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence

import attrs
import torch
from torch import Tensor

from graphblocks import AnyGraph, EdgeType, HeteroGraphsTuple

from .config import Config
from .errors import ConfigError, NonFiniteError
from .evaluate import info_metrics
from .normalization import GraphNormalizer, RewardScaler, ValueNormalizer
from .policy import GNNActorCritic
from .train import (
    TRAINER_KINDS,
    Trainer,
    check_finite_graph,
    learner_state,
    load_learner_state,
    load_run,
    make_env,
    reset_seed,
)

__all__ = ["Member", "Team", "TeamTrainer", "members_of", "pit", "team_action_fn", "team_config"]


def team_config(config: Config, name: str) -> Config:
    """The config team ``name`` trains with: ``[policy]`` and ``[ppo]`` with the team's overrides."""
    team = config.teams[name]
    return attrs.evolve(
        config, policy=attrs.evolve(config.policy, **team.policy), ppo=attrs.evolve(config.ppo, **team.ppo)
    )


@attrs.define(eq=False)
class Team:
    """The learning state of one team; ``count``: its nodes per world."""

    name: str
    node_type: str
    count: int
    config: Config
    policy: GNNActorCritic
    optimizer: torch.optim.Adam
    obs_normalizer: GraphNormalizer
    reward_scaler: RewardScaler
    value_normalizer: ValueNormalizer
    episode_returns: Tensor

    def state_dict(self) -> dict[str, Any]:
        return {"node_type": self.node_type, **learner_state(self)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_learner_state(self, state)


@attrs.frozen
class Member:
    """A policy that acts for one node type in an evaluation: its normalizer (never updated) and the edge
    types of the observation it was trained on (other edge types are left out of the graph it reads)."""

    node_type: str
    policy: GNNActorCritic
    normalizer: GraphNormalizer
    edge_types: tuple[EdgeType, ...]


def _restrict(graph: AnyGraph, edge_types: Sequence[EdgeType]) -> AnyGraph:
    """``graph`` with only the edge types ``edge_types`` (the same graph when it has no others)."""
    if not isinstance(graph, HeteroGraphsTuple) or set(graph.edge_types) == set(edge_types):
        return graph
    keep = [et for et in graph.edge_types if et in set(edge_types)]
    return HeteroGraphsTuple(
        nodes=dict(graph.nodes),
        n_node=dict(graph.n_node),
        edges={et: graph.edges[et] for et in keep},
        senders={et: graph.senders[et] for et in keep},
        receivers={et: graph.receivers[et] for et in keep},
        n_edge={et: graph.n_edge[et] for et in keep},
        globals=graph.globals,
    )


def team_action_fn(members: Sequence[Member], deterministic: bool = True, seed: int = 0) -> Callable[[Any, Any], Any]:
    """``act(obs, env) -> {node_type: actions [B, n_type, D]}``: every member's Gaussian mean (or a sample,
    one generator seeded by ``seed`` drawn by the members in order) on the observation restricted to its
    edge types and normalized with its saved statistics (never updated)."""
    device = members[0].policy.log_std.device
    generator = torch.Generator(device=device).manual_seed(seed)

    @torch.no_grad()
    def act(obs: Any, env: Any) -> dict[str, Tensor]:
        out = {}
        for m in members:
            mean = m.policy.action_mean(m.normalizer.normalize(_restrict(obs, m.edge_types), update=False))
            if not deterministic:
                noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=device)
                mean = mean + torch.exp(m.policy.log_std) * noise
            out[m.node_type] = mean.reshape(env.num_envs, env.action_nodes[m.node_type], env.action_size)
        return out

    return act


def _observation_edge_types(trainer: Trainer) -> tuple[EdgeType, ...]:
    obs = trainer.next_obs
    return tuple(obs.edge_types) if isinstance(obs, HeteroGraphsTuple) else ()


def members_of(trainer: Trainer) -> list[Member]:
    """The policies of a loaded run: one per team (a :class:`TeamTrainer`), else the agents' policy."""
    edge_types = _observation_edge_types(trainer)
    if isinstance(trainer, TeamTrainer):
        return [Member(t.node_type, t.policy, t.obs_normalizer, edge_types) for t in trainer.teams]
    node_type = trainer.env.agent_type or "agent"
    return [Member(node_type, trainer.policy, trainer.obs_normalizer, edge_types)]


def _check_members(members: Sequence[Member], env: Any, what: str) -> None:
    """Members and env fit: they act for exactly the env's acting node types, and each finds the edge types
    it was trained on in the env's observation."""
    acting = sorted(getattr(env, "action_nodes", {}))
    if sorted(m.node_type for m in members) != acting:
        raise ConfigError(
            f"{what}: the env's acting node types are {acting}, the policies act for "
            f"{sorted(m.node_type for m in members)} (pursuit: evader_policy = 'external' lets learned evaders act)"
        )
    obs = env.reset(seed=0)
    have = set(obs.edge_types) if isinstance(obs, HeteroGraphsTuple) else set()
    for m in members:
        missing = sorted(str(et) for et in set(m.edge_types) - have)
        if missing:
            raise ConfigError(
                f"{what}: the policy for {m.node_type!r} was trained on edge types the env's observation lacks: "
                f"{missing} (pursuit: evader_edges = true builds the edges into evader nodes)"
            )


class TeamTrainer(Trainer):
    """A :class:`~ppo.train.Trainer` with one policy per team (module docstring); ``teams``: the
    :class:`Team` states in config order. ``policy``, ``optimizer`` and the normalizers of the base class
    are those of the team that acts for the env's agents."""

    teams: list[Team]

    # ------------------------------------------------------------------ construction
    def _build_learners(self) -> None:
        c = self.config
        if c.ppo.agent_rewards:
            raise ConfigError("ppo.agent_rewards: not supported with teams (each team learns its shared reward)")
        acting = dict(getattr(self.env, "action_nodes", {}))
        agent_type = self.env.agent_type or "agent"
        covered = sorted(t.node_type for t in c.teams.values())
        if covered != sorted(acting):
            raise ConfigError(
                f"teams: the env's acting node types are {sorted(acting)}, the teams act for {covered}; "
                "give one team per acting node type (pursuit: evader_policy = 'external' lets the evaders act)"
            )
        metric_names = set(getattr(self.env, "metric_names", ()))
        self.teams = []
        for name, team in c.teams.items():
            if team.node_type != agent_type and f"{team.node_type}_reward" not in metric_names:
                raise ConfigError(
                    f"teams.{name}.node_type: the env reports no reward for {team.node_type!r} "
                    f"(info['{team.node_type}_reward'])"
                )
            tc = team_config(c, name)
            try:
                policy = GNNActorCritic(self.next_obs, self.action_size, tc.policy, agent_type=team.node_type)
            except (KeyError, ValueError) as e:
                raise ConfigError(f"teams.{name}.node_type: {team.node_type!r}: {e}") from None
            policy = policy.to(self.device)
            self.teams.append(
                Team(
                    name=name,
                    node_type=team.node_type,
                    count=int(acting[team.node_type]),
                    config=tc,
                    policy=policy,
                    optimizer=torch.optim.Adam(
                        policy.parameters(), lr=tc.ppo.learning_rate, eps=tc.ppo.adam_eps, foreach=True
                    ),
                    obs_normalizer=GraphNormalizer(
                        self.next_obs, clip=tc.ppo.obs_clip, epsilon=tc.ppo.norm_epsilon, enabled=tc.ppo.normalize_obs
                    ),
                    reward_scaler=RewardScaler(
                        self.num_envs,
                        tc.ppo.gamma,
                        clip=tc.ppo.reward_clip,
                        epsilon=tc.ppo.norm_epsilon,
                        enabled=tc.ppo.normalize_reward,
                        device=self.device,
                    ),
                    value_normalizer=ValueNormalizer(
                        epsilon=tc.ppo.norm_epsilon, enabled=tc.ppo.normalize_value, device=self.device
                    ),
                    episode_returns=torch.zeros(self.num_envs, dtype=torch.float64, device=self.device),
                )
            )
        primary = self.team(agent_type)
        self.policy, self.optimizer = primary.policy, primary.optimizer
        self.obs_normalizer, self.reward_scaler = primary.obs_normalizer, primary.reward_scaler
        self.value_normalizer = primary.value_normalizer
        for name, team in c.teams.items():  # the scripted stand-ins must fit the other teams
            if team.scripted:
                others = [m for m in self._members() if m.node_type != team.node_type]
                env = make_env(self._scripted_config(name), num_envs=1, factory=self.env_factory, device=self.device)
                _check_members(others, env, f"teams.{name}.scripted")

    def team(self, node_type: str) -> Team:
        """The team acting for ``node_type``."""
        return next(t for t in self.teams if t.node_type == node_type)

    def _members(self) -> list[Member]:
        edge_types = _observation_edge_types(self)
        return [Member(t.node_type, t.policy, t.obs_normalizer, edge_types) for t in self.teams]

    def _scripted_config(self, name: str) -> Config:
        """The run's config with the env options of team ``name``'s scripted stand-in."""
        c = self.config
        options = {**c.env.options, **c.teams[name].scripted}
        return attrs.evolve(c, env=attrs.evolve(c.env, options=options))

    @contextlib.contextmanager
    def _acting_as(self, team: Team) -> Iterator[None]:
        """Within the block, the base class's learning state is ``team``'s (its update runs on it)."""
        names = ("config", "policy", "optimizer", "obs_normalizer", "reward_scaler", "value_normalizer", "num_agents")
        saved = {k: getattr(self, k) for k in names}
        self.config, self.policy, self.optimizer = team.config, team.policy, team.optimizer
        self.obs_normalizer, self.reward_scaler = team.obs_normalizer, team.reward_scaler
        self.value_normalizer, self.num_agents = team.value_normalizer, team.count
        try:
            yield
        finally:
            for k, v in saved.items():
                setattr(self, k, v)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["teams"] = {t.name: t.state_dict() for t in self.teams}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        saved = state.get("teams", {})
        missing = sorted(set(t.name for t in self.teams) - set(saved))
        if missing:
            raise ConfigError(f"teams: the checkpoint has no state for the team(s) {missing}")
        for team in self.teams:
            team.load_state_dict(saved[team.name])

    # ------------------------------------------------------------------ rollout and update
    def rollout(self, iteration: int) -> dict[str, Any]:
        """``num_steps`` steps of all teams together; ``{"teams": {name: data of Trainer.rollout}, "stats"}``."""
        c = self.config
        T, B, D = c.ppo.num_steps, self.num_envs, self.action_size
        device = self.device
        if c.train.reset_each_iteration:
            self.next_obs = self.env.reset(seed=reset_seed(c.train.seed, iteration), start=c.train.start)
            for team in self.teams:
                team.reward_scaler.reset()
                team.episode_returns.zero_()
            self.episode_returns.zero_()
        agent_type = self.env.agent_type or "agent"
        buf: dict[str, dict[str, Any]] = {}
        for team in self.teams:
            shape = (T, B, team.count) if team.policy.value_mode == "node" else (T, B)
            buf[team.name] = {
                "graphs": [],
                "actions": torch.zeros(T, B, team.count, D, device=device),
                "log_probs": torch.zeros(T, B, team.count, device=device),
                "values": torch.zeros(shape, device=device),
                "final_values": torch.zeros(shape, device=device),
                "raw_rewards": torch.zeros(T, B, dtype=torch.float64, device=device),
                "rewards": torch.zeros(T, B, device=device),
                "shape": shape,
                "ep_returns": [],
            }
        terminated = torch.zeros(T, B, dtype=torch.bool, device=device)
        dones = torch.zeros(T, B, dtype=torch.bool, device=device)
        ep_metrics: dict[str, list[Tensor]] = {}
        ep_final_rewards: list[Tensor] = []

        obs_raw = self.next_obs
        for t in range(T):
            check_finite_graph(obs_raw, "observation")
            step_actions = {}
            for team in self.teams:
                b = buf[team.name]
                obs = team.obs_normalizer.normalize(obs_raw, update=True)
                b["graphs"].append(obs)
                action, log_prob, value = team.policy.act(obs, generator=self.generator)
                if not bool(torch.isfinite(action).all()):
                    raise NonFiniteError(f"non-finite action from the policy of team {team.name!r}")
                b["actions"][t] = action.view(B, team.count, D)
                b["log_probs"][t] = log_prob.view(B, team.count)
                b["values"][t] = team.value_normalizer.denormalize(value).view(b["shape"][1:])
                step_actions[team.node_type] = action.view(B, team.count, D)

            obs_raw, reward, term, trunc, info = self.env.step(step_actions)
            done = term | trunc
            terminated[t], dones[t] = term, done
            if "final_obs" in info:
                check_finite_graph(info["final_obs"], "final observation")
            for team in self.teams:
                b = buf[team.name]
                r = reward if team.node_type == agent_type else info[f"{team.node_type}_reward"]
                b["raw_rewards"][t] = r.to(torch.float64)
                b["rewards"][t] = team.reward_scaler(r, done).to(b["rewards"].dtype)
                if "final_obs" in info:
                    with torch.no_grad():
                        v_final = team.policy.value(team.obs_normalizer.normalize(info["final_obs"], update=False))
                    b["final_values"][t] = team.value_normalizer.denormalize(v_final).view(b["shape"][1:])
                team.episode_returns += r.to(torch.float64)
                if bool(done.any()):
                    b["ep_returns"].append(team.episode_returns[done].clone())
                    team.episode_returns = torch.where(
                        done, torch.zeros_like(team.episode_returns), team.episode_returns
                    )
            if bool(done.any()):
                ep_final_rewards.append(reward[done].to(torch.float64))
                for key, v in info_metrics(info, B).items():
                    ep_metrics.setdefault(key, []).append(v[done])
        self.next_obs = obs_raw
        primary = self.team(agent_type)
        self.episode_returns = primary.episode_returns.clone()  # the agents' returns, as a single-team run's

        stats: dict[str, float] = {"mean_reward": float(buf[primary.name]["raw_rewards"].mean())}
        data: dict[str, Any] = {}
        for team in self.teams:
            b = buf[team.name]
            shape = b["shape"]
            if bool(dones[-1].all()):
                last_value = b["final_values"][-1]
            else:
                with torch.no_grad():
                    last_value = team.value_normalizer.denormalize(
                        team.policy.value(team.obs_normalizer.normalize(obs_raw, update=False))
                    )
            next_values = torch.cat([b["values"][1:], last_value.view((1,) + shape[1:])], 0)
            done_mask = dones.view((T, B) + (1,) * (len(shape) - 2))
            next_values = torch.where(done_mask, b["final_values"], next_values)
            stats[f"{team.name}_mean_reward"] = float(b["raw_rewards"].mean())
            if b["ep_returns"]:
                stats[f"{team.name}_episode_return"] = float(torch.cat(b["ep_returns"]).mean())
            data[team.name] = {
                "graphs": b["graphs"],
                "actions": b["actions"],
                "log_probs": b["log_probs"],
                "values": b["values"],
                "next_values": next_values,
                "rewards": b["rewards"],
                "terminated": terminated,
                "dones": dones,
            }
        if ep_final_rewards:
            returns = buf[primary.name]["ep_returns"]
            stats["episode_return"] = float(torch.cat(returns).mean())
            stats["episode_final_reward"] = float(torch.cat(ep_final_rewards).mean())
            stats["episodes"] = float(torch.cat(returns).numel())
            for key, parts in ep_metrics.items():
                stats[f"episode_{key}"] = float(torch.cat(parts).mean())
        return {"teams": data, "stats": stats}

    def update(self, data: dict[str, Any]) -> dict[str, float]:
        """Each team's own PPO (or TRL) update on its own data, at its own learning rate; losses ``<team>_<name>``."""
        out: dict[str, float] = {}
        for team in self.teams:
            with self._acting_as(team):
                lr = self.learning_rate(self.iteration + 1)
                for group in team.optimizer.param_groups:
                    group["lr"] = lr
                losses = Trainer.update(self, data["teams"][team.name])
            out[f"{team.name}_learning_rate"] = lr
            out.update({f"{team.name}_{k}": v for k, v in losses.items()})
        return out

    # ------------------------------------------------------------------ evaluation
    def action_fn(self, seed: int) -> Callable[[Any, Any], Any]:
        return team_action_fn(self._members(), deterministic=self.config.eval.deterministic, seed=seed)

    def evaluate(self, num_agents: Optional[int] = None, episodes: Optional[int] = None) -> dict[str, Any]:
        """All teams together (the protocol's metrics), then, for each team with a ``scripted`` table, the
        other teams against that stand-in (``<team>_scripted_<metric>``)."""
        metrics = super().evaluate(num_agents, episodes)
        for name, team in self.config.teams.items():
            if not team.scripted:
                continue
            others = [m for m in self._members() if m.node_type != team.node_type]
            scripted = self.run_protocol(
                functools.partial(team_action_fn, others, self.config.eval.deterministic),
                num_agents,
                episodes,
                config=self._scripted_config(name),
            )
            metrics.update({f"{name}_scripted_{k}": v for k, v in scripted.items() if k != "confidence"})
        return metrics


def pit(
    run_dir: str,
    replace: Mapping[str, str] = {},
    options: Mapping[str, Any] = {},
    num_agents: Optional[int] = None,
    episodes: Optional[int] = None,
    device: Optional[str] = None,
    deterministic: Optional[bool] = None,
) -> dict[str, Any]:
    """Evaluate the policies of ``run_dir`` with some node types played by others (the evaluation protocol).

    ``replace``: ``{node_type: source}``; ``source`` a run directory (its policy for that node type: a team
    run's team, or a single-team run's agents) or ``"scripted"`` (nobody acts for it: the env's scripted
    policy, with the env options of ``run_dir``'s team ``scripted`` table for that node type).
    ``options``: env options on top (``{"evader_policy": "ridge"}``; a single-team pursuit run's pursuers
    against a learned evader need ``{"evader_policy": "external"}``). The env is ``run_dir``'s. Returns the
    metrics of :func:`ppo.evaluate.protocol_metrics` plus ``players`` (node type -> source).
    """
    base = load_run(run_dir, device=device)
    config = base.config
    members = {m.node_type: m for m in members_of(base)}
    players = {t: run_dir for t in members}
    env_options = dict(config.env.options)
    for node_type, source in replace.items():
        players[node_type] = source
        if source == "scripted":
            members.pop(node_type, None)
            scripted = [t.scripted for t in config.teams.values() if t.node_type == node_type]
            env_options.update(scripted[0] if scripted else {})
            continue
        if not os.path.isdir(source):
            raise ConfigError(f"--team {node_type}={source}: not a run directory (or 'scripted')")
        other = {m.node_type: m for m in members_of(load_run(source, device=device))}
        if node_type not in other:
            raise ConfigError(
                f"--team {node_type}={source}: that run has no policy for {node_type!r} ({sorted(other)})"
            )
        members[node_type] = other[node_type]
    env_options.update(options)
    if not members:
        raise ConfigError("--team: every node type is scripted; nothing to evaluate")
    eval_config = attrs.evolve(config, env=attrs.evolve(config.env, options=env_options))
    if deterministic is not None:
        eval_config.eval = attrs.evolve(config.eval, deterministic=deterministic)
    team_list = list(members.values())
    probe = make_env(eval_config, num_envs=1, num_agents=num_agents, device=base.device)
    _check_members(team_list, probe, "--team")
    result = base.run_protocol(
        lambda seed: team_action_fn(team_list, eval_config.eval.deterministic, seed),
        num_agents,
        episodes,
        config=eval_config,
    )
    result["players"] = players
    result["checkpoint_iteration"] = base.iteration
    return result


TRAINER_KINDS.append((lambda config: bool(config.teams), TeamTrainer))  # Trainer(config with [teams])
