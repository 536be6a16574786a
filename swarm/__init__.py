"""swarm: batched, vectorized torch simulators of swarm tasks with graph observations.

One env object steps ``B`` independent worlds of ``N`` agents at once, with tensor ops only (no Python
loop over worlds or agents in ``step``). Tasks (after the thesis, section 5.2, and ma_envs):

- ``"rendezvous"``: gather at one point; ``"dispersion"``: spread out (homogeneous
  :class:`graphblocks.GraphsTuple` observations);
- ``"pursuit"``: catch one (or several, ``num_evaders > 1``) faster scripted evaders
  (:class:`graphblocks.HeteroGraphsTuple` observations, node types ``"agent"``/``"evader"``);
- ``"box_clustering"``: push boxes of C clusters together (node types ``"agent"``/``"box"``).

Quick start::

    import swarm, torch
    env = swarm.make("rendezvous", num_envs=64, num_agents=10, world_size=12.0, max_steps=24)
    obs = env.reset(seed=0)                      # GraphsTuple of 64 graphs
    obs, reward, terminated, truncated, info = env.step(torch.zeros(64, 10, 2))

Module map: :mod:`swarm.env` (base class, dynamics, autoreset rule, task hooks), :mod:`swarm.tasks`
(rendezvous, dispersion), :mod:`swarm.pursuit`, :mod:`swarm.boxes` (box clustering), :mod:`swarm.evaders`
(linear and voronoi evaders),
:mod:`swarm.culling` (neighbour graphs: full, radius with a cell list, kNN), :mod:`swarm.rewards`
(reward terms as pure functions), :mod:`swarm.geometry` (torus, minimum image), :mod:`swarm.config`
(options and defaults), :mod:`swarm.registry` (:func:`make`), :mod:`swarm.baselines` (scripted
policies), :mod:`swarm.render` (episode pictures, GIFs), :mod:`swarm.gym_env` (gymnasium ids
``swarm/Rendezvous-v0``, ``swarm/Dispersion-v0``, ``swarm/Pursuit-v0``, ``swarm/MultiPursuit-v0``,
``swarm/BoxClustering-v0``,
registered on import), :mod:`swarm.pettingzoo_env` (``ParallelEnv``; needs the optional pettingzoo).
User guide: ``docs/swarm.md``.
"""

from . import baselines, render
from .baselines import (
    Policy,
    chase_policy,
    gather_policy,
    herd_policy,
    hop_limited_chase_policy,
    random_policy,
    spread_policy,
    voronoi_pursuit_policy,
)
from .boxes import BOX, BOX_TO_AGENT, BoxClusteringEnv, box_pushes, cluster_mean_distances
from .config import (
    DISPERSION_FUNCTIONS,
    EVADER_POLICIES,
    PURSUIT_DISTANCES,
    SCRIPTED_EVADER_POLICIES,
    START_MODES,
    AllPairsConfig,
    BoxClusteringConfig,
    DispersionConfig,
    PursuitConfig,
    RendezvousConfig,
    SwarmConfig,
    build_config,
)
from .culling import (
    CULLING_METHODS,
    KNN_METHODS,
    RADIUS_METHODS,
    bipartite_edges,
    bipartite_edges_from_distances,
    edge_features,
    full_edges,
    knn_edges,
    knn_edges_from_distances,
    knn_edges_from_neighbors,
    knn_neighbors,
    knn_uses_cell_list,
    radius_edges,
    radius_edges_from_distances,
    uses_cell_list,
)
from .env import EDGE_FEATURE_SIZE, SwarmEnv
from .errors import ActionError, ConfigError
from .evaders import linear_step, ridge_directions, voronoi_directions
from .geometry import (
    circle_positions,
    minimum_image,
    off_diagonal,
    off_diagonal_view,
    pairwise_distances,
    pairwise_planes,
    pairwise_vectors,
    relative_vectors,
    stack_columns,
    uniform_positions,
    vector_norm,
    wrap,
)
from .pursuit import AGENT, AGENT_TO_AGENT, AGENT_TO_EVADER, EVADER, EVADER_TO_AGENT, EVADER_TO_EVADER, PursuitEnv
from .registry import ENVS, GYM_IDS, config_options, make, register_gym_envs
from .render import Trajectory, render_animation, render_episode, rollout
from .rewards import (
    PAIRWISE_METHODS,
    all_pairs_closer,
    dispersion_score,
    dispersion_score_from_distances,
    evader_distances,
    mean_pairwise_distance,
    nearest_neighbor_distance,
    pair_means_chunked,
    pair_means_sampled,
    sample_pairs,
    velocity_penalty,
)
from .tasks import AllPairsEnv, DispersionEnv, RendezvousEnv

register_gym_envs()  # gymnasium ids (entry point strings: swarm.gym_env is imported by gymnasium.make)

# Adapters, imported on first use (pettingzoo is optional; neither is needed by the batched envs).
_LAZY = {
    "SwarmGymEnv": "gym_env",
    "graph_instance": "gym_env",
    "graph_space": "gym_env",
    "SwarmParallelEnv": "pettingzoo_env",
    "parallel_env": "pettingzoo_env",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    # building envs
    "ENVS",
    "GYM_IDS",
    "register_gym_envs",
    "build_config",
    "config_options",
    "make",
    # envs
    "AllPairsEnv",
    "BoxClusteringEnv",
    "DispersionEnv",
    "PursuitEnv",
    "RendezvousEnv",
    "SwarmEnv",
    # configs and option values
    "AllPairsConfig",
    "BoxClusteringConfig",
    "DISPERSION_FUNCTIONS",
    "DispersionConfig",
    "EVADER_POLICIES",
    "PAIRWISE_METHODS",
    "PURSUIT_DISTANCES",
    "PursuitConfig",
    "RendezvousConfig",
    "SCRIPTED_EVADER_POLICIES",
    "START_MODES",
    "SwarmConfig",
    # errors
    "ActionError",
    "ConfigError",
    # observation graph layout
    "AGENT",
    "AGENT_TO_AGENT",
    "AGENT_TO_EVADER",
    "BOX",
    "BOX_TO_AGENT",
    "EDGE_FEATURE_SIZE",
    "EVADER",
    "EVADER_TO_AGENT",
    "EVADER_TO_EVADER",
    # culling
    "CULLING_METHODS",
    "KNN_METHODS",
    "RADIUS_METHODS",
    "bipartite_edges",
    "edge_features",
    "full_edges",
    "knn_edges",
    "knn_neighbors",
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
    "all_pairs_closer",
    "box_pushes",
    "cluster_mean_distances",
    "dispersion_score",
    "dispersion_score_from_distances",
    "evader_distances",
    "linear_step",
    "mean_pairwise_distance",
    "nearest_neighbor_distance",
    "pair_means_chunked",
    "pair_means_sampled",
    "ridge_directions",
    "sample_pairs",
    "velocity_penalty",
    "voronoi_directions",
    # pairwise geometry building blocks (the envs' per-step fast paths)
    "bipartite_edges_from_distances",
    "knn_edges_from_distances",
    "knn_edges_from_neighbors",
    "knn_uses_cell_list",
    "off_diagonal",
    "off_diagonal_view",
    "pairwise_planes",
    "radius_edges_from_distances",
    "stack_columns",
    "uses_cell_list",
    # adapters (imported on first use)
    "SwarmGymEnv",
    "SwarmParallelEnv",
    "graph_instance",
    "graph_space",
    "parallel_env",
    # scripted baselines
    "Policy",
    "baselines",
    "chase_policy",
    "gather_policy",
    "herd_policy",
    "hop_limited_chase_policy",
    "random_policy",
    "spread_policy",
    "voronoi_pursuit_policy",
    # rendering
    "Trajectory",
    "render",
    "render_animation",
    "render_episode",
    "rollout",
]
