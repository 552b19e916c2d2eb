"""PPOC: the option-critic architecture with PPO on the intra-option policies (Klissarov et
al. 2017), as DAC's repository ran it (REFERENCE.md, "Baselines").

Advantages are GAE on Q_O(s_t, o_t) (δ_t = r_t + γ Q_O(s_{t+1}, o_{t+1}) − Q_O(s_t, o_t),
bootstrapped at truncations and the rollout's end from V(s, o) = Σ π̂ Q_O), normalised per
update. One summed loss per minibatch, 10 epochs:

* PPO-clip on the intra-option Gaussian π(a | s, o_t);
* plain policy gradient on π_O at every step, −log π_O(o_t | s_t)·A_t, with an entropy bonus
  (0.01) on π_O;
* the termination loss β(s_t, o_{t−1})·(Q_O(s_t, o_{t−1}) − Σ_o π_O(o | s_t) Q_O(s_t, o) + ξ),
  ξ = 0.01, masked at episode starts (eq. 2.21);
* 0.5·(Q_O(s_t, o_t) − return)².
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.rl.algos._option_baseline import OPTION_FIELDS, OptionBaseline, OptionBaselineConfig
from seqpgm.rl.algos._option_gradients import (
    OptionGradientPlan,
    clipped_gaussian_terms,
    termination_terms,
    value_terms,
)
from seqpgm.rl.algos.base import OnPolicyConfig
from seqpgm.rl.losses import ppo_clip_loss
from seqpgm.rl.nets import gaussian_entropy, gaussian_log_prob
from seqpgm.rl.option_losses import termination_loss

__all__ = ["PPOC", "PPOCConfig"]

STAT_NAMES = (
    "policy_loss",
    "skill_policy_loss",
    "termination_loss",
    "value_loss",
    "skill_entropy",
    "entropy",
    "approx_kl",
    "clip_fraction",
)


@dataclass
class PPOCConfig(OptionBaselineConfig):
    """PPO's settings plus π_O's entropy bonus and the termination regulariser ξ."""

    option_entropy_coef: float = 0.01
    termination_reg: float = 0.01

    def validate(self) -> None:
        super().validate()
        self._check_coefficients("option_entropy_coef", "termination_reg")


class PPOC(OptionBaseline):
    """``PPOC("Hopper-v5", seed=0).learn(1_000_000)``; 4 options, 64-64 tanh bodies."""

    config_class: ClassVar[type[OnPolicyConfig]] = PPOCConfig
    algo_name: ClassVar[str] = "ppoc"
    update_stats: ClassVar[tuple[str, ...]] = (*STAT_NAMES, "termination_rate")
    config: PPOCConfig

    def _complete_rollout(self, store: dict[str, torch.Tensor]) -> None:
        shape = store["option"].shape
        out = self.net(store["obs"].reshape(-1, self.obs_dim))
        option = store["option"].reshape(-1)
        rows = torch.arange(option.numel())
        action = store["action"].reshape(-1, self.action_dim)
        log_prob = gaussian_log_prob(action, out.mean[rows, option], out.std[option])
        store["log_prob"] = self._ratio_log_prob(log_prob).reshape(shape)
        store["value"] = out.values[rows, option].reshape(shape)

    def _state_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        return self._mixture_value(obs, env_index)

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        flat = self._gae_batch(batch, OPTION_FIELDS)
        step = self._gradient_step(self._minibatch_loss, self._analytic_loss)
        stats = self._train_epochs(flat, step, STAT_NAMES)
        return {**stats, "termination_rate": self._termination_rate(batch)}

    def _minibatch_loss(
        self, minibatch: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.config
        out = self.net(minibatch["obs"])
        option, prev = minibatch["option"], minibatch["prev_option"]
        rows = torch.arange(option.numel())
        std = out.std[option]
        log_prob = self._ratio_log_prob(
            gaussian_log_prob(minibatch["action"], out.mean[rows, option], std)
        )
        advantage = minibatch["advantage"]
        policy_loss, kl, clipped = ppo_clip_loss(
            log_prob, minibatch["old_log_prob"], advantage, c.clip_range
        )
        option_log_probs = out.option_logits.log_softmax(-1)
        option_probs = option_log_probs.exp()
        option_loss = -(option_log_probs[rows, option] * advantage).mean()
        option_entropy = -(option_probs * option_log_probs).sum(-1).mean()
        q = out.values
        at_start, prev_index = self._previous(prev)
        baseline = (option_probs * q).sum(-1)
        term_advantage = q[rows, prev_index] - baseline + c.termination_reg
        term_loss = termination_loss(out.beta[rows, prev_index], term_advantage, at_start)
        value_loss = (q[rows, option] - minibatch["return"]).pow(2).mean()
        entropy = gaussian_entropy(std).mean()
        loss = (
            policy_loss
            + option_loss
            + term_loss
            + c.value_coef * value_loss
            - c.option_entropy_coef * option_entropy
            - c.entropy_coef * entropy
        )
        stats = [policy_loss, option_loss, term_loss, value_loss, option_entropy, entropy, kl]
        return loss, torch.stack([*stats, clipped]).detach()

    def _analytic_loss(
        self, plan: OptionGradientPlan, minibatch: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        """:meth:`_minibatch_loss`'s terms and statistics, its gradient written through
        ``plan``."""
        c = self.config
        out = plan.forward(minibatch["obs"])
        option, prev = minibatch["option"], minibatch["prev_option"]
        n = option.numel()
        rows = plan.rows(n)
        advantage = minibatch["advantage"]
        actions = clipped_gaussian_terms(
            out,
            option,
            rows,
            minibatch["action"],
            minibatch["old_log_prob"],
            advantage,
            c.clip_range,
            c.entropy_coef,
            self.density_log_prob,
        )
        option_log_probs = out.option_logits.log_softmax(-1)
        option_probs = option_log_probs.exp()
        option_loss = -(option_log_probs[rows, option] * advantage).mean()
        option_entropy_rows = -(option_probs * option_log_probs).sum(-1)
        # d/dlogit_j: of −A·log p_o, −A·([j = o] − p_j); of −c·H, c·p_j·(log p_j + H)
        d_logits = option_probs * (advantage / n)[:, None]
        d_logits[rows, option] -= advantage / n
        d_logits += (
            (c.option_entropy_coef / n)
            * option_probs
            * (option_log_probs + option_entropy_rows[:, None])
        )
        q = out.values
        at_start, prev_index = self._previous(prev)
        term_advantage = q[rows, prev_index] - (option_probs * q).sum(-1) + c.termination_reg
        term_loss, d_beta = termination_terms(out, rows, prev_index, term_advantage, at_start)
        value_loss, d_values = value_terms(q, rows, option, minibatch["return"], c.value_coef)
        plan.backward(
            out,
            option=option,
            d_mean=actions.d_mean,
            d_std=actions.d_std,
            d_beta=d_beta,
            d_logits=d_logits,
            d_values=d_values,
        )
        stats = [
            actions.policy_loss,
            option_loss,
            term_loss,
            value_loss,
            option_entropy_rows.mean(),
            actions.entropy,
            actions.approx_kl,
        ]
        return torch.stack([*stats, actions.clip_fraction])
