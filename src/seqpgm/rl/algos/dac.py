"""DAC+PPO: the double actor-critic (Zhang & Whiteson 2019), PPO in two augmented MDPs, as
DAC's repository ran it after its December 2019 fix (REFERENCE.md, "Baselines").

* High MDP — state (s, o⁻), action o, policy the mixture π̂(o | s, o⁻) of eq. 2.6 (β enters
  only through it), value V(s, o⁻) = Σ_o π̂_old(o | s, o⁻) Q_O(s, o) with the mixture of the
  rollout held fixed, entropy bonus 0.01 on π̂.
* Low MDP — state (s, o), action a, policy π(a | s, o), value Q_O(s, o), no entropy bonus.

Both take GAE on their own values (:func:`~seqpgm.rl.option_losses.two_stream_gae`), each
normalised on its own, and regress their own value on their own return (the upstream bug
regressed the two swapped). Every update runs PPO on both, 5 epochs each, in a random order
drawn from the training generator, with one Adam.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.rl.algos._option_baseline import OptionBaseline, OptionBaselineConfig
from seqpgm.rl.algos._option_gradients import (
    OptionGradientPlan,
    at_rows,
    clipped_gaussian_terms,
    value_terms,
)
from seqpgm.rl.algos.base import OnPolicyConfig
from seqpgm.rl.losses import normalize_advantages, ppo_clip_loss, ppo_clip_loss_and_gradient
from seqpgm.rl.nets import gaussian_entropy, gaussian_log_prob
from seqpgm.rl.option_losses import mixture_probabilities, two_stream_gae

__all__ = ["DAC", "DACConfig"]

# each named for its MDP: the high one's π̂ and V(s, o⁻), the low one's π(a | s, o) and Q_O
HIGH_STATS = ("high_policy_loss", "high_value_loss", "high_entropy", "high_approx_kl")
LOW_STATS = (
    "low_policy_loss",
    "low_value_loss",
    "low_entropy",
    "low_approx_kl",
    "low_clip_fraction",
)
MDPS = ("high", "low")
TINY = torch.finfo(torch.float32).tiny  # log π̂ of an option whose probability underflowed


@dataclass
class DACConfig(OptionBaselineConfig):
    """PPO's settings with 5 epochs per augmented MDP and π̂'s entropy bonus."""

    epochs: int = 5  # redefined: per MDP
    option_entropy_coef: float = 0.01

    def validate(self) -> None:
        super().validate()
        self._check_coefficients("option_entropy_coef")


class DAC(OptionBaseline):
    """``DAC("Hopper-v5", seed=0).learn(1_000_000)``; 4 options, 64-64 tanh bodies."""

    config_class: ClassVar[type[OnPolicyConfig]] = DACConfig
    algo_name: ClassVar[str] = "dac"
    update_stats: ClassVar[tuple[str, ...]] = (
        *HIGH_STATS,
        *LOW_STATS,
        "high_first",
        "termination_rate",
    )
    config: DACConfig

    def _complete_rollout(self, store: dict[str, torch.Tensor]) -> None:
        shape = store["option"].shape
        out = self.net(store["obs"].reshape(-1, self.obs_dim))
        option = store["option"].reshape(-1)
        rows = torch.arange(option.numel())
        mixture = self._mixture(out, store["prev_option"].reshape(-1))
        action = store["action"].reshape(-1, self.action_dim)
        fields = {
            "high_log_prob": mixture[rows, option].clamp(min=TINY).log(),
            "high_value": (mixture * out.values).sum(-1),
            "low_log_prob": self._ratio_log_prob(
                gaussian_log_prob(action, out.mean[rows, option], out.std[option])
            ),
            "low_value": out.values[rows, option],
        }
        for name, value in fields.items():
            store[name] = value.reshape(shape)
        store["mixture"] = mixture.reshape(*shape, -1)

    def _state_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        return self._mixture_value(obs, env_index)

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.config
        high_adv, high_ret, low_adv, low_ret = two_stream_gae(
            batch["reward"],
            batch["done"],
            batch["high_value"],
            batch["low_value"],
            batch["last_value"],
            c.gamma,
            c.gae_lambda,
        )
        high_ret = self._critic_targets(batch, high_ret)
        low_ret = self._critic_targets(batch, low_ret)
        size = high_adv.numel()
        common = {
            "obs": batch["obs"].reshape(size, -1),
            "option": batch["option"].reshape(size),
        }
        batches = {
            "high": {
                **common,
                "prev_option": batch["prev_option"].reshape(size),
                "old_mixture": batch["mixture"].reshape(size, -1),
                "old_log_prob": batch["high_log_prob"].reshape(size),
                "advantage": normalize_advantages(high_adv.reshape(size)),
                "return": high_ret.reshape(size),
            },
            "low": {
                **common,
                "action": batch["action"].reshape(size, -1),
                "old_log_prob": batch["low_log_prob"].reshape(size),
                "advantage": normalize_advantages(low_adv.reshape(size)),
                "return": low_ret.reshape(size),
            },
        }
        losses = {
            "high": (self._gradient_step(self._high_loss, self._analytic_high_loss), HIGH_STATS),
            "low": (self._gradient_step(self._low_loss, self._analytic_low_loss), LOW_STATS),
        }
        stats: dict[str, float] = {}
        order = torch.randperm(2, generator=self.generator).tolist()
        for index in order:
            loss, names = losses[MDPS[index]]
            stats.update(self._train_epochs(batches[MDPS[index]], loss, names, epochs=c.epochs))
        stats["high_first"] = float(order[0] == 0)
        stats["termination_rate"] = self._termination_rate(batch)
        return stats

    def _high_loss(self, minibatch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """PPO on the high MDP: π̂'s clipped ratio, its entropy, V(s, o⁻) on the high return."""
        c = self.config
        out = self.net(minibatch["obs"])
        option = minibatch["option"]
        mixture = self._mixture(out, minibatch["prev_option"])
        log_mixture = mixture.clamp(min=TINY).log()
        log_prob = log_mixture[torch.arange(option.numel()), option]
        policy_loss, kl, _ = ppo_clip_loss(
            log_prob, minibatch["old_log_prob"], minibatch["advantage"], c.clip_range
        )
        entropy = -(mixture * log_mixture).sum(-1).mean()
        value = (minibatch["old_mixture"] * out.values).sum(-1)
        value_loss = (value - minibatch["return"]).pow(2).mean()
        loss = policy_loss + c.value_coef * value_loss - c.option_entropy_coef * entropy
        return loss, torch.stack([policy_loss, value_loss, entropy, kl]).detach()

    def _low_loss(self, minibatch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """PPO on the low MDP: the option's Gaussian, Q_O(s, o) on the low return."""
        c = self.config
        out = self.net(minibatch["obs"])
        option = minibatch["option"]
        rows = torch.arange(option.numel())
        std = out.std[option]
        log_prob = self._ratio_log_prob(
            gaussian_log_prob(minibatch["action"], out.mean[rows, option], std)
        )
        policy_loss, kl, clipped = ppo_clip_loss(
            log_prob, minibatch["old_log_prob"], minibatch["advantage"], c.clip_range
        )
        value_loss = (out.values[rows, option] - minibatch["return"]).pow(2).mean()
        entropy = gaussian_entropy(std).mean()
        loss = policy_loss + c.value_coef * value_loss - c.entropy_coef * entropy
        return loss, torch.stack([policy_loss, value_loss, entropy, kl, clipped]).detach()

    def _analytic_high_loss(
        self, plan: OptionGradientPlan, minibatch: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        """:meth:`_high_loss`'s terms and statistics, its gradient written through ``plan``."""
        c = self.config
        out = plan.forward(minibatch["obs"], actions=False)  # π̂ reads no action
        option, prev = minibatch["option"], minibatch["prev_option"]
        n = option.numel()
        rows = plan.rows(n)
        at_start, prev_index = self._previous(prev)
        probs = out.option_logits.softmax(-1)
        beta = out.beta[rows, prev_index]
        mixture = mixture_probabilities(beta, probs, prev, at_start)
        log_mixture = mixture.clamp(min=TINY).log()
        chosen = mixture[rows, option]
        policy_loss, kl, _, d_log_prob = ppo_clip_loss_and_gradient(
            log_mixture[rows, option],
            minibatch["old_log_prob"],
            minibatch["advantage"],
            c.clip_range,
        )
        entropy = -(mixture * log_mixture).sum(-1).mean()
        # dLoss/dπ̂: the log at the chosen option, and −c·H with dH/dπ̂_j = −(log π̂_j + 1);
        # where the clamp at TINY held, the log passes no gradient
        kept = mixture >= TINY
        d_mixture = (c.option_entropy_coef / n) * (log_mixture + kept)
        d_mixture[rows, option] += torch.where(kept[rows, option], d_log_prob / chosen, 0.0)
        old_mixture = minibatch["old_mixture"]
        error = (old_mixture * out.values).sum(-1) - minibatch["return"]
        value_loss = error.pow(2).mean()
        # π̂ = (1 − β')·1[o = o⁻] + β'·π_O with β' = β(s, o⁻), and 1 at an episode's start
        keep = at_rows(probs, rows, prev_index, (~at_start).to(probs.dtype))
        d_beta = torch.where(at_start, 0.0, (d_mixture * (probs - keep)).sum(-1))
        d_probs = torch.where(at_start, 1.0, beta)[:, None] * d_mixture
        d_logits = probs * (d_probs - (probs * d_probs).sum(-1, keepdim=True))
        plan.backward(
            out,
            d_beta=at_rows(out.beta, rows, prev_index, d_beta),
            d_logits=d_logits,
            d_values=old_mixture * ((2.0 * c.value_coef / n) * error)[:, None],
        )
        return torch.stack([policy_loss, value_loss, entropy, kl])

    def _analytic_low_loss(
        self, plan: OptionGradientPlan, minibatch: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        """:meth:`_low_loss`'s terms and statistics, its gradient written through ``plan``."""
        c = self.config
        out = plan.forward(minibatch["obs"], options=False)  # π(a | s, o) and Q_O only
        option = minibatch["option"]
        rows = plan.rows(option.numel())
        actions = clipped_gaussian_terms(
            out,
            option,
            rows,
            minibatch["action"],
            minibatch["old_log_prob"],
            minibatch["advantage"],
            c.clip_range,
            c.entropy_coef,
            self.density_log_prob,
        )
        value_loss, d_values = value_terms(
            out.values, rows, option, minibatch["return"], c.value_coef
        )
        plan.backward(
            out, option=option, d_mean=actions.d_mean, d_std=actions.d_std, d_values=d_values
        )
        stats = [actions.policy_loss, value_loss, actions.entropy, actions.approx_kl]
        return torch.stack([*stats, actions.clip_fraction])
