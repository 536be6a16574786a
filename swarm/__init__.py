"""swarm: batched, vectorized torch simulators of swarm tasks with graph observations.

One env object steps ``B`` independent worlds of ``N`` agents at once, with tensor ops only (no Python
loop over worlds or agents in ``step``). Tasks (after the thesis, section 5.2, and ma_envs):

- ``"rendezvous"``: gather at one point; ``"dispersion"``: spread out (homogeneous
  :class:`graphblocks.GraphsTuple` observations);
- ``"pursuit"``: catch one (or several, ``num_evaders > 1``) faster scripted evaders
  (:class:`graphblocks.HeteroGraphsTuple` observations, node types ``"agent"``/``"evader"``).

Quick start::

    import swarm, torch
    env = swarm.make("rendezvous", num_envs=64, num_agents=10, world_size=12.0, max_steps=24)
    obs = env.reset(seed=0)                      # GraphsTuple of 64 graphs
    obs, reward, terminated, truncated, info = env.step(torch.zeros(64, 10, 2))

Module map: :mod:`swarm.env` (base class, dynamics, autoreset rule), :mod:`swarm.tasks` (rendezvous,
dispersion), :mod:`swarm.pursuit`, :mod:`swarm.evaders` (linear and voronoi evaders),
:mod:`swarm.culling` (neighbour graphs: full, radius with a cell list, kNN), :mod:`swarm.rewards`
(reward terms as pure functions), :mod:`swarm.geometry` (torus, minimum image), :mod:`swarm.config`
(options and defaults), :mod:`swarm.registry` (:func:`make`).
"""

from .config import (
    DISPERSION_FUNCTIONS,
    EVADER_POLICIES,
    PURSUIT_DISTANCES,
    START_MODES,
    DispersionConfig,
    PursuitConfig,
    RendezvousConfig,
    SwarmConfig,
)
from .culling import (
    CULLING_METHODS,
    RADIUS_METHODS,
    bipartite_edges,
    edge_features,
    full_edges,
    knn_edges,
    radius_edges,
)
from .env import EDGE_FEATURE_SIZE, SwarmEnv
from .errors import ActionError, ConfigError
from .evaders import linear_step, voronoi_directions
from .geometry import (
    circle_positions,
    minimum_image,
    pairwise_distances,
    pairwise_vectors,
    relative_vectors,
    uniform_positions,
    vector_norm,
    wrap,
)
from .pursuit import AGENT, AGENT_TO_AGENT, EVADER, EVADER_TO_AGENT, PursuitEnv
from .registry import ENVS, build_config, config_options, make
from .rewards import (
    dispersion_score,
    dispersion_score_from_distances,
    evader_distances,
    mean_pairwise_distance,
    nearest_neighbor_distance,
    velocity_penalty,
)
from .tasks import DispersionEnv, RendezvousEnv

__all__ = [
    # building envs
    "ENVS",
    "build_config",
    "config_options",
    "make",
    # envs
    "DispersionEnv",
    "PursuitEnv",
    "RendezvousEnv",
    "SwarmEnv",
    # configs and option values
    "DISPERSION_FUNCTIONS",
    "DispersionConfig",
    "EVADER_POLICIES",
    "PURSUIT_DISTANCES",
    "PursuitConfig",
    "RendezvousConfig",
    "START_MODES",
    "SwarmConfig",
    # errors
    "ActionError",
    "ConfigError",
    # observation graph layout
    "AGENT",
    "AGENT_TO_AGENT",
    "EDGE_FEATURE_SIZE",
    "EVADER",
    "EVADER_TO_AGENT",
    # culling
    "CULLING_METHODS",
    "RADIUS_METHODS",
    "bipartite_edges",
    "edge_features",
    "full_edges",
    "knn_edges",
    "radius_edges",
    # geometry
    "circle_positions",
    "minimum_image",
    "pairwise_distances",
    "pairwise_vectors",
    "relative_vectors",
    "uniform_positions",
    "vector_norm",
    "wrap",
    # rewards and evaders
    "dispersion_score",
    "dispersion_score_from_distances",
    "evader_distances",
    "linear_step",
    "mean_pairwise_distance",
    "nearest_neighbor_distance",
    "velocity_penalty",
    "voronoi_directions",
]
