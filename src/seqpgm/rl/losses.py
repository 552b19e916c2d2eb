"""Pure loss and advantage functions shared by every on-policy algorithm."""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = [
    "DENSITY_EPS",
    "density_log_prob",
    "density_log_prob_slope",
    "discounted_returns",
    "gae",
    "normalize_advantages",
    "ppo_clip_loss",
    "ppo_clip_loss_and_gradient",
]

DENSITY_EPS = 1e-5
"""The ε of DAC's repository's PPO log-probability ``log(p + ε)`` (``log_prob =
"density_plus_1e-5"``)."""
_LOG_DENSITY_EPS = math.log(DENSITY_EPS)


def density_log_prob(log_prob: torch.Tensor) -> torch.Tensor:
    """``log(p + 1e-5)`` of the log-density ``log p``, as DAC's repository fed PPO's ratio for
    PPOC, AHP and DAC's low MDP (p is the action *density*).

    Its gradient is p/(p + ε) times that of ``log p`` (:func:`density_log_prob_slope`): ≈ 1
    where p ≫ ε, ≈ 0 where p ≪ ε, as at initialisation with many action dimensions (a
    17-dimensional unit Gaussian's density at a typical draw is ≈ 2.5e-8).
    """
    return torch.logaddexp(log_prob, torch.full_like(log_prob, _LOG_DENSITY_EPS))


def density_log_prob_slope(log_prob: torch.Tensor) -> torch.Tensor:
    """d density_log_prob / d log p = p / (p + ε), elementwise."""
    return torch.sigmoid(log_prob - _LOG_DENSITY_EPS)


def discounted_returns(
    rewards: torch.Tensor, dones: torch.Tensor, bootstrap: torch.Tensor, gamma: float
) -> torch.Tensor:
    """Bootstrapped discounted returns ``R_t = r_t + γ (1 − d_t) R_{t+1}``, ``R_T`` the
    bootstrap value (no GAE): OC's n-step returns, and the critic target of ``value_target =
    "discounted_return"`` (DAC's repository's ``ret = r + γ·m·ret``). Shapes (T, N), (T, N),
    (N,) → (T, N).

    GAE with λ = 1 on zero values is exactly this recursion.
    """
    zeros = torch.zeros_like(rewards)
    returns, _ = gae(rewards, zeros, dones, bootstrap, gamma, 1.0)
    return returns


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_values: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a rollout (Schulman et al. 2016).

    ``δ_t = r_t + γ (1 − d_t) V_{t+1} − V_t`` and ``A_t = δ_t + γ λ (1 − d_t) A_{t+1}``.

    Parameters
    ----------
    rewards, dones : Tensor, shape (T, N)
        Reward after step t, and 1.0 where the episode ended at step t (terminated, or
        truncated with the bootstrap already added to the reward).
    values : Tensor, shape (T, N) or (T, N, K)
        Value estimates of step t; K value streams (e.g. SA's skill and action values) share
        one pass.
    last_values : Tensor, shape (N,) or (N, K)
        Values of the state after the last step (used where that step did not end an episode).
    gamma, lam : float
        Discount γ and GAE λ.

    Returns
    -------
    advantages, returns : Tensor, the shape of ``values``
        ``returns = advantages + values``, the critic's regression target.
    """
    extra = values.dim() - rewards.dim()
    shape = rewards.shape + (1,) * extra
    not_done = (1.0 - dones.double()).reshape(shape).numpy()
    v = values.double().numpy()
    next_values = np.concatenate([v[1:], last_values.double().numpy()[None]], axis=0)
    # everything but the recursion is vectorised; the loop does one multiply-add per step
    deltas = rewards.double().reshape(shape).numpy() + gamma * not_done * next_values - v
    decay = gamma * lam * not_done
    advantages = np.empty_like(deltas)
    running = np.zeros_like(deltas[0])
    for t in range(deltas.shape[0] - 1, -1, -1):
        running = deltas[t] + decay[t] * running
        advantages[t] = running
    adv = torch.from_numpy(advantages).to(values.dtype)
    return adv, adv + values


def normalize_advantages(advantages: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Zero mean, unit standard deviation over the whole batch (as DAC's PPO does).

    A batch of one sample (a run's last, shortened rollout can be that small) has no spread:
    it is only centred.
    """
    centred = advantages - advantages.mean()
    if advantages.numel() < 2:
        return centred
    return centred / (advantages.std() + eps)


def ppo_clip_loss(
    log_prob: torch.Tensor,
    old_log_prob: torch.Tensor,
    advantages: torch.Tensor,
    clip: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """PPO's clipped surrogate objective, as a loss to minimise (Schulman et al. 2017).

    Returns
    -------
    loss : Tensor, scalar
        ``−mean(min(r·A, clip(r, 1 − ε, 1 + ε)·A))`` with ``r = exp(log_prob − old_log_prob)``.
    approx_kl : Tensor, scalar
        ``mean((r − 1) − log r)``, a low-variance estimate of KL(old ‖ new).
    clip_fraction : Tensor, scalar
        Share of samples whose ratio was clipped.
    """
    log_ratio = log_prob - old_log_prob
    ratio = log_ratio.exp()
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip, 1.0 + clip) * advantages
    loss = -torch.minimum(unclipped, clipped).mean()
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clip_fraction = ((ratio - 1.0).abs() > clip).float().mean()
    return loss, approx_kl, clip_fraction


def ppo_clip_loss_and_gradient(
    log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantage: torch.Tensor, clip: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`ppo_clip_loss` with its gradient written out, for the hand-written update paths:
    losses, approximate KLs, clip fractions (each per column) and dLoss/d(log_prob).

    Inputs are (B, S): the S policies' streams side by side, one pass for all. The surrogate
    min(r·A, clip(r)·A) passes r·A to the log-probability where the unclipped term is the
    smaller or the two are equal (inside the clip range), else nothing.
    """
    log_ratio = log_prob - old_log_prob
    ratio = log_ratio.exp()
    unclipped = ratio * advantage
    clipped = ratio.clamp(1.0 - clip, 1.0 + clip) * advantage
    loss = -torch.minimum(unclipped, clipped).mean(0)
    excess = ratio - 1.0
    approx_kl = (excess - log_ratio).mean(0)
    clip_fraction = (excess.abs() > clip).float().mean(0)  # as ppo_clip_loss
    grad = torch.where(unclipped <= clipped, unclipped, 0.0).mul_(-1.0 / log_prob.shape[0])
    return loss, approx_kl, clip_fraction, grad
