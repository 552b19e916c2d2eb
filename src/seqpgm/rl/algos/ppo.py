"""PPO with the settings of DAC's baseline (Schulman et al. 2017; thesis §3.5)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.rl.algos.base import OnPolicyAlgorithm, OnPolicyConfig
from seqpgm.rl.losses import gae, normalize_advantages, ppo_clip_loss
from seqpgm.rl.nets import ActorCritic, actor_sampler, gaussian_entropy, gaussian_log_prob

__all__ = ["PPO"]


class PPO(OnPolicyAlgorithm):
    """Proximal policy optimisation: Gaussian actor and value critic, 64-64 tanh each.

    ``PPO("HalfCheetah-v5", seed=0).learn(1_000_000)``; hyper-parameters are the fields of
    :class:`~seqpgm.rl.algos.base.OnPolicyConfig` (Adam 3e-4, γ 0.99, λ 0.95, rollout 2048,
    10 epochs, minibatch 64, clip 0.2, entropy 0, gradient norm 0.5).
    """

    config_class: ClassVar[type[OnPolicyConfig]] = OnPolicyConfig
    algo_name: ClassVar[str] = "ppo"
    net: ActorCritic

    def _build(self) -> ActorCritic:
        return ActorCritic(self.obs_dim, self.action_dim, tuple(self.config.hidden))

    def _rollout_fields(self) -> dict[str, tuple[tuple[int, ...], type[np.generic]]]:
        return {"obs": ((self.obs_dim,), np.float32), "action": ((self.action_dim,), np.float32)}

    def _act(self, obs: NDArray[np.float32]) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        action = self._sampler(obs, self._step_noise())
        return action, {"obs": obs, "action": action}

    def _draw_rollout_noise(self, length: int) -> None:
        super()._draw_rollout_noise(length)
        self._sampler = actor_sampler(self.net)  # parameters are fixed for the rollout

    def _complete_rollout(self, store: dict[str, torch.Tensor]) -> None:
        obs = store["obs"].reshape(-1, self.obs_dim)
        mean, std = self.net.policy(obs)
        log_prob = gaussian_log_prob(store["action"].reshape(-1, self.action_dim), mean, std)
        store["log_prob"] = log_prob.reshape(store["obs"].shape[:2])
        store["value"] = self.net.value(obs).reshape(store["obs"].shape[:2])

    def _state_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        return self.net.value(obs)

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        config = self.config
        advantages, returns = gae(
            batch["reward"],
            batch["value"],
            batch["done"],
            batch["last_value"],
            config.gamma,
            config.gae_lambda,
        )
        size = advantages.numel()
        obs = batch["obs"].reshape(size, -1)
        actions = batch["action"].reshape(size, -1)
        old_log_prob = batch["log_prob"].reshape(size)
        advantages = normalize_advantages(advantages.reshape(size))
        returns = returns.reshape(size)
        totals = {
            "policy_loss": 0.0,
            "value_loss": 0.0,
            "entropy": 0.0,
            "approx_kl": 0.0,
            "clip_fraction": 0.0,
        }
        count = 0
        for _ in range(config.epochs):
            for index in self._minibatches(size):
                mean, std = self.net.policy(obs[index])
                log_prob = gaussian_log_prob(actions[index], mean, std)
                policy_loss, kl, clipped = ppo_clip_loss(
                    log_prob, old_log_prob[index], advantages[index], config.clip_range
                )
                value_loss = (self.net.value(obs[index]) - returns[index]).pow(2).mean()
                entropy = gaussian_entropy(std).mean()
                loss = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
                self._clip_and_step(loss)
                for key, value in zip(
                    totals, (policy_loss, value_loss, entropy, kl, clipped), strict=True
                ):
                    totals[key] += float(value.detach())
                count += 1
        return {key: value / count for key, value in totals.items()}

    def _predict(
        self,
        obs: torch.Tensor,
        state: Any,
        episode_start: NDArray[np.bool_] | None,
        deterministic: bool,
    ) -> tuple[torch.Tensor, Any]:
        mean, std = self.net.policy(obs)
        return (mean if deterministic else self._normal_sample(mean, std)), None
