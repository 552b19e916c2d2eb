"""Option-Critic (Bacon et al. 2017), A2C-style as DAC's repository ran it (REFERENCE.md,
"Baselines"; thesis §2.2, eq. 2.21).

Options are chosen ε-greedily over Q_O (ε = 0.1, constant) where the previous one ends. Every
rollout of 5 steps takes one gradient step on

* the intra-option policy gradient −log π(a_t | s_t, o_t)·(R_t − Q_O(s_t, o_t)) with an entropy
  bonus (0.01) on the Gaussian;
* the termination loss β(s_t, o_{t−1})·(Q_O(s_t, o_{t−1}) − V(s_t) + ξ), ξ = 0.01,
  V = (1 − ε) max_o Q_O + ε mean_o Q_O, masked at episode starts;
* 0.5·(Q_O(s_t, o_t) − R_t)²;

with n-step returns R_t (no GAE, no advantage normalisation) bootstrapped from the *target*
network's U(s, o) = (1 − β(s, o)) Q(s, o) + β(s, o) max Q(s, ·), the target synced every 1000
vector steps.

One iteration of :meth:`learn` — what ``progress.csv`` logs as one update, and the unit of
``checkpoint_every`` and callbacks — is ``iteration_rollouts`` (400) such rollouts.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.errors import ConfigError
from seqpgm.rl.algos._noise import NoiseStream
from seqpgm.rl.algos._option_baseline import GradientStep, OptionBaseline, OptionBaselineConfig
from seqpgm.rl.algos._option_gradients import (
    OptionGradientPlan,
    gaussian_entropy_terms,
    gaussian_terms,
    termination_terms,
    value_terms,
)
from seqpgm.rl.algos.base import OnPolicyConfig, RolloutLogger
from seqpgm.rl.nets import gaussian_entropy, gaussian_log_prob
from seqpgm.rl.option_losses import discounted_returns, termination_loss
from seqpgm.rl.option_nets import NumpyOptionOutputs, OptionOutputs, option_sampler

__all__ = ["OptionCritic", "OptionCriticConfig"]

STAT_NAMES = ("policy_loss", "termination_loss", "value_loss", "entropy")


@dataclass
class OptionCriticConfig(OptionBaselineConfig):
    """A2C settings of DAC's Option-Critic: rollouts of 5 steps, one gradient step each."""

    rollout_length: int = 5  # redefined
    entropy_coef: float = 0.01  # redefined: on the intra-option Gaussian
    value_target: str = "discounted_return"  # redefined: n-step returns, what OC regresses on
    epsilon: float = 0.1
    termination_reg: float = 0.01
    target_sync_steps: int = 1000
    iteration_rollouts: int = 400

    def validate(self) -> None:
        super().validate()
        self._check_coefficients("termination_reg")
        if self.value_target != "discounted_return":
            raise ConfigError(
                "oc regresses Q_O on the n-step discounted returns of its 5-step rollouts (no "
                f"GAE): value_target must be 'discounted_return', got {self.value_target!r}"
            )
        if self.log_prob != "exact":
            raise ConfigError(
                "oc has no PPO ratio: log_prob (the ratio's log-probability of ppoc, ahp and "
                f"dac) must be 'exact', got {self.log_prob!r}"
            )
        if not isinstance(self.epsilon, int | float) or not 0 <= self.epsilon <= 1:
            raise ConfigError(f"epsilon must be in [0, 1], got {self.epsilon!r}")
        for name in ["target_sync_steps", "iteration_rollouts"]:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")


class OptionCritic(OptionBaseline):
    """``OptionCritic("Hopper-v5", seed=0).learn(1_000_000)``; 4 options, 64-64 tanh bodies."""

    config_class: ClassVar[type[OnPolicyConfig]] = OptionCriticConfig
    algo_name: ClassVar[str] = "oc"
    update_stats: ClassVar[tuple[str, ...]] = (*STAT_NAMES, "termination_rate", "gradient_steps")
    config: OptionCriticConfig
    acting_reads_values: ClassVar[bool] = True  # ε-greedy over Q_O

    def __init__(self, env: str, seed: int = 0, num_envs: int = 1, **hparams: Any) -> None:
        super().__init__(env, seed, num_envs, **hparams)
        self.target_net = copy.deepcopy(self.net).requires_grad_(False)
        self._target_syncs = 0  # vector steps // target_sync_steps at the last sync
        self._target_sampler: Callable[[NDArray[np.float32]], NumpyOptionOutputs] | None = None

    # -- acting ---------------------------------------------------------------------------------
    def _noise_streams(self) -> dict[str, NoiseStream]:
        streams = super()._noise_streams()
        return {"epsilon": NoiseStream("uniform", ()), **streams}

    def _choose(
        self, out: NumpyOptionOutputs, noise: dict[str, NDArray[np.float32]]
    ) -> NDArray[np.int64]:
        # ε-greedy over Q_O; argmax of Gumbel noise alone is a uniformly random option
        explore = noise["epsilon"] < self.config.epsilon
        return np.where(explore, np.argmax(noise["option"], -1), np.argmax(out.values, -1))

    def _choose_for_predict(self, out: OptionOutputs, deterministic: bool) -> torch.Tensor:
        greedy = out.values.argmax(-1)
        if deterministic:
            return greedy
        g = self.predict_generator
        explore = torch.rand(greedy.shape, generator=g) < self.config.epsilon
        uniform = torch.randint(self.config.num_options, greedy.shape, generator=g)
        return torch.where(explore, uniform, greedy)

    def _state_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        # U(s, o) of the target network, o the envs' current options, in numpy: it is asked
        # for after every 5-step rollout, where a torch pass costs more than the arithmetic
        if self._target_sampler is None:  # made once per target sync
            self._target_sampler = option_sampler(self.target_net)
        out = self._target_sampler(obs.numpy())
        option = self.options.previous[env_index]  # never the start token
        rows = np.arange(option.size)
        beta, q = out.beta[rows, option], out.values
        return torch.from_numpy((1 - beta) * q[rows, option] + beta * q.max(-1))

    # -- learning -------------------------------------------------------------------------------
    def _iterate(self, remaining: int, logger: RolloutLogger | None) -> dict[str, float]:
        c = self.config
        total = min(c.rollout_length * c.iteration_rollouts, remaining)
        started = time.perf_counter()
        sums = torch.zeros(len(STAT_NAMES), dtype=torch.float64)
        collecting = 0.0
        done = count = ended = continuing = 0
        step = self._gradient_step(self._minibatch_loss, self._analytic_loss)
        while done < total:
            length = min(c.rollout_length, total - done)
            before = time.perf_counter()
            batch = self._collect(length, logger)
            collecting += time.perf_counter() - before
            sums += self._update_once(batch, step)
            ends, steps = self._termination_counts(batch)
            ended, continuing = ended + ends, continuing + steps
            done, count = done + length, count + 1
        elapsed = time.perf_counter() - started
        stats = dict(zip(STAT_NAMES, (sums / count).tolist(), strict=True))
        stats.update(
            termination_rate=ended / continuing if continuing else float("nan"),
            rollout_steps=total * self.num_envs,
            steps_per_second=total * self.num_envs / elapsed,
            rollout_seconds=collecting,
            update_seconds=elapsed - collecting,
            gradient_steps=count,
        )
        return stats

    def _update_once(self, batch: dict[str, torch.Tensor], step: GradientStep) -> torch.Tensor:
        """One A2C step on a 5-step rollout, then the target sync when it is due."""
        c = self.config
        returns = discounted_returns(batch["reward"], batch["done"], batch["last_value"], c.gamma)
        size = returns.numel()
        minibatch = {
            "obs": batch["obs"].reshape(size, -1),
            "option": batch["option"].reshape(size),
            "prev_option": batch["prev_option"].reshape(size),
            "action": batch["action"].reshape(size, -1),
            "return": returns.reshape(size),
        }
        loss, stats = step(minibatch)
        self._optimizer_step(loss)
        syncs = self.num_timesteps // self.num_envs // c.target_sync_steps
        if syncs > self._target_syncs:
            self.target_net.load_state_dict(self.net.state_dict())
            self._target_syncs = syncs
            self._target_sampler = None
        return stats.double()

    def _minibatch_loss(
        self, minibatch: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The A2C loss of one rollout (flattened to rows) through autograd, and its
        statistics."""
        c = self.config
        out = self.net(minibatch["obs"])
        option, prev, target = minibatch["option"], minibatch["prev_option"], minibatch["return"]
        rows = torch.arange(option.numel())
        q = out.values
        q_option = q[rows, option]
        std = out.std[option]
        log_prob = gaussian_log_prob(minibatch["action"], out.mean[rows, option], std)
        entropy = gaussian_entropy(std).mean()
        policy_loss = -(log_prob * (target - q_option).detach()).mean()
        at_start, prev_index = self._previous(prev)
        term_advantage = q[rows, prev_index] - self._greedy_value(q) + c.termination_reg
        term_loss = termination_loss(out.beta[rows, prev_index], term_advantage, at_start)
        value_loss = (q_option - target).pow(2).mean()
        loss = policy_loss - c.entropy_coef * entropy + term_loss + c.value_coef * value_loss
        return loss, torch.stack([policy_loss, term_loss, value_loss, entropy]).detach()

    def _analytic_loss(
        self, plan: OptionGradientPlan, minibatch: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        """:meth:`_minibatch_loss`'s terms and statistics, its gradient written through
        ``plan``."""
        c = self.config
        out = plan.forward(minibatch["obs"])
        option, prev, target = minibatch["option"], minibatch["prev_option"], minibatch["return"]
        n = option.numel()
        rows = plan.rows(n)
        q = out.values
        q_option = q[rows, option]
        gaussian = gaussian_terms(out, option, rows, minibatch["action"])
        advantage = target - q_option  # held fixed
        policy_loss = -(gaussian.log_prob * advantage).mean()
        d_log_prob = advantage / -n
        entropy, d_std = gaussian_entropy_terms(out, gaussian, option, d_log_prob, c.entropy_coef)
        at_start, prev_index = self._previous(prev)
        term_advantage = q[rows, prev_index] - self._greedy_value(q) + c.termination_reg
        term_loss, d_beta = termination_terms(out, rows, prev_index, term_advantage, at_start)
        value_loss, d_values = value_terms(q, rows, option, target, c.value_coef)
        plan.backward(
            out,
            option=option,
            d_mean=d_log_prob[:, None] * gaussian.d_mean,
            d_std=d_std,
            d_beta=d_beta,
            d_values=d_values,
        )
        return torch.stack([policy_loss, term_loss, value_loss, entropy])

    def _greedy_value(self, q: torch.Tensor) -> torch.Tensor:
        """V(s) of the ε-greedy choice over Q_O: (1 − ε) max_o Q_O + ε mean_o Q_O."""
        eps = self.config.epsilon
        return (1 - eps) * q.max(-1).values + eps * q.mean(-1)

    # -- saving ---------------------------------------------------------------------------------
    def _extra_state(self) -> dict[str, Any]:
        target = {"target_net": self.target_net.state_dict(), "target_syncs": self._target_syncs}
        return {**super()._extra_state(), **target}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        super()._load_extra_state(state)
        self.target_net.load_state_dict(state["target_net"])
        self._target_sampler = None
        self._target_syncs = int(state["target_syncs"])
