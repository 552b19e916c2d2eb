"""Soft actor-critic (Haarnoja et al. 2018), the flat baseline of off-policy Skill-Action.

One gradient step on a replay minibatch of (s, a, r, s', 1 − d) (docs/off-policy-sa.md, eq. S.3-S.9
with one skill):

* target: ``y = r + γ (1 − d) [min_i Q'_i(s', a') − α log π(a' | s')]``, a' ~ π(· | s') drawn
  afresh, Q'_i the target critics;
* critics: ``½ Σ_i mean (Q_i(s, a) − y)²``;
* actor: ``mean [α log π(ã | s) − min_i Q_i(s, ã)]`` with ã = tanh(μ + σ ε) reparameterised
  (the critics' weights held constant);
* temperature: ``−log α · mean(log π(ã | s) + H̄)``, H̄ = −dim(A) by default;
* Polyak: ``θ' ← (1 − τ) θ' + τ θ``.

α is ``exp(log α)`` as it was before the step, in all three losses.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.rl.algos.off_policy import OffPolicyAlgorithm, OffPolicyConfig
from seqpgm.rl.sac_losses import (
    soft_q_target,
    squashed_gaussian,
    temperature_loss,
    twin_critic_loss,
)
from seqpgm.rl.sac_nets import SACNet

__all__ = ["SAC", "STAT_NAMES"]

STAT_NAMES = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "entropy", "q_mean")
"""Means over an iteration's gradient steps; ``entropy`` is −mean log π(ã | s)."""


class SAC(OffPolicyAlgorithm):
    """Soft actor-critic with twin critics and an automatically tuned temperature.

    ``SAC("Pendulum-v1", seed=0).learn(10_000)``; ``predict(obs, deterministic=True)`` takes
    tanh of the Gaussian's mean. Hyper-parameters: :class:`OffPolicyConfig` (Stable-Baselines3's
    defaults).
    """

    config_class: ClassVar[type[OffPolicyConfig]] = OffPolicyConfig
    algo_name: ClassVar[str] = "sac"
    update_stats: ClassVar[tuple[str, ...]] = STAT_NAMES
    net: SACNet

    def _build(self) -> SACNet:
        c = self.config
        return SACNet(self.obs_dim, self.action_dim, tuple(c.hidden), c.activation, c.init_alpha)

    def _target_names(self) -> tuple[str, ...]:
        return ("critic",)

    def _act(
        self, obs: torch.Tensor, explore: bool
    ) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        shape = (obs.shape[0], self.action_dim)
        if explore:  # uniform on the action space (in [−1, 1]ᴬ before the affine map)
            return (2.0 * torch.rand(shape, generator=self.generator) - 1.0).numpy(), {}
        mean, log_std = self.net.actor(obs)
        noise = torch.randn(shape, generator=self.generator)
        action, _ = squashed_gaussian(mean, log_std, noise)
        return action.numpy(), {}

    def _loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        # the noise of a' (at s') first, then of ã (at s)
        size = batch["obs"].shape[0]
        terms = self.losses(
            batch, torch.randn((2, size, self.action_dim), generator=self.generator)
        )
        stats = torch.stack([terms[name] for name in STAT_NAMES])
        return terms["critic_loss"] + terms["actor_loss"] + terms["alpha_loss"], stats.detach()

    def losses(
        self, batch: dict[str, torch.Tensor], noise: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Every term of one gradient step (module docstring), at the current parameters.

        Parameters
        ----------
        batch : dict of str to Tensor
            Replay fields, each (B, …).
        noise : Tensor, shape (2, B, A)
            Standard normals of a' at s' (row 0) and of ã at s (row 1).

        Returns
        -------
        dict of str to Tensor
            ``target`` (B,), the losses (scalars; their sum is what a step descends) and the
            other :data:`STAT_NAMES`.
        """
        obs, next_obs = batch["obs"], batch["next_obs"]
        log_alpha = self.net.log_alpha
        alpha = log_alpha.detach().exp()
        with torch.no_grad():  # eq. S.3 with one skill
            next_action, next_log_prob = squashed_gaussian(*self.net.actor(next_obs), noise[0])
            next_q = self.target.critic(torch.cat([next_obs, next_action], -1)).min(0).values
            target = soft_q_target(
                batch["reward"],
                batch["bootstrap"],
                next_q - alpha * next_log_prob,
                self.config.gamma,
            )
        q = self.net.critic(torch.cat([obs, batch["action"]], -1))
        new_action, new_log_prob = squashed_gaussian(*self.net.actor(obs), noise[1])
        # the critics as constants: the actor's loss moves the actor only
        q_new = self.net.critic(torch.cat([obs, new_action], -1), detach_parameters=True)
        return {
            "target": target,
            "critic_loss": twin_critic_loss(q, target),
            "actor_loss": (alpha * new_log_prob - q_new.min(0).values).mean(),
            "alpha_loss": temperature_loss(log_alpha, new_log_prob, self.target_entropy),
            "alpha": alpha,
            "entropy": -new_log_prob.detach().mean(),
            "q_mean": q.detach().mean(),
        }

    def _predict(
        self,
        obs: torch.Tensor,
        state: Any,
        episode_start: NDArray[np.bool_] | None,
        det: bool,
        det_skills: bool,
    ) -> tuple[torch.Tensor, Any]:
        mean, log_std = self.net.actor(obs)
        if det:
            return torch.tanh(mean), None
        noise = torch.randn(mean.shape, generator=self.predict_generator)
        return squashed_gaussian(mean, log_std, noise)[0], None
