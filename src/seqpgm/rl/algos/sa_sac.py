"""Skill-Action trained by a soft actor-critic: off-policy SA (docs/off-policy-sa.md).

SA's MDP (thesis §2.3.1-2.3.2) has the augmented state x_t = (s_t, o_{t−1}) and the augmented
action (o_t, a_t), chosen by o_t ~ π_O(· | s_t, ô_{t−1}) then a_t ~ π_A(· | s_t, ô_t); the next
augmented state (s_{t+1}, o_t) depends on (s_t, o_t, a_t) only. So one soft critic
Q(s, ô, a) — the soft Q_A of eq. 2.30, twin with targets — gives every value (docs, S.1-S.3):

* V_A(s, ô) = E_{a~π_A}[Q(s, ô, a) − α_A log π_A(a | s, ô)]   (soft eq. 2.29)
* V(s, ô_prev) = Σ_o π_O(o | s, ô_prev)[V_A(s, ô_o) − α_O log π_O(o | s, ô_prev)]   (soft 2.28)
* target y = r + γ (1 − d) V'(s', ô_t), V' on the target critics, exact over the M skills.

The policies minimise −V(s, ô_{t−1}) at the buffer's augmented states (S.7): π_A by
reparameterisation at every skill, π_O by the exact expectation over skills (discrete SAC),
W_S through the skill policy's attention, the decoder's and the critics' inputs. Two
temperatures are tuned, each to its own target entropy (S.8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.errors import ConfigError
from seqpgm.rl.algos.base import RolloutLogger
from seqpgm.rl.algos.off_policy import OffPolicyAlgorithm, OffPolicyConfig
from seqpgm.rl.algos.off_policy_config import _check_int
from seqpgm.rl.algos.options import OptionState
from seqpgm.rl.sac_losses import (
    arrival_soft_value,
    soft_q_target,
    squashed_gaussian,
    temperature_loss,
    twin_critic_loss,
)
from seqpgm.rl.sac_nets import SkillSACNet

__all__ = ["STAT_NAMES", "SkillActionSAC", "SkillActionSACConfig"]

STAT_NAMES = (
    "critic_loss",
    "policy_loss",
    "alpha_loss",
    "alpha",
    "skill_alpha",
    "entropy",
    "skill_entropy",
    "q_mean",
)
"""Means over an iteration's gradient steps: ``entropy`` is E_o[−log π_A] and
``skill_entropy`` H(π_O(· | s, ô_{t−1})) at the buffer's states."""


@dataclass
class SkillActionSACConfig(OffPolicyConfig):
    """SA-SAC's hyper-parameters: SAC's, SA's skill architecture (thesis defaults M = 4,
    E = 40, one head) and the skill policy's target entropy.

    ``skill_entropy_fraction`` sets H̄_O = fraction × log M. A skill that persists for L steps
    on average has a per-step choice entropy of about H_b(1/L) + log(M − 1)/L (0.25 nats, 0.18
    of log 4, for L = 20), so the default 0.2 leaves room for temporally extended skills;
    discrete SAC's 0.98 would make the skill policy nearly uniform at every step.
    """

    num_skills: int = 4
    embed_dim: int = 40
    num_heads: int = 1
    skill_entropy_fraction: float = 0.2
    freeze_skills_on_transfer: bool = True

    def validate(self) -> None:
        super().validate()
        for name in ["num_skills", "embed_dim", "num_heads"]:
            _check_int(self, name, 1)
        if self.embed_dim % self.num_heads:
            raise ConfigError(
                f"embed_dim ({self.embed_dim}) must be divisible by num_heads ({self.num_heads})"
            )
        fraction = self.skill_entropy_fraction
        if (
            isinstance(fraction, bool)
            or not isinstance(fraction, int | float)
            or not 0 <= fraction <= 1
        ):
            raise ConfigError(f"skill_entropy_fraction must be in [0, 1], got {fraction!r}")
        if not isinstance(self.freeze_skills_on_transfer, bool):
            raise ConfigError(
                "freeze_skills_on_transfer must be true or false, got "
                f"{self.freeze_skills_on_transfer!r}"
            )


class SkillActionSAC(OffPolicyAlgorithm):
    """Skill-Action's networks trained off-policy by a soft actor-critic.

    ``SkillActionSAC("HalfCheetah-v5", seed=0).learn(200_000)``; ``predict(obs, state)``
    returns the action and the skill to pass back as ``state`` with the next observation
    (None at an episode's first step). ``freeze("skills")`` keeps W_S fixed.
    """

    config_class: ClassVar[type[OffPolicyConfig]] = SkillActionSACConfig
    algo_name: ClassVar[str] = "sa-sac"
    update_stats: ClassVar[tuple[str, ...]] = STAT_NAMES
    config: SkillActionSACConfig
    net: SkillSACNet

    def __init__(self, env: str, seed: int = 0, num_envs: int = 1, **hparams: Any) -> None:
        super().__init__(env, seed, num_envs, **hparams)
        self.options = OptionState(num_envs, self.config.num_skills)
        self._skill_log: list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]] = []

    @property
    def skill_target_entropy(self) -> float:
        """H̄_O = ``skill_entropy_fraction`` × log M (nats)."""
        return self.config.skill_entropy_fraction * math.log(self.config.num_skills)

    def _build(self) -> SkillSACNet:
        c = self.config
        return SkillSACNet(
            self.obs_dim,
            self.action_dim,
            c.num_skills,
            c.embed_dim,
            c.num_heads,
            tuple(c.hidden),
            c.activation,
            c.init_alpha,
        )

    def _target_names(self) -> tuple[str, ...]:
        # the critics read ô from W_S: their targets read it from a Polyak copy of it
        return ("contexts", "critic")

    def _replay_fields(self) -> dict[str, tuple[tuple[int, ...], type[np.generic]]]:
        return {"prev_skill": ((), np.int64), "skill": ((), np.int64)}

    def _extra_parameter_groups(self, groups: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        rows = self.config.num_skills * self.config.embed_dim
        return {"skills": groups["contexts"][:rows], "start_context": groups["contexts"][rows:]}

    def _on_episode_start(self, env_index: NDArray[np.int64]) -> None:
        self.options.reset(env_index)

    def _on_task_switch(self) -> None:
        if self.config.freeze_skills_on_transfer:  # §3.2, as SA
            self.freeze("skills")

    def _act(
        self, obs: torch.Tensor, explore: bool
    ) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        n, m = obs.shape[0], self.config.num_skills
        previous = self.options.previous
        if explore:  # uniform on the augmented action space
            skill = torch.randint(m, (n,), generator=self.generator)
            action = 2.0 * torch.rand((n, self.action_dim), generator=self.generator) - 1.0
        else:
            logits = self.net.skill_logits_of(obs, torch.from_numpy(previous))
            uniform = torch.rand((n, m), generator=self.generator)
            gumbel = -(-uniform.clamp(min=torch.finfo(uniform.dtype).tiny).log()).log()
            skill = (logits + gumbel).argmax(-1)  # a draw from softmax(logits)
            mean, log_std = self.net.decoder(torch.cat([obs, self.net.contexts[skill]], -1))
            noise = torch.randn((n, self.action_dim), generator=self.generator)
            action = squashed_gaussian(mean, log_std, noise)[0]
        chosen = skill.numpy()
        if self._logger is not None:
            self._skill_log.append((self._episodes_done.copy(), self.options.steps.copy(), chosen))
        # a copy: an episode start resets the option state's array in place
        self.options.advance(chosen.copy())
        return action.numpy(), {"prev_skill": previous, "skill": chosen}

    def _after_iteration(self, logger: RolloutLogger | None) -> None:
        if logger is not None and self._skill_log:
            parts = zip(*self._skill_log, strict=True)
            episodes, steps, skills = (np.stack(part).reshape(-1) for part in parts)
            envs = np.tile(np.arange(self.num_envs), len(self._skill_log))
            logger.skills(envs, episodes, steps, skills)
        self._skill_log = []

    def _soft_values(
        self,
        obs: torch.Tensor,
        prev_skill: torch.Tensor,
        noise: torch.Tensor,
        target: bool,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Everything at the augmented states (s, ô_prev), exactly over the M skills.

        Returns log π_O (B, M), log π_A of one reparameterised draw per skill (B, M), the
        action values V_A (B, M) (eq. S.1) and the arrival values V (B,) (eq. S.2). With
        ``target`` the critics are the target copies (their W_S copy too); otherwise the
        online critics as constants (weights and their W_S input detached): gradients reach
        the policies and W_S only through π_O and π_A.
        """
        batch, m = obs.shape[0], self.config.num_skills
        alpha_action, alpha_skill = self.net.log_alpha.detach().exp()
        skill_log_probs = self.net.skill_logits_of(obs, prev_skill).log_softmax(-1)
        action, action_log_prob = squashed_gaussian(*self.net.decoder_all(obs), noise)
        contexts = self.target.contexts if target else self.net.contexts.detach()
        critic_in = torch.cat([self.net.with_every_skill(obs, contexts[:m]), action], -1)
        critic = self.target.critic if target else self.net.critic
        q = critic(critic_in.reshape(batch * m, -1), detach_parameters=True).min(0).values
        action_values = q.reshape(batch, m) - alpha_action * action_log_prob  # eq. S.1
        value = arrival_soft_value(skill_log_probs, action_values, alpha_skill)  # eq. S.2
        return skill_log_probs, action_log_prob, action_values, value

    def _loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        # the decoder's noise at s' (target) first, then at s (policies): one draw per skill
        shape = (2, batch["obs"].shape[0], self.config.num_skills, self.action_dim)
        terms = self.losses(batch, torch.randn(shape, generator=self.generator))
        stats = torch.stack([terms[name] for name in STAT_NAMES])
        return terms["critic_loss"] + terms["policy_loss"] + terms["alpha_loss"], stats.detach()

    def losses(
        self, batch: dict[str, torch.Tensor], noise: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Every term of one gradient step (docs/off-policy-sa.md), at the current parameters.

        Parameters
        ----------
        batch : dict of str to Tensor
            Replay fields, each (B, …): obs, prev_skill (o_{t−1}), skill (o_t), action,
            reward, next_obs, bootstrap.
        noise : Tensor, shape (2, B, M, A)
            Standard normals of the decoder's draw for every skill at s' (row 0, the target)
            and at s (row 1, the policy loss).

        Returns
        -------
        dict of str to Tensor
            ``target`` (B,) (eq. S.3), ``critic_loss`` (S.4), ``policy_loss`` (S.7),
            ``alpha_loss`` (S.8; their sum is what a step descends) and the other
            :data:`STAT_NAMES`.
        """
        obs, skill = batch["obs"], batch["skill"]
        with torch.no_grad():  # eq. S.3: the next augmented state is (s', o_t)
            next_value = self._soft_values(batch["next_obs"], skill, noise[0], target=True)[3]
            target = soft_q_target(
                batch["reward"], batch["bootstrap"], next_value, self.config.gamma
            )
        q = self.net.critic(torch.cat([obs, self.net.contexts[skill], batch["action"]], -1))
        skill_log_probs, action_log_prob, _, value = self._soft_values(
            obs, batch["prev_skill"], noise[1], target=False
        )
        # the temperatures' entropies, exact over the skills the current π_O picks
        probs = skill_log_probs.detach().exp()
        expected_action_log_prob = (probs * action_log_prob.detach()).sum(-1)
        expected_skill_log_prob = (probs * skill_log_probs.detach()).sum(-1)
        log_alpha = self.net.log_alpha
        alpha_loss = temperature_loss(
            log_alpha[0], expected_action_log_prob, self.target_entropy
        ) + temperature_loss(log_alpha[1], expected_skill_log_prob, self.skill_target_entropy)
        alphas = log_alpha.detach().exp()
        return {
            "target": target,
            "critic_loss": twin_critic_loss(q, target),
            "policy_loss": -value.mean(),
            "alpha_loss": alpha_loss,
            "alpha": alphas[0],
            "skill_alpha": alphas[1],
            "entropy": -expected_action_log_prob.mean(),
            "skill_entropy": -expected_skill_log_prob.mean(),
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
        previous = self.options.for_predict(state, episode_start, obs.shape[0])
        logits = self.net.skill_logits_of(obs, previous)
        if det_skills:
            skill = logits.argmax(-1)
        else:
            skill = torch.multinomial(
                logits.softmax(-1), 1, generator=self.predict_generator
            ).squeeze(-1)
        mean, log_std = self.net.decoder(torch.cat([obs, self.net.contexts[skill]], -1))
        if det:
            return torch.tanh(mean), skill.numpy()
        noise = torch.randn(mean.shape, generator=self.predict_generator)
        return squashed_gaussian(mean, log_std, noise)[0], skill.numpy()

    def _extra_state(self) -> dict[str, Any]:
        return {"options": self.options.state_dict()}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self.options.load_state_dict(state["options"])
