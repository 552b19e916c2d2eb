"""The soft actor-critic losses as pure functions (Haarnoja et al. 2018; docs/off-policy-sa.md).

Flat SAC and off-policy Skill-Action (:mod:`seqpgm.rl.algos.sac`, :mod:`seqpgm.rl.algos.sa_sac`)
both call these; each is unit-tested against autograd of the written equation. Equation numbers
(S.n) are those of docs/off-policy-sa.md, which ties them to the thesis' (eq. 2.28-2.30).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "arrival_soft_value",
    "soft_q_target",
    "squashed_gaussian",
    "temperature_loss",
    "twin_critic_loss",
]

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
"""The range the actor's log standard deviation is clamped to (as Stable-Baselines3's SAC)."""
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def squashed_gaussian(
    mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """A reparameterised draw of the tanh-squashed Gaussian and its log density (eq. S.6).

    ``u = mean + exp(log_std)·noise``, ``a = tanh(u)`` and
    ``log π(a) = log N(u; mean, std) − Σ_j log(1 − tanh²(u_j))``, the change of variables
    through tanh. The correction is computed as ``2 (log 2 − u − softplus(−2u))``, exactly
    ``log(1 − tanh² u)`` without its cancellation at large |u| (Stable-Baselines3 adds 1e-6
    inside the log instead).

    Parameters
    ----------
    mean, log_std : Tensor, shape (..., A)
        The Gaussian before the squashing.
    noise : Tensor, shape (..., A)
        Standard normal draws.

    Returns
    -------
    action : Tensor, shape (..., A), in (−1, 1)
    log_prob : Tensor, shape (...)
        Summed over the A action dimensions.
    """
    u = mean + log_std.exp() * noise
    # (u − mean) / std is the noise itself: the same value and the same total derivative
    log_normal = (-0.5 * noise.square() - log_std - _LOG_SQRT_2PI).sum(-1)
    log_jacobian = (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
    return torch.tanh(u), log_normal - log_jacobian


def soft_q_target(
    reward: torch.Tensor, bootstrap: torch.Tensor, next_value: torch.Tensor, gamma: float
) -> torch.Tensor:
    """The critics' regression target ``y = r + γ (1 − d) V(s')`` (eq. S.3, S.5).

    Parameters
    ----------
    reward : Tensor, shape (B,)
    bootstrap : Tensor, shape (B,)
        1 − d: 0 where the transition ended the task (a termination; with
        ``time_limit = "terminal"`` a time-limit cut too), 1 where ``s'`` continues it.
    next_value : Tensor, shape (B,)
        The soft value of the next (augmented) state, from the target critics.
    gamma : float

    Returns
    -------
    Tensor, shape (B,)
    """
    return reward + gamma * bootstrap * next_value


def twin_critic_loss(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``½ Σ_i mean_b (Q_i − y)²`` over the twin critics (eq. S.4; Stable-Baselines3's form).

    Parameters
    ----------
    q : Tensor, shape (K, B)
        Each of the K critics at the stored transitions.
    target : Tensor, shape (B,)
        :func:`soft_q_target`, treated as a constant.
    """
    return 0.5 * (q - target.detach()).square().mean(-1).sum()


def arrival_soft_value(
    skill_log_probs: torch.Tensor, action_values: torch.Tensor, skill_alpha: torch.Tensor | float
) -> torch.Tensor:
    """The soft skill value upon arrival (eq. S.2, the soft form of thesis eq. 2.28).

    ``V(s, ô_prev) = Σ_o π_O(o | s, ô_prev) [V_A(s, ô_o) − α_O log π_O(o | s, ô_prev)]``,
    exactly over the M skills.

    Parameters
    ----------
    skill_log_probs : Tensor, shape (B, M)
        log π_O(o | s, ô_prev) (a log-softmax).
    action_values : Tensor, shape (B, M)
        V_A(s, ô_o) of each skill o (eq. S.1).
    skill_alpha : Tensor or float
        α_O, the skill policy's temperature.

    Returns
    -------
    Tensor, shape (B,)
    """
    probs = skill_log_probs.exp()
    return (probs * (action_values - skill_alpha * skill_log_probs)).sum(-1)


def temperature_loss(
    log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float
) -> torch.Tensor:
    """``−log α · mean(log π + H̄)`` with the log-probabilities held constant (eq. S.8).

    Its gradient in log α is ``−mean(log π) − H̄ = H(π) − H̄``: descending it raises α while
    the policy's entropy is below the target H̄ and lowers it while above. (Stable-Baselines3
    and the SAC paper's appendix tune α through log α the same way.)

    Parameters
    ----------
    log_alpha : Tensor, shape ()
    log_prob : Tensor, shape (B,)
        log π of the current policy's draws (or their expectation, per state).
    target_entropy : float
        H̄ (nats).
    """
    return -(log_alpha * (log_prob.detach() + target_entropy)).mean()
