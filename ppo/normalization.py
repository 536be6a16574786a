"""Running mean/std normalizers for graph observations and rewards (SB3 ``VecNormalize`` style).

- :class:`RunningMeanStd`: mean 0, var 1, count ``1e-4`` at the start; parallel (Chan et al.)
  update from a batch's mean, variance and count.
- :class:`GraphNormalizer`: one :class:`RunningMeanStd` per feature field (nodes, edges, globals;
  per node type and edge type for heterogeneous graphs), keyed by the names of
  :func:`graphblocks.feature_fields`. Statistics are shared over all agents
  (every row of a field is one sample); features become ``clip((x - mean) / sqrt(var + eps), +-clip)``.
- :class:`RewardScaler`: one discounted-return accumulator per world,
  ``ret = gamma * ret + r``; the return statistics are updated with ``ret`` and the reward is
  divided by ``sqrt(var + eps)`` (no mean subtraction) and clipped; ``ret`` is reset to 0 where
  an episode ended.
- :class:`ValueNormalizer`: running mean/std of the value targets (MAPPO's value normalization,
  Yu et al. 2022): the critic learns ``(R - mean) / std``, its outputs are mapped back with
  ``v * std + mean`` for GAE, so it need not learn the returns' offset and scale first.

All state is plain tensors, saved with ``state_dict()`` and restored with ``load_state_dict()``
so that evaluation and resumed training use the statistics the model was trained with. The
statistics live on the device of the observations (``device=``, or the example graph's for
:class:`GraphNormalizer`) and are restored onto it, whichever device wrote them.
"""

from __future__ import annotations

from typing import Any, Optional, Union

import torch
from torch import Tensor

from graphblocks import AnyGraph, HeteroGraphsTuple, edge_type_key, feature_fields, replace_features

__all__ = ["GraphNormalizer", "RewardScaler", "RunningMeanStd", "ValueNormalizer"]


class RunningMeanStd:
    """Running mean and variance of ``[..., F]`` samples (float64 statistics of shape ``[F]``)."""

    def __init__(
        self, shape: tuple[int, ...] = (), epsilon: float = 1e-4, device: Union[str, torch.device] = "cpu"
    ) -> None:
        self.mean = torch.zeros(shape, dtype=torch.float64, device=device)
        self.var = torch.ones(shape, dtype=torch.float64, device=device)
        self.count = float(epsilon)

    def update(self, x: Tensor) -> None:
        """Update with a batch ``[rows, *shape]`` (no-op for zero rows)."""
        x = x.detach().to(torch.float64).reshape((-1,) + tuple(self.mean.shape))
        if x.shape[0] == 0:
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        self.update_from_moments(batch_mean, batch_var, x.shape[0])

    def update_from_moments(self, batch_mean: Tensor, batch_var: Tensor, batch_count: int) -> None:
        """Chan et al.'s parallel combination of two sets of moments."""
        delta = batch_mean - self.mean
        total = self.count + batch_count
        new_mean = self.mean + delta * (batch_count / total)
        m_a = self.var * self.count
        m_b = batch_var * batch_count
        m2 = m_a + m_b + delta.pow(2) * (self.count * batch_count / total)
        self.mean = new_mean
        self.var = m2 / total
        self.count = total

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.clone(), "var": self.var.clone(), "count": self.count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore on this instance's device (a checkpoint written on another device loads too)."""
        device = self.mean.device
        self.mean = state["mean"].to(device=device, dtype=torch.float64).clone()
        self.var = state["var"].to(device=device, dtype=torch.float64).clone()
        self.count = float(state["count"])


class GraphNormalizer:
    """Normalize every feature field of observation graphs with its own running statistics.

    ``normalize(graph, update=True)`` first updates the statistics with the graph's rows (when
    ``update``), then returns the normalized graph (same structure, float32 features).
    """

    def __init__(self, example: AnyGraph, clip: float = 10.0, epsilon: float = 1e-8, enabled: bool = True) -> None:
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self.enabled = enabled
        # The statistics live where the observations do (the example's device).
        self.stats: dict[str, RunningMeanStd] = {
            name: RunningMeanStd((x.shape[-1],), device=x.device)
            for name, x in feature_fields(example).items()
            if x is not None
        }
        # Checkpoints written before feature_fields used edge_type_key spelled edges "edges/src-rel->dst".
        self._legacy_keys = (
            {f"edges/{et.src}-{et.rel}->{et.dst}": f"edges/{edge_type_key(et)}" for et in example.edge_types}
            if isinstance(example, HeteroGraphsTuple)
            else {}
        )

    def normalize(self, graph: AnyGraph, update: bool = True) -> AnyGraph:
        if not self.enabled:
            return graph
        fields = feature_fields(graph)
        out: dict[str, Optional[Tensor]] = {}
        for name, x in fields.items():
            if x is None or name not in self.stats:
                out[name] = x
                continue
            rms = self.stats[name]
            if update:
                rms.update(x)
            mean = rms.mean.to(x.dtype)
            std = torch.sqrt(rms.var + self.epsilon).to(x.dtype)
            out[name] = ((x - mean) / std).clamp(-self.clip, self.clip)
        return replace_features(graph, out)

    def state_dict(self) -> dict[str, Any]:
        return {name: rms.state_dict() for name, rms in self.stats.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        state = {self._legacy_keys.get(name, name): value for name, value in state.items()}
        missing = set(self.stats) ^ set(state)
        if missing:
            raise ValueError(f"normalizer state: feature fields differ: {sorted(missing)}")
        for name, rms in self.stats.items():
            rms.load_state_dict(state[name])


class RewardScaler:
    """Scale rewards by the running std of the discounted return, one accumulator per world."""

    def __init__(
        self,
        num_envs: int,
        gamma: float,
        clip: float = 10.0,
        epsilon: float = 1e-8,
        enabled: bool = True,
        device: Union[str, torch.device] = "cpu",
    ) -> None:
        self.gamma = float(gamma)
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self.enabled = enabled
        self.returns = torch.zeros(num_envs, dtype=torch.float64, device=device)
        self.rms = RunningMeanStd((), device=device)

    def __call__(self, reward: Tensor, done: Tensor) -> Tensor:
        """``reward [B]`` of this step and ``done [B]`` (episode ended at this step) -> scaled ``[B]``."""
        if not self.enabled:
            return reward
        self.returns = self.returns * self.gamma + reward.detach().to(torch.float64)
        self.rms.update(self.returns)
        scaled = (reward / torch.sqrt(self.rms.var + self.epsilon).to(reward.dtype)).clamp(-self.clip, self.clip)
        self.returns = torch.where(done, torch.zeros_like(self.returns), self.returns)
        return scaled

    def reset(self) -> None:
        """Forget the running returns (the statistics stay): used when all worlds are reset."""
        self.returns.zero_()

    def state_dict(self) -> dict[str, Any]:
        return {"returns": self.returns.clone(), "rms": self.rms.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.returns = state["returns"].to(device=self.returns.device, dtype=torch.float64).clone()
        self.rms.load_state_dict(state["rms"])


class ValueNormalizer:
    """The critic's targets in units of their running statistics (identity when not ``enabled``).

    ``update(returns)`` adds a batch of value targets to the statistics; ``normalize`` maps targets
    (and old values) into the critic's units, ``denormalize`` maps its outputs back (any shape).
    """

    def __init__(self, epsilon: float = 1e-8, enabled: bool = True, device: Union[str, torch.device] = "cpu") -> None:
        self.epsilon = float(epsilon)
        self.enabled = enabled
        self.rms = RunningMeanStd((), device=device)

    def update(self, returns: Tensor) -> None:
        if self.enabled:
            self.rms.update(returns)

    def _mean_std(self, like: Tensor) -> tuple[Tensor, Tensor]:
        return self.rms.mean.to(like.dtype), torch.sqrt(self.rms.var + self.epsilon).to(like.dtype)

    def normalize(self, x: Tensor) -> Tensor:
        if not self.enabled:
            return x
        mean, std = self._mean_std(x)
        return (x - mean) / std

    def denormalize(self, x: Tensor) -> Tensor:
        if not self.enabled:
            return x
        mean, std = self._mean_std(x)
        return x * std + mean

    def state_dict(self) -> dict[str, Any]:
        return {"rms": self.rms.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rms.load_state_dict(state["rms"])
