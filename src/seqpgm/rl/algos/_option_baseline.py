"""What the four option baselines (OC, PPOC, AHP+PPO, DAC+PPO) share: the networks of
:mod:`seqpgm.rl.option_nets`, the call-and-return way of acting, and prediction.

Per step, with o⁻ the previous option (the start token M at an episode's first step):
the previous option ends with probability β(s, o⁻) (always at an episode's start); where it
ends a new option is chosen (π_O(· | s), or ε-greedy over Q_O for OC), else o⁻ continues; then
a ~ π(· | s, o). The option drawn this way follows the mixture master policy of thesis eq. 2.6.
Each rollout stores o⁻ (``prev_option``), o (``option``), whether o was chosen anew
(``termination``, logged to skills.csv) and a; each algorithm adds its log-probabilities and
values in ``_complete_rollout`` and trains with its own losses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.errors import ConfigError
from seqpgm.rl.algos._noise import NoiseStream
from seqpgm.rl.algos._option_gradients import OptionGradientPlan
from seqpgm.rl.algos.base import OnPolicyConfig, check_choice
from seqpgm.rl.algos.options import HierarchicalAlgorithm
from seqpgm.rl.losses import density_log_prob
from seqpgm.rl.option_losses import mixture_probabilities
from seqpgm.rl.option_nets import NumpyOptionOutputs, OptionNet, OptionOutputs, option_sampler

__all__ = ["LOG_PROBS", "OPTION_FIELDS", "GradientStep", "OptionBaseline", "OptionBaselineConfig"]

AutogradLoss = Callable[[dict[str, torch.Tensor]], tuple[torch.Tensor, torch.Tensor]]
"""``loss(minibatch) -> (loss, stats)`` through autograd (each algorithm's reference)."""
AnalyticLoss = Callable[[OptionGradientPlan, dict[str, torch.Tensor]], torch.Tensor]
"""``loss(plan, minibatch) -> stats``: the same loss, writing its gradient through ``plan``."""
GradientStep = Callable[[dict[str, torch.Tensor]], tuple[torch.Tensor | None, torch.Tensor]]
"""What ``_gradient_step`` returns: a loss to back-propagate and the statistics, or None and
the statistics where the gradient is already written."""

OPTION_FIELDS = {
    "obs": "obs",
    "action": "action",
    "option": "option",
    "prev_option": "prev_option",
    "termination": "termination",
    "old_log_prob": "log_prob",
}
"""What a one-critic option update takes from the rollout: batch name → rollout field."""


LOG_PROBS = ("exact", "density_plus_1e-5")
"""``log_prob``: the action log-probability of PPO's ratio in PPOC, AHP (its joint
probability) and DAC's low MDP. "exact" (default): the Gaussian's log-density;
"density_plus_1e-5": log(p + 1e-5) of the density p, as DAC's repository
(:func:`~seqpgm.rl.losses.density_log_prob`)."""


@dataclass
class OptionBaselineConfig(OnPolicyConfig):
    """The PPO hyper-parameters plus the number of options (4, as DAC ran them) and the
    log-probability of PPO's ratio (one of :data:`LOG_PROBS`)."""

    num_options: int = 4
    log_prob: str = "exact"

    def validate(self) -> None:
        super().validate()
        value = self.num_options
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"num_options must be a positive integer, got {value!r}")
        check_choice(self, "log_prob", LOG_PROBS)

    def _check_coefficients(self, *names: str) -> None:
        for name in names:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value) or value < 0:
                raise ConfigError(f"{name} must be a number ≥ 0, got {value!r}")


class OptionBaseline(HierarchicalAlgorithm):
    """Call-and-return option agents on :class:`~seqpgm.rl.option_nets.OptionNet`."""

    config_class: ClassVar[type[OnPolicyConfig]] = OptionBaselineConfig
    termination_field: ClassVar[str | None] = "termination"
    acting_reads_values: ClassVar[bool] = False
    """Whether :meth:`_choose` reads the critic (OC's ε-greedy over Q_O); else acting leaves
    the critic's body out."""
    config: OptionBaselineConfig
    net: OptionNet

    def __init__(self, env: str, seed: int = 0, num_envs: int = 1, **hparams: Any) -> None:
        super().__init__(env, seed, num_envs, **hparams)
        self._rows = np.arange(num_envs)
        # the update writes its gradient by hand (``_option_gradients``); False: through
        # autograd on each algorithm's ``_minibatch_loss``, the reference the tests compare with
        self.analytic_gradients = True

    # -- hooks of the algorithms ----------------------------------------------------------------
    def _num_options(self) -> int:
        return self.config.num_options

    def _value_outputs(self) -> int:
        """Outputs of the critic head: Q_O(s, ·) by default."""
        return self.config.num_options

    def _choose(
        self, out: NumpyOptionOutputs, noise: dict[str, NDArray[np.float32]]
    ) -> NDArray[np.int64]:
        """The option each env would start if its option ended: a draw from π_O (Gumbel)."""
        return np.argmax(out.option_logits + noise["option"], -1)

    def _choose_for_predict(self, out: OptionOutputs, deterministic: bool) -> torch.Tensor:
        """:meth:`_choose` for ``predict``: the most likely option, or a draw from π_O."""
        if deterministic:
            return out.option_logits.argmax(-1)
        return self._categorical_sample(out.option_logits)

    # -- the core's hooks -----------------------------------------------------------------------
    def _build(self) -> OptionNet:
        c = self.config
        return OptionNet(
            self.obs_dim,
            self.action_dim,
            c.num_options,
            tuple(c.hidden),
            c.activation,
            self._value_outputs(),
        )

    def _rollout_fields(self) -> dict[str, tuple[tuple[int, ...], type[np.generic]]]:
        return {
            "obs": ((self.obs_dim,), np.float32),
            "prev_option": ((), np.int64),
            "option": ((), np.int64),
            "termination": ((), np.float32),
            "action": ((self.action_dim,), np.float32),
        }

    def _noise_streams(self) -> dict[str, NoiseStream]:
        return {
            "termination": NoiseStream("uniform", ()),
            "option": NoiseStream("gumbel", (self.config.num_options,)),
            "action": NoiseStream("normal", (self.action_dim,)),
        }

    def _start_rollout(self, length: int) -> None:
        super()._start_rollout(length)
        # parameters are fixed for the rollout
        self._sampler = option_sampler(self.net, values=self.acting_reads_values)

    def _act(
        self, obs: NDArray[np.float32], noise: dict[str, NDArray[np.float32]]
    ) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        prev, rows = self.options.previous, self._rows
        out = self._sampler(obs)
        at_start = prev == self.options.start_token
        beta = out.beta[rows, np.minimum(prev, self.config.num_options - 1)]
        ends = at_start | (noise["termination"] < beta)
        option = np.where(ends, self._choose(out, noise), prev)
        action = out.mean[option, rows] + out.std[option] * noise["action"]
        self._advance_options(option)
        fields = {
            "obs": obs,
            "prev_option": prev,
            "option": option,
            "termination": ends,
            "action": action,
        }
        return action, fields

    def _predict_options(
        self,
        obs: torch.Tensor,
        previous: torch.Tensor,
        deterministic: bool,
        deterministic_skills: bool,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(obs)
        rows = torch.arange(obs.shape[0])
        at_start, index = self._previous(previous)
        beta = out.beta[rows, index]
        if deterministic_skills:  # the more likely outcome of the termination, then the choice
            ends = at_start | (beta > 0.5)
        else:
            ends = at_start | (torch.rand(beta.shape, generator=self.predict_generator) < beta)
        option = torch.where(ends, self._choose_for_predict(out, deterministic_skills), previous)
        mean, std = out.mean[rows, option], out.std[option]
        action = mean if deterministic else self._normal_sample(mean, std)
        return option, action

    def _termination_counts(self, batch: dict[str, torch.Tensor]) -> tuple[int, int]:
        """(options ended, steps) over the rollout's steps that continue an episode."""
        continuing = batch["prev_option"] != self.options.start_token
        return int(batch["termination"][continuing].sum()), int(continuing.sum())

    def _termination_rate(self, batch: dict[str, torch.Tensor]) -> float:
        """Share of the rollout's steps that continue an episode at which the previous option
        ended (the statistic ``termination_rate``; NaN where every step starts an episode)."""
        ended, steps = self._termination_counts(batch)
        return ended / steps if steps else float("nan")

    # -- shared pieces of the losses ------------------------------------------------------------
    def _gradient_step(
        self, autograd_loss: AutogradLoss, analytic_loss: AnalyticLoss
    ) -> GradientStep:
        """The per-minibatch loss for ``_train_epochs``: the hand-written path where
        ``analytic_gradients`` is set (it returns no loss: the gradient is written), else
        ``autograd_loss``. The plan is made once per update."""
        if not self.analytic_gradients:
            return autograd_loss
        plan = OptionGradientPlan(self.net)

        def step(minibatch: dict[str, torch.Tensor]) -> tuple[None, torch.Tensor]:
            return None, analytic_loss(plan, minibatch)

        return step

    @property
    def density_log_prob(self) -> bool:
        """Whether PPO's ratio takes log(p + 1e-5) of the action density (``log_prob``)."""
        return self.config.log_prob == "density_plus_1e-5"

    def _ratio_log_prob(self, log_prob: torch.Tensor) -> torch.Tensor:
        """The log-probability PPO's ratio takes, of the exact one ``log_prob``: itself, or
        log(p + 1e-5) (``log_prob = "density_plus_1e-5"``)."""
        return density_log_prob(log_prob) if self.density_log_prob else log_prob

    def _previous(self, previous: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(at_start, index) of rows with previous options ``previous`` (B,): where o⁻ is the
        start token, and o⁻ as a column of the option outputs (any column at a start)."""
        at_start = previous == self.options.start_token
        return at_start, previous.clamp(max=self.config.num_options - 1)

    def _mixture(self, out: OptionOutputs, previous: torch.Tensor) -> torch.Tensor:
        """π̂(· | s, o⁻) (eq. 2.6) for rows with previous options ``previous`` (B,)."""
        rows = torch.arange(previous.shape[0])
        at_start, index = self._previous(previous)
        beta = out.beta[rows, index]
        return mixture_probabilities(beta, out.option_logits.softmax(-1), previous, at_start)

    def _mixture_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        """V(s, o⁻) = Σ_o π̂(o | s, o⁻) Q_O(s, o) with o⁻ the envs' current options: the value
        of a state reached while continuing their episodes."""
        out = self.net(obs)
        previous = torch.from_numpy(self.options.previous[env_index])
        return (self._mixture(out, previous) * out.values).sum(-1)
