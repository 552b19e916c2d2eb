"""The Skill-Action agent (thesis §2.3, Algorithm 1, §3.5), trained with PPO.

Per step (Algorithm 1): ô_{t−1} = W_Sᵀ o_{t−1} (the learned start context at an episode's first
step); o_t ~ P(o_t | s_t, ô_{t−1}); a_t ~ P(a_t | s_t, ô_t); store Q_O[s_t, ô_t] and the skill
value upon arrival V[s_t, ô_{t−1}] = Σ_o P(o | s_t, ô_{t−1}) Q_O[s_t, o] (eq. 2.28).

Advantages (Algorithm 1), both by GAE:

* skill:  δ^O_t = r_t + γ V[s_{t+1}, ô_t] − V[s_t, ô_{t−1}]  (V stored at t + 1 is exactly
  V[s_{t+1}, ô_t]);
* action: δ^A_t = r_t + γ Q_O[s_{t+1}, ô_{t+1}] − Q_O[s_t, ô_t].

Where the next skill is not sampled (a truncated episode's final state, the rollout's end) both
streams bootstrap from V[s, ô_t] = E_{o'}[Q_O[s, o']], the unbiased expectation of the missing
Q_O term. The update applies PPO-clip to both policies with the *stored* o_t and o_{t−1}, and
regresses Q_O on the action returns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.errors import ConfigError
from seqpgm.rl.algos._noise import NoiseStream
from seqpgm.rl.algos._sa_gradients import (
    STAT_NAMES,
    GradientPlan,
    Minibatch,
    loss_and_gradients,
)
from seqpgm.rl.algos.base import OnPolicyConfig
from seqpgm.rl.algos.options import HierarchicalAlgorithm
from seqpgm.rl.losses import gae, normalize_advantages, ppo_clip_loss
from seqpgm.rl.nets import (
    SkillActionNet,
    gaussian_entropy,
    gaussian_log_prob,
    skill_action_sampler,
)

__all__ = ["SkillAction", "SkillActionConfig", "skill_action_advantages"]


@dataclass
class SkillActionConfig(OnPolicyConfig):
    """SA hyper-parameters: the PPO ones plus the skill architecture (thesis defaults).

    The author's code's variants are options: ``skill_entropy_coef = 0.01`` (the thesis states
    no skill entropy bonus), ``query = "two_token"`` and ``state_dependent_std = True``. The
    hidden layers are ReLU (§3.5); ``activation = "tanh"`` is the other choice.
    """

    activation: str = "relu"  # redefined: keeps its place among OnPolicyConfig's fields
    num_skills: int = 4
    embed_dim: int = 40
    num_heads: int = 1
    skill_entropy_coef: float = 0.0
    query: str = "thesis"
    state_dependent_std: bool = False
    wide_value: bool = False
    freeze_skills_on_transfer: bool = True

    def validate(self) -> None:
        super().validate()
        for name in ["num_skills", "embed_dim", "num_heads"]:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if self.embed_dim % self.num_heads:
            raise ConfigError(
                f"embed_dim ({self.embed_dim}) must be divisible by num_heads ({self.num_heads})"
            )
        if self.query not in ("thesis", "two_token"):
            raise ConfigError(f"query must be 'thesis' or 'two_token', got {self.query!r}")
        for name in ["state_dependent_std", "wide_value", "freeze_skills_on_transfer"]:
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if not np.isfinite(self.skill_entropy_coef) or self.skill_entropy_coef < 0:
            raise ConfigError(f"skill_entropy_coef must be ≥ 0, got {self.skill_entropy_coef!r}")


def skill_action_advantages(
    reward: torch.Tensor,
    done: torch.Tensor,
    arrival_value: torch.Tensor,
    q_value: torch.Tensor,
    last_value: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Algorithm 1's two advantage streams by GAE, in one pass.

    * skill: δ^O_t = r_t + γ V[s_{t+1}, ô_t] − V[s_t, ô_{t−1}] on the arrival values
      V (eq. 2.28), which judge the choice of o_t;
    * action: δ^A_t = r_t + γ Q_O[s_{t+1}, ô_{t+1}] − Q_O[s_t, ô_t], which judge a_t.

    Parameters
    ----------
    reward, done : Tensor, shape (T, N)
        Rewards (truncation bootstraps included) and episode ends, as in :func:`gae`.
    arrival_value, q_value : Tensor, shape (T, N)
        V[s_t, ô_{t−1}] and Q_O[s_t, ô_t] of each stored step.
    last_value : Tensor, shape (N,)
        V[s_T, ô_{T−1}] after the rollout's last step: both streams bootstrap from it.
    gamma, lam : float
        Discount γ and GAE λ.

    Returns
    -------
    skill_advantage, action_advantage, action_return : Tensor, shape (T, N)
        ``action_return = action_advantage + Q_O``, the critic's target (the skill stream's
        return is not a target: V has no loss of its own).
    """
    values = torch.stack([arrival_value, q_value], dim=-1)
    last = last_value[:, None].expand(-1, 2)
    advantages, returns = gae(reward, values, done, last, gamma, lam)
    return advantages[..., 0], advantages[..., 1], returns[..., 1]


class SkillAction(HierarchicalAlgorithm):
    """Skill-Action: skills as rows of W_S, an attention skill policy, one action decoder.

    ``SkillAction("HalfCheetah-v5", seed=0).learn(1_000_000)``; ``predict(obs, state)``
    returns the action and the skill to pass back as ``state`` with the next observation.
    ``freeze("skills")`` keeps W_S (rows 0 … M−1 of ``net.contexts``) fixed, e.g. at a transfer
    switch; ``"start_context"`` names row M.
    """

    config_class: ClassVar[type[OnPolicyConfig]] = SkillActionConfig
    algo_name: ClassVar[str] = "sa"
    update_stats: ClassVar[tuple[str, ...]] = STAT_NAMES
    option_field: ClassVar[str] = "skill"
    config: SkillActionConfig
    net: SkillActionNet

    def __init__(self, env: str, seed: int = 0, num_envs: int = 1, **hparams: Any) -> None:
        super().__init__(env, seed, num_envs, **hparams)
        # The thesis form's update takes the hand-written gradient of ``_sa_gradients`` (the
        # same loss, several times faster than autograd at minibatch 64); False forces autograd.
        self.analytic_gradients = True

    def _num_options(self) -> int:
        return self.config.num_skills

    def _on_task_switch(self) -> None:
        # §3.2: "SA's skill context matrix is subsequently frozen" on the second task
        if self.config.freeze_skills_on_transfer:
            self.freeze("skills")

    @property
    def start_index(self) -> int:
        """Index M of the learned start context: ô_{t−1} at an episode's first step."""
        return self.options.start_token

    def _build(self) -> SkillActionNet:
        c = self.config
        return SkillActionNet(
            self.obs_dim,
            self.action_dim,
            c.num_skills,
            c.embed_dim,
            c.num_heads,
            tuple(c.hidden),
            c.query,
            c.state_dependent_std,
            c.activation,
            c.wide_value,
        )

    def _extra_parameter_groups(self, groups: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        # W_S is rows 0 … M−1 of ``contexts`` (row-major in the flat buffer), the start row M
        rows = self.config.num_skills * self.config.embed_dim
        return {"skills": groups["contexts"][:rows], "start_context": groups["contexts"][rows:]}

    def _rollout_fields(self) -> dict[str, tuple[tuple[int, ...], type[np.generic]]]:
        return {
            "obs": ((self.obs_dim,), np.float32),
            "prev_skill": ((), np.int64),
            "skill": ((), np.int64),
            "action": ((self.action_dim,), np.float32),
        }

    def _noise_streams(self) -> dict[str, NoiseStream]:
        # Gumbel noise per skill: argmax(logits + g) is a draw from softmax(logits) (eq. 2.37);
        # drawn before the action normals
        return {
            "skill": NoiseStream("gumbel", (self.config.num_skills,)),
            "action": NoiseStream("normal", (self.action_dim,)),
        }

    def _start_rollout(self, length: int) -> None:
        super()._start_rollout(length)
        self._sampler = skill_action_sampler(self.net)  # parameters are fixed for the rollout

    def _act(
        self, obs: NDArray[np.float32], noise: dict[str, NDArray[np.float32]]
    ) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        prev = self.options.previous
        skill, action = self._sampler(obs, prev, noise["skill"], noise["action"])
        self._advance_options(skill)
        return action, {"obs": obs, "prev_skill": prev, "skill": skill, "action": action}

    def _complete_rollout(self, store: dict[str, torch.Tensor]) -> None:
        steps_envs = store["skill"].shape
        obs = store["obs"].reshape(-1, self.obs_dim)
        skill = store["skill"].reshape(-1)
        log_probs = self.net.skill_logits_of(obs, store["prev_skill"].reshape(-1)).log_softmax(-1)
        mean, std = self.net.action_of(obs, skill)
        q_all = self.net.q_all(obs, store["prev_skill"].reshape(-1))
        rows = torch.arange(skill.numel())
        fields = {
            "skill_log_prob": log_probs[rows, skill],
            "action_log_prob": gaussian_log_prob(
                store["action"].reshape(-1, self.action_dim), mean, std
            ),
            "arrival_value": (log_probs.exp() * q_all).sum(-1),  # eq. 2.28
            "q_value": q_all[rows, skill],
        }
        for name, value in fields.items():
            store[name] = value.reshape(steps_envs)

    def _state_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        # V[s, ô_t]: the next skill would be drawn given the skill just used
        return self.net.arrival_value(obs, torch.from_numpy(self.options.previous[env_index]))

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.config
        skill_adv, action_adv, action_returns = skill_action_advantages(
            batch["reward"],
            batch["done"],
            batch["arrival_value"],
            batch["q_value"],
            batch["last_value"],
            c.gamma,
            c.gae_lambda,
        )
        size = skill_adv.numel()
        flat = {k: v.reshape(size, *v.shape[2:]) for k, v in batch.items() if k != "last_value"}
        skill_adv = normalize_advantages(skill_adv.reshape(size))
        action_adv = normalize_advantages(action_adv.reshape(size))
        action_returns = self._critic_targets(batch, action_returns).reshape(size)
        # the hand-written gradient covers the thesis form with the one-skill critic
        analytic = self.analytic_gradients and self.net.is_thesis_form and not c.wide_value
        plan = GradientPlan(self.net) if analytic else None
        # one gather per minibatch instead of nine: the fields packed side by side
        floats = torch.cat(
            [
                flat["obs"],
                flat["action"],
                torch.stack(
                    [
                        flat["skill_log_prob"],
                        flat["action_log_prob"],
                        skill_adv,
                        action_adv,
                        action_returns,
                    ],
                    1,
                ),
            ],
            1,
        )
        skills = torch.stack([flat["prev_skill"], flat["skill"]], 1)
        d, a = self.obs_dim, self.action_dim

        def minibatch_loss(
            packed: dict[str, torch.Tensor],
        ) -> tuple[torch.Tensor | None, torch.Tensor]:
            f, k = packed["floats"], packed["skills"]
            minibatch = Minibatch(
                obs=f[:, :d],
                prev_skill=k[:, 0],
                skill=k[:, 1],
                action=f[:, d : d + a],
                old_skill_log_prob=f[:, d + a],
                old_action_log_prob=f[:, d + a + 1],
                skill_advantage=f[:, d + a + 2],
                action_advantage=f[:, d + a + 3],
                action_return=f[:, d + a + 4],
            )
            if plan is None:
                return self._minibatch_loss(minibatch)
            _, values = loss_and_gradients(  # writes the gradient: no loss to back-propagate
                plan, minibatch, c.clip_range, c.value_coef, c.entropy_coef, c.skill_entropy_coef
            )
            return None, values

        return self._train_epochs({"floats": floats, "skills": skills}, minibatch_loss, STAT_NAMES)

    def _minibatch_loss(self, batch: Minibatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Algorithm 1's loss on one minibatch through autograd, and the ``STAT_NAMES``
        statistics; ``loss_and_gradients`` computes the same by hand for the thesis form."""
        c = self.config
        logits = self.net.skill_logits_of(batch.obs, batch.prev_skill)
        log_probs = logits.log_softmax(-1)
        skill_log_prob = log_probs.gather(1, batch.skill[:, None]).squeeze(1)
        skill_loss, skill_kl, _ = ppo_clip_loss(
            skill_log_prob, batch.old_skill_log_prob, batch.skill_advantage, c.clip_range
        )
        mean, std, q = self.net.action_and_q(batch.obs, batch.skill, batch.prev_skill)
        action_log_prob = gaussian_log_prob(batch.action, mean, std)
        action_loss, kl, clipped = ppo_clip_loss(
            action_log_prob, batch.old_action_log_prob, batch.action_advantage, c.clip_range
        )
        value_loss = (q - batch.action_return).pow(2).mean()
        skill_entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
        entropy = gaussian_entropy(std).mean()
        loss = (
            skill_loss
            + action_loss
            + c.value_coef * value_loss
            - c.skill_entropy_coef * skill_entropy
            - c.entropy_coef * entropy
        )
        stats = torch.stack(
            [skill_loss, action_loss, value_loss, skill_entropy, entropy, kl, skill_kl, clipped]
        )
        return loss, stats.detach()

    def _predict_options(
        self,
        obs: torch.Tensor,
        previous: torch.Tensor,
        deterministic: bool,
        deterministic_skills: bool,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.net.skill_logits_of(obs, previous)
        skill = logits.argmax(-1) if deterministic_skills else self._categorical_sample(logits)
        mean, std = self.net.action_of(obs, skill)
        action = mean if deterministic else self._normal_sample(mean, std)
        return skill, action
