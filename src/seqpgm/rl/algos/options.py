"""What every hierarchical agent carries between steps: the option of each env.

A hierarchical policy conditions its next choice on the option it used last, o_{t−1} (SA:
P(o_t | s_t, ô_{t−1}), thesis eq. 2.35; the option baselines: π̂(o | s, o⁻), eq. 2.6). At an
episode's first step there is none: a *start token* takes its place (SA: index M of the
learned start context; by default the number of options). :class:`OptionState` holds o_{t−1}
and the step within the episode per env; :class:`HierarchicalAlgorithm` wires it into the
on-policy core: reset at episode starts, saved and restored with the agent, logged to
``skills.csv``, and carried by ``predict(obs, state)`` as the returned state.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm.rl.algos.base import OnPolicyAlgorithm, RolloutLogger

__all__ = ["HierarchicalAlgorithm", "OptionState"]


class OptionState:
    """The previous option and the step within the episode, per env.

    Parameters
    ----------
    num_envs : int
    num_options : int
        Options 0 … num_options − 1.
    start_token : int, optional
        The "previous option" at an episode's first step; ``num_options`` when None.

    Attributes
    ----------
    previous : ndarray of int64, shape (num_envs,)
        o_{t−1} of each env (``start_token`` at an episode's first step).
    steps : ndarray of int64, shape (num_envs,)
        Steps taken in each env's current episode.
    """

    def __init__(self, num_envs: int, num_options: int, start_token: int | None = None) -> None:
        self.num_options = num_options
        self.start_token = num_options if start_token is None else start_token
        self.previous = np.full(num_envs, self.start_token, dtype=np.int64)
        self.steps = np.zeros(num_envs, dtype=np.int64)

    def reset(self, env_index: NDArray[np.int64]) -> None:
        """These envs start an episode: no previous option, step 0."""
        self.previous[env_index] = self.start_token
        self.steps[env_index] = 0

    def advance(self, option: NDArray[np.int64]) -> None:
        """Every env took one step with ``option`` (N,), the previous option of the next."""
        self.steps += 1
        self.previous = option

    def state_dict(self) -> dict[str, torch.Tensor]:
        """For the checkpoint (copies)."""
        return {
            "previous": torch.from_numpy(self.previous.copy()),
            "steps": torch.from_numpy(self.steps.copy()),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict`."""
        previous = state["previous"].numpy().astype(np.int64)
        steps = state["steps"].numpy().astype(np.int64)
        if previous.shape != self.previous.shape or steps.shape != self.steps.shape:
            raise ValueError(
                f"option state for {previous.shape[0]} envs, the agent has {self.steps.shape[0]}"
            )
        self.previous, self.steps = previous, steps

    def for_predict(
        self, state: Any, episode_start: NDArray[np.bool_] | None, batch: int
    ) -> torch.Tensor:
        """The previous options (batch,) for ``predict``: ``state`` as returned by the last call
        (None: every row starts an episode), the start token where ``episode_start``. The
        caller's array is not modified."""
        if state is None:
            previous = torch.full((batch,), self.start_token, dtype=torch.long)
        else:
            previous = torch.as_tensor(np.asarray(state), dtype=torch.long).reshape(batch).clone()
        if episode_start is not None:
            previous[torch.as_tensor(np.asarray(episode_start, dtype=bool))] = self.start_token
        return previous


class HierarchicalAlgorithm(OnPolicyAlgorithm):
    """An on-policy agent that chooses an option per step, then an action given it.

    A subclass says how many options there are (:meth:`_num_options`; the start token is
    :meth:`_start_token`), calls :meth:`_advance_options` with the options it chose in
    ``_act`` (after reading ``self.options.previous``), stores them in the rollout field
    :attr:`option_field`, and implements :meth:`_predict_options`. Reset, checkpointing,
    the ``skills.csv`` log and ``predict``'s state are handled here.
    """

    option_field: ClassVar[str] = "option"
    """The rollout field holding o_t (logged to skills.csv)."""
    termination_field: ClassVar[str | None] = None
    """The rollout field holding whether o_t was chosen anew at t (1 at an episode's start),
    logged as skills.csv's ``termination`` column; None for agents without terminations (SA
    chooses a skill at every step)."""

    def __init__(self, env: str, seed: int = 0, num_envs: int = 1, **hparams: Any) -> None:
        super().__init__(env, seed, num_envs, **hparams)
        self.options = OptionState(num_envs, self._num_options(), self._start_token())
        self._option_log: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []

    # -- hooks ----------------------------------------------------------------------------------
    def _num_options(self) -> int:
        raise NotImplementedError  # pragma: no cover - abstract

    def _start_token(self) -> int:
        """The previous option at an episode's first step (default: the number of options)."""
        return self._num_options()

    def _predict_options(
        self,
        obs: torch.Tensor,
        previous: torch.Tensor,
        deterministic: bool,
        deterministic_skills: bool,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Options (B,) and actions (B, action_dim) given the previous options (B,): the
        most likely options where ``deterministic_skills``, mean actions where
        ``deterministic``, else samples (options first)."""
        raise NotImplementedError  # pragma: no cover - abstract

    # -- the option state in the core's loop ----------------------------------------------------
    def _on_episode_start(self, env_index: NDArray[np.int64]) -> None:
        self.options.reset(env_index)

    def _start_rollout(self, length: int) -> None:
        self._option_log = []

    def _advance_options(self, option: NDArray[np.int64]) -> None:
        """Record this step's options (for skills.csv) and make them the previous ones."""
        if self._logger is not None:  # skills.csv rows, written once per rollout
            self._option_log.append((self._episodes_done.copy(), self.options.steps.copy()))
        self.options.advance(option)

    def _collect(self, length: int, logger: RolloutLogger | None) -> dict[str, torch.Tensor]:
        store = super()._collect(length, logger)
        if self._logger is not None and self._option_log:
            log = self._option_log
            episodes = np.stack([e for e, _ in log]).reshape(-1)
            t = np.stack([t for _, t in log]).reshape(-1)
            envs = np.tile(np.arange(self.num_envs), len(log))
            chosen = store[self.option_field][: len(log)].reshape(-1).numpy()
            if self.termination_field is None:  # loggers written for SA take four columns
                self._logger.skills(envs, episodes, t, chosen)
            else:
                ended = store[self.termination_field][: len(log)].reshape(-1).numpy()
                self._logger.skills(envs, episodes, t, chosen, ended)
        return store

    def _predict(
        self,
        obs: torch.Tensor,
        state: Any,
        episode_start: NDArray[np.bool_] | None,
        deterministic: bool,
        deterministic_skills: bool,
    ) -> tuple[torch.Tensor, Any]:
        previous = self.options.for_predict(state, episode_start, obs.shape[0])
        option, action = self._predict_options(obs, previous, deterministic, deterministic_skills)
        return action, option.numpy()

    def _extra_state(self) -> dict[str, Any]:
        return {"options": self.options.state_dict()}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self.options.load_state_dict(state["options"])
