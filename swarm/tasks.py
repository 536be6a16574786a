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

Info metrics ``[B]`` (``env.metric_names``): ``mean_pairwise_distance`` and ``nearest_neighbor_distance``
(units of W), ``velocity_penalty`` (``v_p``), ``distance_penalty`` (``d_p``); dispersion adds
``dispersion_score`` (``S``). ``env.episode_success(info)``: rendezvous is solved when the mean pairwise
distance is at most ``RendezvousEnv.solved_distance = 0.02`` (W); dispersion defines no success (``None``).
"""

from __future__ import annotations

from typing import Any, Optional

import torch
from torch import Tensor

from .config import AllPairsConfig, DispersionConfig, RendezvousConfig
from .env import SwarmEnv
from .geometry import off_diagonal
from .rewards import (
    all_pairs_closer,
    dispersion_score_from_distances,
    pair_means_chunked,
    pair_means_sampled,
    sample_pairs,
    velocity_penalty,
)

__all__ = ["AllPairsEnv", "DispersionEnv", "RendezvousEnv"]


class AllPairsEnv(SwarmEnv):
    """Base of rendezvous and dispersion: the all-pairs reward terms and the distance metrics.

    ``pairwise_method`` (resolved from the config's ``"auto"``: ``"dense"``, ``"chunked"`` or
    ``"sampled"``, see :class:`swarm.AllPairsConfig`) says how the all-pairs terms are computed.
    """

    config: AllPairsConfig

    def __init__(self, config: Optional[AllPairsConfig] = None, **options: Any) -> None:
        super().__init__(config, **options)
        cfg = self.config
        method = cfg.pairwise_method
        if method == "auto":
            N = cfg.num_agents
            if self._uses_pair_planes():
                method = "dense"
            elif cfg.pairwise_pairs >= N * (N - 1) // 2 or self._needs_exact_pairs():  # every pair fits the budget
                method = "chunked"
            else:
                method = "sampled"
        self.pairwise_method: str = method
        self._pairs = (
            sample_pairs(cfg.num_agents, cfg.pairwise_partners, seed=0, device=self.device)
            if method == "sampled"
            else None
        )

    metric_names: tuple[str, ...] = (
        "mean_pairwise_distance",
        "nearest_neighbor_distance",
        "velocity_penalty",
        "distance_penalty",
    )

    def _needs_exact_pairs(self) -> bool:
        """Whether a pair term of this task has no sampled form (dispersion "max")."""
        return False

    def _outcome(
        self, actions: Tensor, mean: Tensor, nn: Tensor, dp: Tensor, terminated: Tensor, **extra: Tensor
    ) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """``reward = -(c_v v_p + c_d d_p)``, ``terminated`` and the metrics (:attr:`metric_names`)."""
        vp = velocity_penalty(actions)
        reward = -(self.velocity_coef * vp + self.config.distance_coef * dp)
        info = {
            "mean_pairwise_distance": mean,
            "nearest_neighbor_distance": nn,
            "velocity_penalty": vp,
            "distance_penalty": dp,
            **extra,
        }
        return reward, terminated, info

    def _distance_metrics(self, fn: Optional[str] = None) -> tuple[Tensor, Tensor, Optional[Tensor]]:
        """``[B]`` mean over pairs / W, mean nearest-neighbour distance / W, and the dispersion score of ``fn``.

        Dense: from the env's memoized pairwise planes, which the observation's edge features reuse;
        minima are taken before dividing by W (division by a positive constant keeps the order, so the
        values equal ``min(d / W)`` exactly) to skip a pass over the ``[B, N, N]`` plane. Else the
        nearest neighbours come from a cell list (the kNN culling's own table when there is one) and
        the pair means from :func:`swarm.pair_means_chunked` / :func:`swarm.pair_means_sampled`.
        """
        N, W = self.num_agents, self.world_size
        if self.pairwise_method == "dense":
            d = self._pair_planes()[2]
            mean = d.sum(dim=(1, 2)) / (N * (N - 1) * W)  # as swarm.mean_pairwise_distance
            nn = (off_diagonal(d).amin(-1) / W).mean(-1)
            if fn is None:
                score = None
            elif fn == "min":  # the mean nearest-neighbour distance, already computed
                score = nn
            else:
                score = dispersion_score_from_distances(d / W, fn)
            return mean, nn, score
        k = (self.config.k or 1) if self.config.culling == "knn" and not self._uses_pair_planes() else 1
        nn = (self._knn(k)[1][..., 0] / W).mean(-1)
        fns = ("x",) if fn in (None, "min", "x") else ("x", fn)
        if self.pairwise_method == "chunked":
            means = pair_means_chunked(self.positions, W, self.torus, fns)
        else:
            assert self._pairs is not None  # drawn in __init__ for the sampled method
            means = pair_means_sampled(self.positions, W, self.torus, fns, self._pairs)
        score = None if fn is None else nn if fn == "min" else means[fn]
        return means["x"], nn, score


class RendezvousEnv(AllPairsEnv):
    """Rendezvous: N agents should meet at one point. Observation: ``GraphsTuple`` of B graphs.

    ``reward [B] = -(velocity_coef * mean_i |a_i|^2 + distance_coef * mean_{i<j} d_ij / W)``.
    """

    name = "rendezvous"
    config_class = RendezvousConfig
    config: RendezvousConfig
    #: An episode is solved when its final mean pairwise distance is at most this (units of W), the
    #: criterion of the thesis' proof of concept (:meth:`episode_success`).
    solved_distance = 0.02
    success_name = "solved"

    def episode_success(self, info: dict[str, Any]) -> Tensor:
        """Solved: the mean pairwise distance is at most :attr:`solved_distance` (0.02 W)."""
        return info["mean_pairwise_distance"] <= self.solved_distance

    def task_outcome(self, actions: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        cfg = self.config
        mean, nn, _ = self._distance_metrics()
        if cfg.success_distance is not None and self.pairwise_method == "dense":
            terminated = self._pair_planes()[2].amax(dim=(1, 2)) / self.world_size < cfg.success_distance
        elif cfg.success_distance is not None:
            terminated = all_pairs_closer(self.positions, self.world_size, self.torus, cfg.success_distance)
        else:
            terminated = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        return self._outcome(actions, mean, nn, mean, terminated)


class DispersionEnv(AllPairsEnv):
    """Dispersion: N agents should spread out. Observation: ``GraphsTuple`` of B graphs.

    ``reward [B] = distance_coef * S - velocity_coef * mean_i |a_i|^2`` with the spread score ``S``
    of ``dispersion_fn`` (:func:`swarm.dispersion_score`), i.e. ``-(v_p + d_p)`` with ``d_p = -S``.
    """

    name = "dispersion"
    config_class = DispersionConfig
    config: DispersionConfig
    # No success criterion (episode_success is None): the spread score has no target value to reach.
    metric_names = AllPairsEnv.metric_names + ("dispersion_score",)

    def _needs_exact_pairs(self) -> bool:
        return self.config.dispersion_fn == "max"

    def task_outcome(self, actions: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        mean, nn, score = self._distance_metrics(self.config.dispersion_fn)
        assert score is not None  # a dispersion_fn always gives a score
        terminated = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        return self._outcome(actions, mean, nn, -score, terminated, dispersion_score=score)
