"""The ``[teams]`` section of a config: several agent groups, each with its own actor-critic (docs/ppo.md, "Teams").

::

    [teams.pursuers]
    node_type = "agent"            # the node type whose nodes this team acts for (and reads)

    [teams.evaders]
    node_type = "evader"
    [teams.evaders.ppo]            # overrides of [ppo] for this team (not num_steps: one shared rollout)
    learning_rate = 3e-4
    [teams.evaders.policy]         # overrides of [policy] for this team
    latent_size = 32
    [teams.evaders.scripted]       # env options that put a scripted policy in this team's place, for the
    evader_policy = "voronoi"      # evaluations of the other teams against it (eval_scripted_<metric>)
    evader_edges = true

No ``[teams]`` section (or an empty one): one policy for the agents, today's single-team training.
Every problem is a :class:`ConfigError` naming the dotted key (``teams.evaders.ppo.learning_rate: ...``).
"""

from __future__ import annotations

from typing import Any, Mapping

import attrs

from .errors import ConfigError

__all__ = ["TEAM_KEYS", "TeamConfig", "parse_teams", "team_sections", "teams_to_dict"]

#: The keys of one ``[teams.<name>]`` table.
TEAM_KEYS = ("node_type", "policy", "ppo", "scripted")

#: ``[ppo]`` keys a team may not override: the teams share one rollout of ``num_steps`` steps.
SHARED_PPO_KEYS = ("num_steps",)


@attrs.frozen
class TeamConfig:
    """One team: the node type it acts for, and its overrides of ``[policy]`` / ``[ppo]`` (plain tables,
    checked against those sections), and the env options of its scripted stand-in (``scripted``)."""

    node_type: str
    policy: dict = attrs.field(factory=dict)
    ppo: dict = attrs.field(factory=dict)
    scripted: dict = attrs.field(factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "node_type": self.node_type,
            "policy": _plain(self.policy),
            "ppo": _plain(self.ppo),
            "scripted": _plain(self.scripted),
        }


def _plain(table: Mapping[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in table.items()}


def _section_overrides(key: str, base: Any, values: Any) -> dict:
    """``values`` checked as overrides of the config section ``base`` (a ``PolicyConfig`` / ``PPOConfig``)."""
    section_cls = type(base)
    section = str(base.SECTION)
    if not isinstance(values, Mapping):
        raise ConfigError(f"{key}: expected a table of [{section}] options, got {values!r}")
    fields = {f.name for f in attrs.fields(section_cls)}
    for k in values:
        if k not in fields:
            raise ConfigError(f"{key}.{k}: unknown key (keys of [{section}] are {sorted(fields)})")
    try:
        attrs.evolve(base, **dict(values))
    except ConfigError as e:
        # the section's own message starts with "<section>.<key>:"; name the team's key instead
        prefix = f"{section}."
        text = str(e)
        raise ConfigError(f"{key}.{text[len(prefix) :]}" if text.startswith(prefix) else f"{key}: {text}") from None
    return dict(values)


def parse_teams(data: Any, policy: Any, ppo: Any) -> dict[str, TeamConfig]:
    """The ``[teams]`` table as ``{name: TeamConfig}``, checked against the config's ``policy`` and ``ppo``
    sections (the :class:`~ppo.config.PolicyConfig` / :class:`~ppo.config.PPOConfig` the teams override)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"teams: expected a table of teams ([teams.<name>]), got {data!r}")
    teams: dict[str, TeamConfig] = {}
    seen: dict[str, str] = {}
    for name, table in data.items():
        key = f"teams.{name}"
        if not (isinstance(name, str) and name.isidentifier()):
            raise ConfigError(f"{key}: a team name must be an identifier (letters, digits, _), got {name!r}")
        if not isinstance(table, Mapping):
            raise ConfigError(f"{key}: expected a table (node_type = ..., [{key}.ppo], ...), got {table!r}")
        unknown = sorted(set(table) - set(TEAM_KEYS))
        if unknown:
            raise ConfigError(f"{key}.{unknown[0]}: unknown key (keys of a team are {list(TEAM_KEYS)})")
        node_type = table.get("node_type")
        if not isinstance(node_type, str) or not node_type:
            raise ConfigError(
                f"{key}.node_type: expected the node type the team acts for (a string), got {node_type!r}"
            )
        if node_type in seen:
            raise ConfigError(f"{key}.node_type: {node_type!r} is already the node type of team {seen[node_type]!r}")
        seen[node_type] = name
        ppo_values = table.get("ppo", {})
        if isinstance(ppo_values, Mapping):
            for k in SHARED_PPO_KEYS:
                if k in ppo_values:
                    raise ConfigError(f"{key}.ppo.{k}: the teams share one rollout; set ppo.{k} for all of them")
        scripted = table.get("scripted", {})
        if not isinstance(scripted, Mapping):
            raise ConfigError(f"{key}.scripted: expected a table of env options, got {scripted!r}")
        teams[name] = TeamConfig(
            node_type=node_type,
            policy=_section_overrides(f"{key}.policy", policy, table.get("policy", {})),
            ppo=_section_overrides(f"{key}.ppo", ppo, ppo_values),
            scripted=dict(scripted),
        )
    return teams


def teams_to_dict(teams: Mapping[str, TeamConfig]) -> dict[str, dict[str, Any]]:
    """``{name: team table}``, the inverse of :func:`parse_teams`."""
    return {name: team.to_dict() for name, team in teams.items()}


def team_sections(teams: Mapping[str, TeamConfig]) -> list[tuple[str, dict[str, Any]]]:
    """The TOML tables of the teams, in order: ``("teams.<name>", {"node_type": ...})`` then its non-empty
    ``policy`` / ``ppo`` / ``scripted`` tables as ``("teams.<name>.ppo", {...})``."""
    out: list[tuple[str, dict[str, Any]]] = []
    for name, team in teams.items():
        out.append((f"teams.{name}", {"node_type": team.node_type}))
        for part in ("policy", "ppo", "scripted"):
            table = getattr(team, part)
            if table:
                out.append((f"teams.{name}.{part}", _plain(table)))
    return out
