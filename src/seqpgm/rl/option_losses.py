"""Pure loss and advantage functions of the option baselines (beside :mod:`seqpgm.rl.losses`).

Notation: M options; o⁻ is the option of the previous step (a start token at an episode's first
step, marked by ``at_start``), β(s, o⁻) its termination probability in the current state s,
π_O(o | s) the inter-option policy, Q_O(s, o) the option-value critic.
"""

from __future__ import annotations

import torch

from seqpgm.rl.losses import discounted_returns, gae

__all__ = [
    "ahp_log_prob",
    "discounted_returns",
    "mixture_probabilities",
    "termination_loss",
    "two_stream_gae",
]


def mixture_probabilities(
    beta_previous: torch.Tensor,
    option_probs: torch.Tensor,
    previous: torch.Tensor,
    at_start: torch.Tensor,
) -> torch.Tensor:
    """The master policy of the call-and-return model, thesis eq. 2.6:
    ``π̂(o | s, o⁻) = (1 − β(s, o⁻))·1[o = o⁻] + β(s, o⁻)·π_O(o | s)``, and π_O at an episode's
    start. Each row sums to one.

    Parameters
    ----------
    beta_previous : Tensor, shape (B,)
        β(s, o⁻) of each row's previous option (ignored where ``at_start``).
    option_probs : Tensor, shape (B, M)
        π_O(· | s).
    previous : Tensor of int64, shape (B,)
        o⁻ (any value where ``at_start``, e.g. the start token M).
    at_start : Tensor of bool, shape (B,)

    Returns
    -------
    Tensor, shape (B, M)
    """
    beta = torch.where(at_start, torch.ones_like(beta_previous), beta_previous)[:, None]
    keep = torch.zeros_like(option_probs)
    index = previous.clamp(max=option_probs.shape[1] - 1)[:, None]
    keep.scatter_(1, index, (~at_start)[:, None].to(option_probs.dtype))
    return (1.0 - beta) * keep + beta * option_probs


def termination_loss(
    beta_previous: torch.Tensor, advantage_previous: torch.Tensor, at_start: torch.Tensor
) -> torch.Tensor:
    """The termination loss of the option-critic architecture (thesis eq. 2.21):
    ``mean(β(s, o⁻)·A(s, o⁻)·(1 − at_start))`` with the advantage held fixed.

    Its gradient descent raises β where ``advantage_previous`` — Q_O(s, o⁻) − V(s) plus the
    termination regulariser — is negative: an option ends where continuing it is worse than
    choosing again. An episode's first step has no previous option and gives no gradient.
    """
    mask = (~at_start).to(beta_previous.dtype)
    return (beta_previous * advantage_previous.detach() * mask).mean()


def ahp_log_prob(
    beta_previous: torch.Tensor,
    option_log_probs: torch.Tensor,
    option: torch.Tensor,
    termination: torch.Tensor,
    at_start: torch.Tensor,
    action_log_prob: torch.Tensor,
) -> torch.Tensor:
    """log p(b, o, a | s, o⁻) of AHP's joint action: the termination b ~ Bernoulli(β(s, o⁻)),
    then o ~ π_O(· | s) where b = 1 (else o = o⁻), then a ~ π(· | s, o).

    At an episode's start b is 1 by construction, so p(b) is not part of the probability (the
    upstream code multiplied it in).

    Parameters
    ----------
    beta_previous : Tensor, shape (B,)
    option_log_probs : Tensor, shape (B, M)
        log π_O(· | s).
    option : Tensor of int64, shape (B,)
    termination : Tensor, shape (B,)
        b as 1.0 / 0.0.
    at_start : Tensor of bool, shape (B,)
    action_log_prob : Tensor, shape (B,)
        log π(a | s, o).
    """
    tiny = torch.finfo(beta_previous.dtype).tiny
    b = termination.to(beta_previous.dtype)
    log_b = (
        b * beta_previous.clamp(min=tiny).log()
        + (1 - b) * (1 - beta_previous).clamp(min=tiny).log()
    )
    log_b = torch.where(at_start, torch.zeros_like(log_b), log_b)
    chosen = option_log_probs.gather(1, option[:, None]).squeeze(1)
    return log_b + b * chosen + action_log_prob


def two_stream_gae(
    rewards: torch.Tensor,
    dones: torch.Tensor,
    high_value: torch.Tensor,
    low_value: torch.Tensor,
    last_value: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """GAE in DAC's two augmented MDPs, in one pass.

    * high MDP (state (s, o⁻), action o): values V(s_t, o_{t−1}) = Σ_o π̂(o | s_t, o_{t−1})
      Q_O(s_t, o), so δ^H_t = r_t + γ V(s_{t+1}, o_t) − V(s_t, o_{t−1});
    * low MDP (state (s, o), action a): values Q_O(s_t, o_t), δ^L_t = r_t + γ Q_O(s_{t+1},
      o_{t+1}) − Q_O(s_t, o_t).

    Both bootstrap from ``last_value`` = V(s_T, o_{T−1}) (the expectation over the next option
    of the low MDP's Q_O(s_T, o_T)).

    Returns
    -------
    high_advantage, high_return, low_advantage, low_return : Tensor, shape (T, N)
        Each return is its MDP's own critic target (advantage + its own values).
    """
    values = torch.stack([high_value, low_value], dim=-1)
    advantages, returns = gae(rewards, values, dones, last_value[:, None].expand(-1, 2), gamma, lam)
    return advantages[..., 0], returns[..., 0], advantages[..., 1], returns[..., 1]
