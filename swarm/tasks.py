"""Rendezvous and dispersion (thesis 5.2.1, 5.2.2): homogeneous observation graphs.

Observation: one :class:`graphblocks.GraphsTuple` of B graphs, world ``b``'s agents at rows
``b N .. b N + N - 1``. Node features ``[B N, F]``: a constant 1, then optionally the own position / W
(``obs_positions``) and the own last velocity / max speed (``obs_velocity``). Edge ``j -> i`` (agent
``i`` observes ``j``) features ``[E, 3]``: ``(p_j - p_i) / W`` (minimum image, "where the neighbour
is, seen from me") and ``|p_j - p_i| / W``. Edges follow the configured culling (:mod:`swarm.culling`).
No global features.

Rewards (see :mod:`swarm.rewards`), shared by the swarm, one per world:

- rendezvous: ``reward = -(c_v v_p + c_d d_p)``, ``v_p = mean_i |a_i|^2``, ``d_p = mean_{i<j} d_ij / W``;
  with ``success_distance`` set, ``terminated`` when every ``d_ij / W < success_distance``.
- dispersion: ``reward = -(c_v v_p + c_d d_p)`` with ``d_p = -S``, ``S`` the spread score of
  ``dispersion_fn``; episodes only end at ``max_steps``.

Info metrics ``[B]``: ``mean_pairwise_distance`` and ``nearest_neighbor_distance`` (units of W),
``velocity_penalty`` (``v_p``), ``distance_penalty`` (``d_p``); dispersion adds ``dispersion_score`` (``S``).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from .config import DispersionConfig, RendezvousConfig
from .env import SwarmEnv
from .geometry import off_diagonal
from .rewards import dispersion_score_from_distances, velocity_penalty

__all__ = ["DispersionEnv", "RendezvousEnv"]


def _distance_metrics(env: SwarmEnv) -> tuple[Tensor, Tensor, Tensor]:
    """Pairwise distances ``[B, N, N]`` (world units), mean over pairs / W ``[B]``, mean nearest-neighbour / W ``[B]``.

    Uses the env's memoized pairwise planes, which the observation's edge features reuse. Minima are
    taken before dividing by W (division by a positive constant keeps the order, so the values equal
    ``min(d / W)`` exactly) to skip a pass over the ``[B, N, N]`` plane.
    """
    N, W = env.num_agents, env.world_size
    d = env._pair_planes()[2]
    mean = d.sum(dim=(1, 2)) / (N * (N - 1) * W)  # as swarm.mean_pairwise_distance
    nn = (off_diagonal(d).amin(-1) / W).mean(-1)
    return d, mean, nn


class RendezvousEnv(SwarmEnv):
    """Rendezvous: N agents should meet at one point. Observation: ``GraphsTuple`` of B graphs.

    ``reward [B] = -(velocity_coef * mean_i |a_i|^2 + distance_coef * mean_{i<j} d_ij / W)``.
    """

    name = "rendezvous"
    config_class = RendezvousConfig

    def _task_evaluate(self, actions: Tensor) -> tuple[Tensor, Tensor, dict[str, Any]]:
        cfg = self.config
        d, mean, nn = _distance_metrics(self)
        vp = velocity_penalty(actions)
        dp = mean
        reward = -(cfg.velocity_weight * vp + cfg.distance_coef * dp)
        if cfg.success_distance is not None:
            terminated = d.amax(dim=(1, 2)) / self.world_size < cfg.success_distance
        else:
            terminated = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        info = {"mean_pairwise_distance": mean, "nearest_neighbor_distance": nn,
                "velocity_penalty": vp, "distance_penalty": dp}
        return reward, terminated, info


class DispersionEnv(SwarmEnv):
    """Dispersion: N agents should spread out. Observation: ``GraphsTuple`` of B graphs.

    ``reward [B] = distance_coef * S - velocity_coef * mean_i |a_i|^2`` with the spread score ``S``
    of ``dispersion_fn`` (:func:`swarm.dispersion_score`), i.e. ``-(v_p + d_p)`` with ``d_p = -S``.
    """

    name = "dispersion"
    config_class = DispersionConfig

    def _task_evaluate(self, actions: Tensor) -> tuple[Tensor, Tensor, dict[str, Any]]:
        cfg = self.config
        d, mean, nn = _distance_metrics(self)
        # "min" is the mean nearest-neighbour distance, already computed (same values as the generic path)
        if cfg.dispersion_fn == "min":
            score = nn
        else:
            score = dispersion_score_from_distances(d / self.world_size, cfg.dispersion_fn)
        vp = velocity_penalty(actions)
        dp = -score
        reward = -(cfg.velocity_weight * vp + cfg.distance_coef * dp)
        terminated = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        info = {"mean_pairwise_distance": mean, "nearest_neighbor_distance": nn,
                "velocity_penalty": vp, "distance_penalty": dp, "dispersion_score": score}
        return reward, terminated, info
