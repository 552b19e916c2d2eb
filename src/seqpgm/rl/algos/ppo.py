"""PPO with the settings of DAC's baseline (Schulman et al. 2017; thesis §3.5)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.rl.algos.base import OnPolicyAlgorithm, OnPolicyConfig
from seqpgm.rl.losses import ppo_clip_loss
from seqpgm.rl.nets import ActorCritic, actor_sampler, gaussian_entropy, gaussian_log_prob

__all__ = ["PPO"]

STAT_NAMES = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")


class PPO(OnPolicyAlgorithm):
    """Proximal policy optimisation: Gaussian actor and value critic, 64-64 tanh each
    (``activation="relu"`` for ReLU, as DAC ran dm_control).

    ``PPO("HalfCheetah-v5", seed=0).learn(1_000_000)``; hyper-parameters are the fields of
    :class:`~seqpgm.rl.algos.base.OnPolicyConfig` (Adam 3e-4, γ 0.99, λ 0.95, rollout 2048,
    10 epochs, minibatch 64, clip 0.2, entropy 0, gradient norm 0.5).
    """

    config_class: ClassVar[type[OnPolicyConfig]] = OnPolicyConfig
    algo_name: ClassVar[str] = "ppo"
    update_stats: ClassVar[tuple[str, ...]] = STAT_NAMES
    net: ActorCritic

    def _build(self) -> ActorCritic:
        c = self.config
        return ActorCritic(self.obs_dim, self.action_dim, tuple(c.hidden), c.activation)

    def _rollout_fields(self) -> dict[str, tuple[tuple[int, ...], type[np.generic]]]:
        return {"obs": ((self.obs_dim,), np.float32), "action": ((self.action_dim,), np.float32)}

    def _start_rollout(self, length: int) -> None:
        self._sampler = actor_sampler(self.net)  # parameters are fixed for the rollout

    def _act(
        self, obs: NDArray[np.float32], noise: dict[str, NDArray[np.float32]]
    ) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        action = self._sampler(obs, noise["action"])
        return action, {"obs": obs, "action": action}

    def _complete_rollout(self, store: dict[str, torch.Tensor]) -> None:
        obs = store["obs"].reshape(-1, self.obs_dim)
        mean, std = self.net.policy(obs)
        log_prob = gaussian_log_prob(store["action"].reshape(-1, self.action_dim), mean, std)
        store["log_prob"] = log_prob.reshape(store["obs"].shape[:2])
        store["value"] = self.net.value(obs).reshape(store["obs"].shape[:2])

    def _state_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        return self.net.value(obs)

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        fields = {"obs": "obs", "action": "action", "old_log_prob": "log_prob"}
        return self._train_epochs(self._gae_batch(batch, fields), self._minibatch_loss, STAT_NAMES)

    def _minibatch_loss(
        self, minibatch: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """PPO-clip on the policy, 0.5·MSE on the value, the entropy bonus; ``STAT_NAMES``."""
        config = self.config
        obs = minibatch["obs"]
        mean, std = self.net.policy(obs)
        log_prob = gaussian_log_prob(minibatch["action"], mean, std)
        policy_loss, kl, clipped = ppo_clip_loss(
            log_prob, minibatch["old_log_prob"], minibatch["advantage"], config.clip_range
        )
        value_loss = (self.net.value(obs) - minibatch["return"]).pow(2).mean()
        entropy = gaussian_entropy(std).mean()
        loss = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
        return loss, torch.stack([policy_loss, value_loss, entropy, kl, clipped]).detach()

    def _predict(
        self,
        obs: torch.Tensor,
        state: Any,
        episode_start: NDArray[np.bool_] | None,
        deterministic: bool,
        deterministic_skills: bool,
    ) -> tuple[torch.Tensor, Any]:
        mean, std = self.net.policy(obs)
        return (mean if deterministic else self._normal_sample(mean, std)), None
