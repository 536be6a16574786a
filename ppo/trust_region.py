"""Trust Region Layers (Otto et al., ICLR 2021) for the diagonal Gaussian policy; ``algo.name = "trl"``.

PPO keeps the new policy near the old one by clipping the importance ratio. TRL instead projects the
Gaussian of every sample onto a trust region around the old Gaussian (the policy of the rollout, fixed
for the whole update), differentiably, and optimizes the plain importance-weighted surrogate of the
*projected* policy. A regression loss pulls the network's own output toward its projection, so that the
unprojected policy, which acts in the next rollout, stays inside the trust region too.

Distances between ``N(mu, diag(sigma^2))`` and the old ``N(mu_o, diag(sigma_o^2))``, per sample (sums over
the ``D`` action dimensions), mean and covariance parts apart, each with its own bound:

    mean  (w2, frob)  maha = sum((mu - mu_o)^2 / sigma_o^2)          (the Mahalanobis distance in the old metric)
    mean  (kl)        maha / 2                                       (the mean part of the KL)
    cov   kl          0.5 sum(r - 1 - log r),  r = sigma^2 / sigma_o^2
    cov   w2          sum((sigma / sigma_o - 1)^2)                   (W2 of the covariances, old-precision scaled)
    cov   frob        sum((sigma^2 - sigma_o^2)^2)                   (squared Frobenius norm of the difference)

Projections: the nearest Gaussian (in the same distance) inside the bound; a sample inside is unchanged,
one outside ends on it. Closed forms for diagonal covariances:

    mean:  mu_p = mu_o + (mu - mu_o) sqrt(mean_bound / d_mean)                    (all three projections)
    w2:    sigma_p = sigma_o + (sigma - sigma_o) sqrt(cov_bound / d_cov)
    frob:  sigma_p^2 = sigma_o^2 + (sigma^2 - sigma_o^2) sqrt(cov_bound / d_cov)
    kl:    1 / sigma_p^2 = (1 - w) / sigma^2 + w / sigma_o^2, with w in (0, 1) where d_cov(sigma_p) = cov_bound

The KL covariance projection has no closed form: its Lagrange multiplier ``eta = w / (1 - w)`` (the paper's
notation) solves a one-dimensional equation per sample, which the reference implementation hands to a
numerical optimizer (C++, NLopt) with a hand-written backward pass. Here :func:`kl_interpolation_weight`
bisects ``w`` (the KL part falls monotonically from ``d_cov`` at ``w = 0`` to 0 at ``w = 1``) without
gradients and gives it the gradient of one Newton step from there, ``dw/dsigma = -(df/dsigma) / (df/dw)``
(the implicit function theorem), so autograd differentiates the whole projection.

Entropy control (optional, ``algo.entropy_schedule``): a lower bound on the entropy of the projected policy
that falls from the initial entropy ``H_0`` to ``D * entropy_target`` over the run, ``linear`` or ``exp``
(``target + (H_0 - target) * temperature^(10 t / T)``); below it the std is scaled up by
``exp((bound - H) / D)``, after the trust-region projection (the reference's defaults).

This policy's std is state-independent (``log_std [D]`` in :mod:`ppo.policy`), so its projection is the
same for every sample: the regression loss covers the mean only, and after each update ``log_std`` takes
the projected value (as the reference does for a non-contextual std).
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .algorithm import value_loss
from .policy import LOG_SQRT_2PI, gaussian_entropy, gaussian_log_prob

__all__ = [
    "PROJECTIONS",
    "cov_distance",
    "entropy_bound",
    "initial_entropy",
    "kl_interpolation_weight",
    "mean_distance",
    "project_cov",
    "project_entropy",
    "project_mean",
    "trl_loss",
]

PROJECTIONS = ("kl", "w2", "frob")

#: Bisection steps of the KL projection's weight: the interval halves each time, 2^-64 is below float64's
#: resolution of w in (0, 1).
KL_BISECTION_STEPS = 64


# ----------------------------------------------------------------------------- distances


def mean_distance(mean: Tensor, old_mean: Tensor, old_std: Tensor, projection: str) -> Tensor:
    """Mean part of the trust-region distance, ``[..., D] -> [...]`` (shapes broadcast; see the module doc)."""
    maha = ((mean - old_mean) / old_std).pow(2).sum(-1)
    return 0.5 * maha if projection == "kl" else maha


def cov_distance(std: Tensor, old_std: Tensor, projection: str) -> Tensor:
    """Covariance part of the trust-region distance, ``[..., D] -> [...]`` (shapes broadcast)."""
    if projection == "kl":
        ratio = (std / old_std).pow(2)
        return 0.5 * (ratio - 1.0 - ratio.log()).sum(-1)
    if projection == "w2":
        return (std / old_std - 1.0).pow(2).sum(-1)
    if projection == "frob":
        return (std.pow(2) - old_std.pow(2)).pow(2).sum(-1)
    raise ValueError(f"projection: expected one of {list(PROJECTIONS)}, got {projection!r}")


def _step_scale(distance: Tensor, bound: float) -> Tensor:
    """``sqrt(bound / distance)``, ``[...] -> [..., 1]``, where the distance exceeds the bound (else 1; the
    clamp keeps the unused branch's gradient finite)."""
    return torch.sqrt(bound / distance.clamp_min(bound)).unsqueeze(-1)


# ----------------------------------------------------------------------------- projections


def project_mean(mean: Tensor, old_mean: Tensor, old_std: Tensor, projection: str, bound: float) -> Tensor:
    """The mean step scaled onto the bound where it leaves it: ``mu_o + (mu - mu_o) sqrt(bound / d_mean)``;
    ``mean`` itself (bit for bit) where it is inside."""
    distance = mean_distance(mean, old_mean, old_std, projection)
    projected = old_mean + (mean - old_mean) * _step_scale(distance, bound)
    return torch.where((distance > bound).unsqueeze(-1), projected, mean)


def project_cov(std: Tensor, old_std: Tensor, projection: str, bound: float) -> Tensor:
    """The projected std ``[..., D]`` (shapes broadcast): W2 interpolates the std, Frobenius the variance,
    KL the precision (:func:`kl_interpolation_weight`); ``std`` itself where it is inside the bound."""
    distance = cov_distance(std, old_std, projection)
    if projection == "w2":
        projected = old_std + (std - old_std) * _step_scale(distance, bound)
    elif projection == "frob":
        old_var = old_std.pow(2)
        projected = (old_var + (std.pow(2) - old_var) * _step_scale(distance, bound)).sqrt()
    else:
        w = kl_interpolation_weight(std, old_std, bound).unsqueeze(-1)
        projected = ((1.0 - w) / std.pow(2) + w / old_std.pow(2)).rsqrt()
    return torch.where((distance > bound).unsqueeze(-1), projected, std)


def kl_interpolation_weight(std: Tensor, old_std: Tensor, bound: float) -> Tensor:
    """``w [...]`` of the KL covariance projection: 0 inside the bound, else the root of ``f(w) = bound``.

    ``f(w) = 0.5 sum(p_o / p_w - 1 + log(p_w / p_o))`` is the KL covariance part of the precision
    ``p_w = (1 - w) p + w p_o`` (``p = 1 / sigma^2``), and ``df/dw = -0.5 (1 - w) sum((p - p_o)^2 / p_w^2)``.
    The root is bisected in float64 without gradients; the gradient is that of one Newton step from it,
    ``dw = -df / (df/dw)``, the implicit derivative (the step's value, ~0, is left out: in float32 it is
    rounding noise).
    """
    precision, old_precision = std.pow(-2), old_std.pow(-2)
    outside = cov_distance(std, old_std, "kl") > bound
    with torch.no_grad():
        p, p_o = torch.broadcast_tensors(precision.double(), old_precision.double())
        low = torch.zeros(p.shape[:-1], dtype=torch.float64, device=p.device)
        high = torch.ones_like(low)
        for _ in range(KL_BISECTION_STEPS):
            middle = 0.5 * (low + high)
            p_w = p + middle.unsqueeze(-1) * (p_o - p)
            too_far = 0.5 * (p_o / p_w - 1.0 + (p_w / p_o).log()).sum(-1) > bound
            low, high = torch.where(too_far, middle, low), torch.where(too_far, high, middle)
        root = (0.5 * (low + high)).to(std.dtype)
    p_w = precision + root.unsqueeze(-1) * (old_precision - precision)
    f = 0.5 * (old_precision / p_w - 1.0 + (p_w / old_precision).log()).sum(-1)
    slope = (-0.5 * (1.0 - root) * ((precision - old_precision) / p_w).pow(2).sum(-1)).detach()
    newton_step = -(f - bound) / torch.where(outside, slope, -torch.ones_like(slope))
    w = root + (newton_step - newton_step.detach())  # the value of the root, the gradient of the Newton step
    return torch.where(outside, w, torch.zeros_like(w))


# ----------------------------------------------------------------------------- entropy control


def entropy_bound(
    schedule: str,
    iteration: int,
    num_iterations: int,
    initial_entropy: float,
    target_entropy: float,
    temperature: float,
) -> Optional[float]:
    """The lower entropy bound of iteration ``iteration`` (of ``num_iterations``), ``None`` for ``"none"``.

    ``linear``: ``H_0 + (t / T) (target - H_0)``; ``exp``: ``target + (H_0 - target) temperature^(10 t / T)``,
    both from ``initial_entropy`` (H_0, at t = 0) to ``target_entropy`` (the whole policy's, all dimensions).
    """
    if schedule == "none":
        return None
    progress = iteration / num_iterations
    if schedule == "linear":
        return initial_entropy + progress * (target_entropy - initial_entropy)
    if schedule == "exp":
        return target_entropy + (initial_entropy - target_entropy) * temperature ** (10.0 * progress)
    raise ValueError(f"entropy_schedule: expected none, linear or exp, got {schedule!r}")


def project_entropy(std: Tensor, bound: Optional[float]) -> Tensor:
    """``std [..., D]`` scaled up by ``exp((bound - H) / D)`` where its entropy ``H`` is below ``bound``."""
    if bound is None:
        return std
    entropy = gaussian_entropy(std.log(), std.shape[:-1])
    scale = torch.exp((bound - entropy).clamp_min(0.0) / std.shape[-1])
    return std * scale.unsqueeze(-1)


# ----------------------------------------------------------------------------- loss


def trl_loss(
    new_mean: Tensor,
    new_std: Tensor,
    old_mean: Tensor,
    old_std: Tensor,
    actions: Tensor,
    old_log_prob: Tensor,
    advantages: Tensor,
    new_values: Tensor,
    old_values: Tensor,
    returns: Tensor,
    *,
    projection: str,
    mean_bound: float,
    cov_bound: float,
    trust_region_coef: float,
    min_entropy: Optional[float],
    clip_coef: float,
    clip_vloss: bool,
    vf_coef: float,
    ent_coef: float,
) -> tuple[Tensor, dict[str, Tensor]]:
    """The TRL objective to minimize, and diagnostics.

    ``new_mean``, ``old_mean``, ``actions``: ``[A, D]``; ``new_std``, ``old_std``: ``[D]`` or ``[A, D]`` (the old
    Gaussians are the rollout's, detached); ``old_log_prob``, ``advantages``: ``[A]``; the values as in
    :func:`ppo.algorithm.ppo_loss`.

    - projected policy: ``mu_p = project_mean(...)``, ``sigma_p = project_entropy(project_cov(...), min_entropy)``
    - policy: ``-mean(A r)`` with ``r = pi_p(a) / pi_old(a)``, no clipping (the projection bounds the step)
    - trust region: ``trust_region_coef * mean(d_mean(mu, stop_grad(mu_p); stop_grad(sigma_p)))``
    - loss: ``policy - ent_coef * entropy(pi_p) + vf_coef * value + trust region``
    """
    proj_mean = project_mean(new_mean, old_mean, old_std, projection, mean_bound)
    proj_std = project_entropy(project_cov(new_std, old_std, projection, cov_bound), min_entropy)
    new_log_prob = gaussian_log_prob(actions, proj_mean, proj_std.log())
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    pg_loss = -(advantages * ratio).mean()

    entropy = gaussian_entropy(proj_std.log(), new_mean.shape[0]).mean()
    regression = mean_distance(new_mean, proj_mean.detach(), proj_std.detach(), projection).mean()
    trust_region_loss = trust_region_coef * regression
    v_loss = value_loss(new_values, old_values, returns, clip_coef, clip_vloss)
    loss = pg_loss - ent_coef * entropy + vf_coef * v_loss + trust_region_loss
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()  # the k3 estimator, as in ppo_loss
        d_mean = mean_distance(new_mean, old_mean, old_std, projection)
        d_cov = cov_distance(new_std, old_std, projection)
    stats = {
        "policy_loss": pg_loss.detach(),
        "value_loss": v_loss.detach(),
        "entropy": entropy.detach(),
        "approx_kl": approx_kl,
        "trust_region_loss": trust_region_loss.detach(),
        "mean_distance": d_mean.mean(),  # of the unprojected policy from the old one
        "cov_distance": d_cov.mean(),
        "mean_projected": (d_mean > mean_bound).float().mean(),  # fraction of samples moved onto the bound
        "cov_projected": (d_cov > cov_bound).float().mean(),
    }
    return loss, stats


def initial_entropy(log_std_init: float, action_size: int) -> float:
    """Entropy of the initial policy (every std ``exp(log_std_init)``): ``D (0.5 + log sqrt(2 pi) + log_std)``."""
    return action_size * (0.5 + LOG_SQRT_2PI + log_std_init)
