"""AHP+PPO: the option hierarchy as one augmented policy over (b, o, a), trained with PPO
(Levy & Shimkin 2011's augmented hierarchical policy, as DAC's repository ran it;
REFERENCE.md, "Baselines").

Per step, b ~ Bernoulli(β(s, o⁻)) (b = 1 at an episode's start); where b = 1, o ~ π_O(· | s)
(it may equal o⁻), else o = o⁻; a ~ π(· | s, o). The critic is U_O(s, o⁻), with one more output,
U_O(s, start), for an episode's first step. Advantages are GAE on U_O:
δ_t = r_t + γ U_O(s_{t+1}, o_t) − U_O(s_t, o_{t−1}), normalised per update; one PPO-clip on the
joint probability p(b | s, o⁻)·p(o | s, b)·π(a | s, o) (:func:`~seqpgm.rl.option_losses.
ahp_log_prob`) plus 0.5·(U_O(s_t, o_{t−1}) − return)², 10 epochs, no entropy bonus.

Upstream departures not copied: p(b) is left out where b was forced (an episode's start), and
the update uses β(s, o⁻) as the rollout did (the upstream update used β(s, o)).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.rl.algos._option_baseline import OPTION_FIELDS, OptionBaseline
from seqpgm.rl.algos._option_gradients import (
    OptionGradientPlan,
    at_rows,
    gaussian_entropy_terms,
    gaussian_terms,
    value_terms,
)
from seqpgm.rl.losses import density_log_prob_slope, ppo_clip_loss, ppo_clip_loss_and_gradient
from seqpgm.rl.nets import gaussian_entropy, gaussian_log_prob
from seqpgm.rl.option_losses import ahp_log_prob
from seqpgm.rl.option_nets import OptionOutputs

__all__ = ["AHP"]

STAT_NAMES = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")


class AHP(OptionBaseline):
    """``AHP("Hopper-v5", seed=0).learn(1_000_000)``; 4 options, 64-64 tanh bodies."""

    algo_name: ClassVar[str] = "ahp"
    update_stats: ClassVar[tuple[str, ...]] = (*STAT_NAMES, "termination_rate")

    def _value_outputs(self) -> int:
        return self.config.num_options + 1  # U_O(s, o⁻) for o⁻ = 0 … M − 1, and the start

    def _joint_log_prob(
        self,
        out: OptionOutputs,
        prev: torch.Tensor,
        option: torch.Tensor,
        termination: torch.Tensor,
        action: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """log p(b, o, a | s, o⁻) and the std of each row's option."""
        rows = torch.arange(option.numel())
        at_start, prev_index = self._previous(prev)
        beta = out.beta[rows, prev_index]
        std = out.std[option]
        action_log_prob = gaussian_log_prob(action, out.mean[rows, option], std)
        log_probs = out.option_logits.log_softmax(-1)
        joint = ahp_log_prob(beta, log_probs, option, termination, at_start, action_log_prob)
        return self._ratio_log_prob(joint), std

    def _complete_rollout(self, store: dict[str, torch.Tensor]) -> None:
        shape = store["option"].shape
        out = self.net(store["obs"].reshape(-1, self.obs_dim))
        prev = store["prev_option"].reshape(-1)
        joint, _ = self._joint_log_prob(
            out,
            prev,
            store["option"].reshape(-1),
            store["termination"].reshape(-1),
            store["action"].reshape(-1, self.action_dim),
        )
        store["log_prob"] = joint.reshape(shape)
        store["value"] = out.values[torch.arange(prev.numel()), prev].reshape(shape)

    def _state_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        previous = torch.from_numpy(self.options.previous[env_index])
        return self.net(obs).values[torch.arange(previous.numel()), previous]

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
        prev = minibatch["prev_option"]
        joint, std = self._joint_log_prob(
            out, prev, minibatch["option"], minibatch["termination"], minibatch["action"]
        )
        policy_loss, kl, clipped = ppo_clip_loss(
            joint, minibatch["old_log_prob"], minibatch["advantage"], c.clip_range
        )
        value = out.values[torch.arange(prev.numel()), prev]
        value_loss = (value - minibatch["return"]).pow(2).mean()
        entropy = gaussian_entropy(std).mean()
        loss = policy_loss + c.value_coef * value_loss - c.entropy_coef * entropy
        return loss, torch.stack([policy_loss, value_loss, entropy, kl, clipped]).detach()

    def _analytic_loss(
        self, plan: OptionGradientPlan, minibatch: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        """:meth:`_minibatch_loss`'s terms and statistics, its gradient written through
        ``plan``."""
        c = self.config
        out = plan.forward(minibatch["obs"])
        prev, option, b = minibatch["prev_option"], minibatch["option"], minibatch["termination"]
        n = option.numel()
        rows = plan.rows(n)
        at_start, prev_index = self._previous(prev)
        gaussian = gaussian_terms(out, option, rows, minibatch["action"])
        option_log_probs = out.option_logits.log_softmax(-1)
        beta = out.beta[rows, prev_index]
        joint = ahp_log_prob(beta, option_log_probs, option, b, at_start, gaussian.log_prob)
        policy_loss, kl, clipped, d_joint = ppo_clip_loss_and_gradient(
            self._ratio_log_prob(joint),
            minibatch["old_log_prob"],
            minibatch["advantage"],
            c.clip_range,
        )
        if self.density_log_prob:  # the chain rule through log(p + ε): p/(p + ε)
            d_joint = d_joint * density_log_prob_slope(joint)
        entropy, d_std = gaussian_entropy_terms(out, gaussian, option, d_joint, c.entropy_coef)
        # d joint / d logit_j = b·([j = o] − p_j)
        d_chosen = d_joint * b
        d_logits = option_log_probs.exp() * -d_chosen[:, None]
        d_logits[rows, option] += d_chosen
        # d log p(b) / dβ = b/β − (1 − b)/(1 − β); the clamps at `tiny` pass none; 0 at a start
        tiny = torch.finfo(beta.dtype).tiny
        d_log_b = torch.where(beta >= tiny, b / beta, 0.0) - torch.where(
            1 - beta >= tiny, (1 - b) / (1 - beta), 0.0
        )
        d_beta = torch.where(at_start, 0.0, d_joint * d_log_b)
        value_loss, d_values = value_terms(
            out.values, rows, prev, minibatch["return"], c.value_coef
        )
        plan.backward(
            out,
            option=option,
            d_mean=d_joint[:, None] * gaussian.d_mean,
            d_std=d_std,
            d_beta=at_rows(out.beta, rows, prev_index, d_beta),
            d_logits=d_logits,
            d_values=d_values,
        )
        return torch.stack([policy_loss, value_loss, entropy, kl, clipped])
