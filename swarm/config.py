"""Configuration classes (attrs, frozen, keyword-only), one per task.

``swarm.make(name, num_envs, num_agents, **options)`` builds the config class of ``name`` from the
options; every option is a field below. Unknown options and invalid values raise
:class:`swarm.ConfigError` naming the option and listing the valid ones / the allowed values.

Defaults
========
========================  ==============================  ====================================
option                    rendezvous / dispersion         pursuit
========================  ==============================  ====================================
``world_size`` W          12.0 (thesis proof of concept)  100.0 (ma_envs)
``max_steps``             24                              1024
``torus``                 True                            True
``max_speed``             W / 50 per step                 W / 100 per step (ma_envs: 1 unit)
``velocity_coef``         0.1                             0.1 (single evader), 0.01 (multi)
``culling``               None (everyone sees everyone)   None
========================  ==============================  ====================================

Why ``max_speed = W / 50`` for rendezvous: on the circle start (diameter W/2) an agent is W/4 from
the centre, 12.5 steps at full speed, so the swarm can meet well within the 24 steps of the thesis'
proof of concept (random starts on a torus need at most about 18 steps: the farthest pair is
``W / sqrt(2)`` apart). Pursuit keeps ma_envs' ratio of agent step to catch radius (1 : 1).

Why ``velocity_coef = 0.1`` rather than the thesis' implicit 1: the velocity penalty uses the
normalized action (``|a|^2 <= 2``); with coefficient 1, moving to the centre at full speed costs
12.5 while the distance penalty it saves over 24 steps is only about 5.6, so standing (nearly) still
would be optimal and the proof of concept could not "meet". At 0.1 meeting at full speed is optimal.
Pass ``velocity_coef=1.0`` for the literal thesis formula.
"""

from __future__ import annotations

import difflib
import math
from typing import Any, Optional, TypeGuard

import attrs
import torch

from .culling import KNN_METHODS, RADIUS_METHODS
from .errors import ConfigError
from .rewards import PAIRWISE_METHODS

__all__ = [
    "AllPairsConfig",
    "BoxClusteringConfig",
    "DISPERSION_FUNCTIONS",
    "DispersionConfig",
    "EVADER_POLICIES",
    "PURSUIT_DISTANCES",
    "PursuitConfig",
    "RendezvousConfig",
    "SCRIPTED_EVADER_POLICIES",
    "START_MODES",
    "SwarmConfig",
    "build_config",
]

START_MODES = ("random", "circle")
CULLINGS = (None, "radius", "knn")
DISPERSION_FUNCTIONS = ("x", "x^2", "sqrt", "min", "max")
_DISPERSION_ALIASES = {"mean": "x", "linear": "x", "x2": "x^2", "square": "x^2", "sq": "x^2"}
EVADER_POLICIES = ("linear", "voronoi", "ridge", "external")
#: The evader policies that are scripted (part of the env); ``"external"`` takes the evaders' actions in ``step``.
SCRIPTED_EVADER_POLICIES = ("linear", "voronoi", "ridge")
PURSUIT_DISTANCES = ("min", "mean")
DTYPES = {"float32": torch.float32, "float64": torch.float64}
#: Names that once meant an option (as resolved values): passing one says which option to set instead.
RENAMED_OPTIONS = {"velocity_weight": "velocity_coef", "catch_distance": "catch_radius"}


def _is_int(x: Any) -> TypeGuard[int]:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: Any) -> TypeGuard[float]:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@attrs.frozen(kw_only=True)
class SwarmConfig:
    """Options shared by all tasks (see the module docstring for the defaults).

    - ``num_envs`` B (worlds stepped together), ``num_agents`` N.
    - ``world_size`` W (side of the square world), ``torus`` (wrap + minimum image) or bordered (clip).
    - ``max_steps``: episode length limit (``truncated``).
    - ``max_speed``: world units per step at ``|a_x| = 1``; ``None``: the task's fraction of W.
    - ``spawn_margin``: random starts are uniform in ``[m W, (1 - m) W]^2`` (ma_envs: 0.05).
    - ``culling``: ``None`` | ``"radius"`` (needs ``radius`` in world units) | ``"knn"`` (needs ``k``).
    - ``radius_method``, ``knn_method``: ``"auto"`` | ``"dense"`` | ``"cells"``; ``cell_min_agents``: N from
      which ``"auto"`` uses the cell list (radius: fixed cells of side >= radius; kNN: a ring search).
    - ``obs_positions``: add the own position / W (2 columns) to node features (off: it trivializes tasks).
    - ``obs_velocity``: add the own last velocity / max_speed (2 columns; evaders: / the agents' max_speed).
    - ``velocity_coef``, ``distance_coef``: weights of the penalty terms (``None``: task default).
    - ``device``, ``dtype`` (``"float32"`` | ``"float64"``), ``seed`` (seeds the env's generator; ``None``: random).
    """

    num_envs: int = 1
    num_agents: int = 10
    world_size: float = 12.0
    torus: bool = True
    max_steps: int = 24
    max_speed: Optional[float] = None
    spawn_margin: float = 0.05
    culling: Optional[str] = None
    radius: Optional[float] = None
    k: Optional[int] = None
    radius_method: str = "auto"
    knn_method: str = "auto"
    cell_min_agents: int = 256
    obs_positions: bool = False
    obs_velocity: bool = False
    velocity_coef: Optional[float] = None
    distance_coef: float = 1.0
    device: str = "cpu"
    dtype: str = "float32"
    seed: Optional[int] = None

    # fraction of W per step used when max_speed is None
    default_speed_fraction = 1.0 / 50.0
    min_agents = 2

    def __attrs_post_init__(self) -> None:
        self._check()

    # ---- validation
    def _check(self) -> None:
        def need(cond: bool, field: str, expected: str) -> None:
            if not cond:
                raise ConfigError(f"{field}: expected {expected}, got {getattr(self, field)!r}")

        need(_is_int(self.num_envs) and self.num_envs >= 1, "num_envs", "an int >= 1")
        need(
            _is_int(self.num_agents) and self.num_agents >= self.min_agents,
            "num_agents",
            f"an int >= {self.min_agents}",
        )
        need(_is_num(self.world_size) and self.world_size > 0, "world_size", "a finite number > 0")
        need(isinstance(self.torus, bool), "torus", "a bool")
        need(_is_int(self.max_steps) and self.max_steps >= 1, "max_steps", "an int >= 1")
        need(
            self.max_speed is None or (_is_num(self.max_speed) and self.max_speed > 0),
            "max_speed",
            "None or a finite number > 0 (world units per step)",
        )
        need(_is_num(self.spawn_margin) and 0 <= self.spawn_margin < 0.5, "spawn_margin", "a number in [0, 0.5)")
        need(self.culling in CULLINGS, "culling", f"one of {CULLINGS}")
        if self.culling == "radius":
            need(
                _is_num(self.radius) and self.radius > 0,
                "radius",
                "a finite number > 0 (world units) when culling='radius'",
            )
        elif self.radius is not None:
            raise ConfigError(f"radius: only used with culling='radius' (culling is {self.culling!r})")
        if self.culling == "knn":
            need(_is_int(self.k) and self.k >= 1, "k", "an int >= 1 when culling='knn'")
        elif self.k is not None:
            raise ConfigError(f"k: only used with culling='knn' (culling is {self.culling!r})")
        need(self.radius_method in RADIUS_METHODS, "radius_method", f"one of {RADIUS_METHODS}")
        need(self.knn_method in KNN_METHODS, "knn_method", f"one of {KNN_METHODS}")
        need(_is_int(self.cell_min_agents) and self.cell_min_agents >= 1, "cell_min_agents", "an int >= 1")
        need(isinstance(self.obs_positions, bool), "obs_positions", "a bool")
        need(isinstance(self.obs_velocity, bool), "obs_velocity", "a bool")
        need(
            self.velocity_coef is None or (_is_num(self.velocity_coef) and self.velocity_coef >= 0),
            "velocity_coef",
            "None or a finite number >= 0",
        )
        need(_is_num(self.distance_coef) and self.distance_coef >= 0, "distance_coef", "a finite number >= 0")
        need(self.dtype in DTYPES, "dtype", f"one of {tuple(DTYPES)}")
        need(self.seed is None or _is_int(self.seed), "seed", "None or an int")
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError):
            raise ConfigError(f"device: expected a torch device string, got {self.device!r}") from None

    # ---- resolved values
    @property
    def speed(self) -> float:
        """Agent max speed in world units per step (``max_speed`` or the task default fraction of W)."""
        return float(self.max_speed) if self.max_speed is not None else self.default_speed_fraction * self.world_size

    @property
    def default_velocity_coef(self) -> float:
        """The task's ``velocity_coef`` when the option is ``None`` (the env's ``velocity_coef`` is the one in use)."""
        return 0.1

    @property
    def torch_dtype(self) -> torch.dtype:
        return DTYPES[self.dtype]

    @classmethod
    def option_names(cls) -> list[str]:
        """All option names accepted by this config (for error messages and docs)."""
        return [a.name for a in attrs.fields(cls)]


@attrs.frozen(kw_only=True)
class AllPairsConfig(SwarmConfig):
    """Options of the tasks whose rewards and metrics use all agent pairs (rendezvous, dispersion).

    - ``pairwise_method``: how the all-pairs terms (mean pairwise distance, dispersion ``"x"``, ``"x^2"``,
      ``"sqrt"``, ``"max"``) are computed: ``"dense"`` (the ``[B, N, N]`` distances), ``"chunked"``
      (exact, rows streamed: ``O(N^2)`` time, ``O(N)`` memory), ``"sampled"`` (a fixed balanced sample
      of about ``pairwise_pairs`` pairs, see :func:`swarm.sample_pairs`) or ``"auto"`` (default): dense
      where the observation builds the distances anyway (no culling, or the dense culling path below
      ``cell_min_agents``), else chunked while all ``N (N - 1) / 2`` pairs fit in ``pairwise_pairs``
      (N <= 1448 by default) and sampled beyond (chunked for ``"max"``, which has no sampled form).
      Nearest-neighbour terms and rendezvous success are exact in every mode.
    - ``pairwise_pairs``: the pair distances per world and step of ``"auto"`` and ``"sampled"``
      (default 2^20: about 10 ms per world-step on one core).
    """

    pairwise_method: str = "auto"
    pairwise_pairs: int = 1 << 20

    def _check(self) -> None:
        super()._check()
        if self.pairwise_method not in PAIRWISE_METHODS:
            raise ConfigError(f"pairwise_method: expected one of {PAIRWISE_METHODS}, got {self.pairwise_method!r}")
        if not (_is_int(self.pairwise_pairs) and self.pairwise_pairs >= 1):
            raise ConfigError(f"pairwise_pairs: expected an int >= 1, got {self.pairwise_pairs!r}")
        if self.pairwise_method == "sampled" and self.num_agents < 3:
            raise ConfigError(f"pairwise_method: 'sampled' needs num_agents >= 3, got {self.num_agents}")

    @property
    def pairwise_partners(self) -> int:
        """Pairs per agent of the sampled form: about ``pairwise_pairs / N``, at most ``(N - 1) // 2``."""
        N = self.num_agents
        return max(1, min((N - 1) // 2, round(self.pairwise_pairs / N)))


@attrs.frozen(kw_only=True)
class RendezvousConfig(AllPairsConfig):
    """Rendezvous: the swarm should gather at one point (thesis 5.2.1).

    ``success_distance``: ``None`` (default: episodes only end at ``max_steps``) or a distance in
    units of W; the episode terminates when every pairwise distance is below it.
    """

    success_distance: Optional[float] = None

    def _check(self) -> None:
        super()._check()
        if self.success_distance is not None and not (_is_num(self.success_distance) and self.success_distance > 0):
            raise ConfigError(
                f"success_distance: expected None or a number > 0 (units of W), got {self.success_distance!r}"
            )


def _canonical_dispersion(value: Any) -> Any:
    return _DISPERSION_ALIASES.get(value, value) if isinstance(value, str) else value


@attrs.frozen(kw_only=True)
class DispersionConfig(AllPairsConfig):
    """Dispersion: the swarm should spread out (thesis 5.2.2).

    ``dispersion_fn``: ``"x"`` | ``"x^2"`` | ``"sqrt"`` (mean over pairs of ``f(d_ij / W)``), ``"min"``
    (mean over agents of the nearest-neighbour distance / W, the default) or ``"max"`` (mean over
    agents of the farthest-agent distance / W). Aliases: ``"mean"``/``"linear"`` -> ``"x"``,
    ``"x2"``/``"square"`` -> ``"x^2"``. See :mod:`swarm.rewards`.
    """

    dispersion_fn: str = attrs.field(default="min", converter=_canonical_dispersion)

    def _check(self) -> None:
        super()._check()
        if self.dispersion_fn not in DISPERSION_FUNCTIONS:
            raise ConfigError(
                f"dispersion_fn: expected one of {DISPERSION_FUNCTIONS} "
                f"(aliases {sorted(_DISPERSION_ALIASES)}), got {self.dispersion_fn!r}"
            )
        if self.dispersion_fn == "max" and self.pairwise_method == "sampled":
            raise ConfigError(
                "pairwise_method: 'sampled' cannot estimate dispersion_fn='max' (a maximum over "
                "all partners); use 'chunked' or 'auto'"
            )


@attrs.frozen(kw_only=True)
class PursuitConfig(SwarmConfig):
    """Pursuit of ``num_evaders`` evaders (thesis 5.2.3 single, 5.2.4 multi).

    - ``num_evaders`` M: 1 = single-evader pursuit (a catch terminates the episode);
      > 1 = multi-evader pursuit (reward counts catches, episodes end at ``max_steps``).
    - ``evader_policy``: ``"voronoi"`` (default: toward its Voronoi cell's centroid, seeing every agent),
      ``"ridge"`` (ma_envs' evader: along the ridge with its nearest visible agent, see :mod:`swarm.evaders`)
      or ``"linear"``; ``"external"``: the evaders take actions ``[B, M, 2]`` in ``step`` (a learned evader
      team, see :class:`swarm.PursuitEnv`); ``evader_speed_ratio``: evader speed / agent max speed
      (default 2, as ma_envs; 0 makes a static evader).
    - ``evader_obs_radius`` (world units, ridge evader only): it sees the agents at ``d < r``
      (``None``, default: every agent; ma_envs' single-evader pursuit uses ``W sqrt(2)``) and stands still
      when it sees none; ``evader_max_visible``: it uses at most this many nearest visible agent sites
      (default 10, as ma_envs).
    - ``catch_radius`` (world units): ``None`` -> 0.01 W single, 0.02 W multi. A catch needs ``d < catch_radius``.
    - ``distance_penalty``: single-evader ``d_p`` uses the ``"min"`` (default, thesis text and ma_envs)
      or ``"mean"`` (thesis formula) agent-evader distance / W.
    - ``distance_clip`` (world units, single evader): ``None`` (default): distances in ``d_p`` are ``d / W``;
      a number ``c``: ``min(d, c) / c`` (ma_envs: ``c = r_obs``, ``reward = -min(d_min, r_obs) / r_obs``).
    - ``respawn`` (multi): caught evaders respawn uniformly (default); if False they are removed from
      play (no edges, no moves) and the episode terminates once all are caught.
    - ``evader_edges``: also build the edges an evader policy reads, ``agent -> evader`` and (M > 1)
      ``evader -> evader`` (always on with ``evader_policy="external"``; set it to evaluate a pursuer
      trained against learned evaders on the same observation against a scripted evader).
    - ``evader_edge_radius`` (world units): the agents' observation radius of the evaders: an agent receives
      an ``("evader", "agent")`` edge only from the evaders at ``d < evader_edge_radius``, whatever ``culling``
      (which then culls the agent -> agent edges only: a communication radius or kNN). ``None`` (default):
      the evader edges follow ``culling`` too. Agents beyond it learn of an evader only through multi-hop
      messages (ma_envs' ``obs_radius`` beside its ``comm_radius``).
    - ``voronoi_grid``: ``G`` (default 32): the voronoi evader samples its Voronoi cell on a ``G x G`` grid;
      ``None`` or ``"exact"`` (the spelling TOML configs and ``--set`` can give): it uses the exact cell
      (closed form; see :mod:`swarm.evaders`).
    - ``compile_evader`` (default False; the voronoi evader's exact cell only, ``voronoi_grid = "exact"``): compute
      the cell with a kernel built by ``torch.compile`` (inductor; on CPU it needs a C++ compiler). The same
      cells up to float rounding, about 3x faster at B = 1024, N = 10 (torus with N <= 10, bordered with
      N <= 40; larger N stay eager); the first step compiles it (about a minute on CPU, once per process,
      plus once more for a second batch shape). Where compiling fails it warns once and runs eager. See
      docs/swarm.md.
    """

    world_size: float = 100.0
    max_steps: int = 1024
    min_agents = 1
    default_speed_fraction = 1.0 / 100.0

    num_evaders: int = 1
    evader_policy: str = "voronoi"
    evader_speed_ratio: float = 2.0
    catch_radius: Optional[float] = None
    distance_penalty: str = "min"
    respawn: bool = True
    voronoi_grid: Optional[int | str] = 32
    evader_obs_radius: Optional[float] = None
    evader_max_visible: int = 10
    distance_clip: Optional[float] = None
    evader_edges: bool = False
    evader_edge_radius: Optional[float] = None
    compile_evader: bool = False

    def _check(self) -> None:
        super()._check()

        def need(cond: bool, field: str, expected: str) -> None:
            if not cond:
                raise ConfigError(f"{field}: expected {expected}, got {getattr(self, field)!r}")

        need(_is_int(self.num_evaders) and self.num_evaders >= 1, "num_evaders", "an int >= 1")
        need(self.evader_policy in EVADER_POLICIES, "evader_policy", f"one of {EVADER_POLICIES}")
        need(
            _is_num(self.evader_speed_ratio) and self.evader_speed_ratio >= 0,
            "evader_speed_ratio",
            "a finite number >= 0",
        )
        need(
            self.catch_radius is None or (_is_num(self.catch_radius) and self.catch_radius > 0),
            "catch_radius",
            "None or a finite number > 0 (world units)",
        )
        need(self.distance_penalty in PURSUIT_DISTANCES, "distance_penalty", f"one of {PURSUIT_DISTANCES}")
        need(isinstance(self.respawn, bool), "respawn", "a bool")
        need(isinstance(self.evader_edges, bool), "evader_edges", "a bool")
        need(isinstance(self.compile_evader, bool), "compile_evader", "a bool")
        if self.compile_evader and (self.evader_policy != "voronoi" or self.grid_points is not None):
            raise ConfigError(
                "compile_evader: only the voronoi evader's exact cell is compiled (needs evader_policy='voronoi' and "
                f"voronoi_grid=None or 'exact'; got {self.evader_policy!r}, {self.voronoi_grid!r})"
            )
        need(
            self.voronoi_grid is None
            or self.voronoi_grid == "exact"
            or (_is_int(self.voronoi_grid) and self.voronoi_grid >= 2),
            "voronoi_grid",
            "an int >= 2 (a sampled G x G grid), or None or 'exact' (the exact cell)",
        )
        need(
            self.evader_obs_radius is None or (_is_num(self.evader_obs_radius) and self.evader_obs_radius > 0),
            "evader_obs_radius",
            "None or a finite number > 0 (world units)",
        )
        if self.evader_obs_radius is not None and self.evader_policy != "ridge":
            raise ConfigError(
                f"evader_obs_radius: only used with evader_policy='ridge' (evader_policy is {self.evader_policy!r})"
            )
        need(_is_int(self.evader_max_visible) and self.evader_max_visible >= 1, "evader_max_visible", "an int >= 1")
        need(
            self.distance_clip is None or (_is_num(self.distance_clip) and self.distance_clip > 0),
            "distance_clip",
            "None or a finite number > 0 (world units)",
        )
        need(
            self.evader_edge_radius is None or (_is_num(self.evader_edge_radius) and self.evader_edge_radius > 0),
            "evader_edge_radius",
            "None or a finite number > 0 (world units)",
        )
        if self.distance_clip is not None and self.multi:
            raise ConfigError(f"distance_clip: only used with a single evader (num_evaders is {self.num_evaders})")

    @property
    def grid_points(self) -> Optional[int]:
        """``G`` of the voronoi evader's sampled cell, or None for the exact cell (``voronoi_grid`` None or
        ``"exact"``)."""
        return None if self.voronoi_grid is None or self.voronoi_grid == "exact" else int(self.voronoi_grid)

    @property
    def multi(self) -> bool:
        """True for multi-evader pursuit (``num_evaders > 1``)."""
        return self.num_evaders > 1

    @property
    def default_catch_radius(self) -> float:
        """``catch_radius`` when the option is ``None``: 0.01 W single, 0.02 W multi.

        The env's ``catch_radius`` is the one in use."""
        return (0.02 if self.multi else 0.01) * self.world_size

    @property
    def external(self) -> bool:
        """True when the evaders take actions in ``step`` (``evader_policy = "external"``)."""
        return self.evader_policy == "external"

    @property
    def observes_evaders(self) -> bool:
        """Whether the observation has the edges into evader nodes (``external`` or ``evader_edges``)."""
        return self.external or self.evader_edges

    @property
    def evader_speed(self) -> float:
        """Evader speed in world units per step."""
        return float(self.evader_speed_ratio) * self.speed

    @property
    def default_velocity_coef(self) -> float:
        return 0.01 if self.multi else 0.1


@attrs.frozen(kw_only=True)
class BoxClusteringConfig(SwarmConfig):
    """Box clustering (Ruede et al. 2021; thesis 7.2): agents push boxes of ``num_clusters`` clusters together.

    - ``num_boxes`` M, ``num_clusters`` C: box ``j`` belongs to cluster ``j % C``; every cluster needs
      at least 2 boxes (``M >= 2 C``).
    - ``box_radius`` (world units): boxes are discs; an agent pushes a box it is closer than this to
      (``None``: 0.04 W, twice the agents' default step, so an agent cannot jump over a box).
    - ``success_distance`` (units of W): an episode counts as a success when it ends with every
      cluster's mean pairwise box distance ``<= success_distance`` (default 0.1).
    - ``approach_coef`` (default 0: the documented reward): adds ``-approach_coef * mean_i min_m d_im / W``
      to the reward, each agent's distance to its nearest box, a dense shaping term that leads exploring
      agents to the boxes (docs/results.md, Box Clustering, "Diagnosis").
    - ``progress_coef`` (default 0: the documented reward): adds ``progress_coef * (D_before - D)``, the
      step's decrease of the summed cluster distance ``D`` (units of W): potential-based shaping with the
      potential ``-progress_coef * D``, so a push toward the cluster pays at once (swarm.boxes).
    - ``agent_rewards`` (default False): also return ``info["agent_reward"] [B, N]``, per-agent rewards
      whose progress term is a difference reward (each agent's own contribution; swarm.boxes), for
      ``ppo.agent_rewards``. The shared reward is unchanged.
    - ``near_box_start`` (default 0: the documented starts): random starts move each agent with this
      probability into a random box (uniform in its disc), so pushes happen from the first step: easier
      starts for a curriculum. The circle start ignores it.
    - ``behind_coef`` (default 0: the documented reward): adds the step's decrease of each agent's distance
      to the nearest push point (behind a box, away from its cluster mates), times ``behind_coef``:
      potential-based shaping that leads agents behind the boxes (swarm.boxes).
    """

    max_steps: int = 200
    min_agents = 1

    num_boxes: int = 6
    num_clusters: int = 2
    box_radius: Optional[float] = None
    success_distance: float = 0.1
    approach_coef: float = 0.0
    progress_coef: float = 0.0
    agent_rewards: bool = False
    near_box_start: float = 0.0
    behind_coef: float = 0.0

    def _check(self) -> None:
        super()._check()
        if not (_is_num(self.approach_coef) and self.approach_coef >= 0):
            raise ConfigError(f"approach_coef: expected a finite number >= 0, got {self.approach_coef!r}")
        if not (_is_num(self.progress_coef) and self.progress_coef >= 0):
            raise ConfigError(f"progress_coef: expected a finite number >= 0, got {self.progress_coef!r}")
        if not (_is_num(self.behind_coef) and self.behind_coef >= 0):
            raise ConfigError(f"behind_coef: expected a finite number >= 0, got {self.behind_coef!r}")
        if not isinstance(self.agent_rewards, bool):
            raise ConfigError(f"agent_rewards: expected true or false, got {self.agent_rewards!r}")
        if not (_is_num(self.near_box_start) and 0 <= self.near_box_start <= 1):
            raise ConfigError(f"near_box_start: expected a probability in [0, 1], got {self.near_box_start!r}")
        if not (_is_int(self.num_clusters) and self.num_clusters >= 1):
            raise ConfigError(f"num_clusters: expected an int >= 1, got {self.num_clusters!r}")
        if not (_is_int(self.num_boxes) and self.num_boxes >= 2 * self.num_clusters):
            raise ConfigError(
                f"num_boxes: expected an int >= 2 * num_clusters = {2 * self.num_clusters} "
                f"(2 boxes per cluster), got {self.num_boxes!r}"
            )
        if self.box_radius is not None and not (_is_num(self.box_radius) and self.box_radius > 0):
            raise ConfigError(
                f"box_radius: expected None or a finite number > 0 (world units), got {self.box_radius!r}"
            )
        if not (_is_num(self.success_distance) and self.success_distance > 0):
            raise ConfigError(
                f"success_distance: expected a finite number > 0 (units of W), got {self.success_distance!r}"
            )

    @property
    def default_box_radius(self) -> float:
        """``box_radius`` when the option is ``None``: 0.04 W (the env's ``box_radius`` is the one in use)."""
        return 0.04 * self.world_size


def build_config(config_class: type[SwarmConfig], name: str, options: dict[str, Any]) -> SwarmConfig:
    """Instantiate ``config_class(**options)``; unknown options raise :class:`ConfigError` listing the valid ones."""
    valid = config_class.option_names()
    for old, new in RENAMED_OPTIONS.items():
        if old in options and old not in valid:
            raise ConfigError(f"{old}: not an option of {name!r}; the option is called {new!r}")
    unknown = [k for k in options if k not in valid]
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(k, valid, n=1)
            hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ConfigError(
            f"unknown option(s) for {name!r}: {', '.join(hints)}; valid options: {', '.join(sorted(valid))}"
        )
    return config_class(**options)
