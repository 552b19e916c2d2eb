"""DeepMind Control suite tasks behind the gymnasium ``Env`` interface (``dmc:domain/task``).

Besides the suite's own tasks, ``dmc:`` ids name the four tasks DAC's transfer pairs add
(:mod:`seqpgm.rl.envs.dmc_tasks`): ``cheetah/backward``, ``fish/downleft``, ``walker/squat``
and ``walker/backward``.
"""

from __future__ import annotations

import difflib
import warnings
from collections.abc import Mapping
from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from seqpgm.errors import DependencyError, InputError

__all__ = ["DMC_PREFIX", "DMCEnv", "dmc_end_flags", "dmc_suite", "parse_dmc_id"]

DMC_PREFIX = "dmc:"
"""Prefix of DeepMind Control ids: ``dmc:domain/task``, e.g. ``dmc:cartpole/balance``."""


def dmc_suite() -> ModuleType:
    try:
        with warnings.catch_warnings():
            # Importing dm_control probes GLFW for a display and warns when there is none; these
            # envs never render, so the warning says nothing about them.
            warnings.filterwarnings("ignore", message=r".*DISPLAY environment variable is missing")
            from dm_control import suite
    except ImportError as exc:
        raise DependencyError(
            f"DeepMind Control ids ('{DMC_PREFIX}domain/task') need dm_control ({exc}); install "
            "it with pip install 'seqpgm[rl]'"
        ) from exc
    return suite


def parse_dmc_id(env_id: str) -> tuple[str, str]:
    domain, slash, task = env_id[len(DMC_PREFIX) :].partition("/")
    if not (domain and slash and task) or "/" in task:
        raise InputError(
            f"DeepMind Control ids are written '{DMC_PREFIX}domain/task' (e.g. "
            f"'{DMC_PREFIX}cartpole/balance'), got {env_id!r}"
        )
    tasks_by_domain = _tasks_by_domain()
    if domain not in tasks_by_domain:
        close = difflib.get_close_matches(domain, list(tasks_by_domain), n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise InputError(
            f"unknown dm_control domain {domain!r} in {env_id!r}; {hint}valid domains: "
            + ", ".join(sorted(tasks_by_domain))
        )
    if task not in tasks_by_domain[domain]:
        raise InputError(
            f"unknown task {task!r} for dm_control domain {domain!r} in {env_id!r}; valid tasks: "
            + ", ".join(sorted(tasks_by_domain[domain]))
        )
    return domain, task


def _tasks_by_domain() -> Mapping[str, tuple[str, ...]]:
    """The suite's tasks and the custom ones, by domain."""
    tasks: dict[str, tuple[str, ...]] = dict(dmc_suite().TASKS_BY_DOMAIN)
    from seqpgm.rl.envs.dmc_tasks import CUSTOM_TASKS

    for domain, task in CUSTOM_TASKS:
        tasks[domain] = (*tasks.get(domain, ()), task)
    return tasks


def dmc_end_flags(timestep: Any) -> tuple[bool, bool]:
    """(terminated, truncated) of a dm_env TimeStep.

    dm_env marks both kinds of episode end as a LAST step; the discount tells them apart: 0 is a
    true termination (no value beyond it), > 0 is the time limit, from which a learner should
    bootstrap.
    """
    if not timestep.last():
        return False, False
    terminated = bool(timestep.discount == 0)
    return terminated, not terminated


class DMCEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """A DeepMind Control suite task behind the gymnasium ``Env`` interface.

    Observations: the task's observation dict flattened in its observation-spec order, float32,
    shape (obs_dim,). Actions: shape (act_dim,) in [−1, 1], rescaled linearly to the task's bounds.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(self, domain: str, task: str, seed: int) -> None:
        suite = dmc_suite()  # first: it imports dm_control quietly
        from seqpgm.rl.envs.dmc_tasks import CUSTOM_TASKS, load_custom_task

        if (domain, task) in CUSTOM_TASKS:
            self.dm_env = load_custom_task(domain, task, seed)
        else:
            self.dm_env = suite.load(domain, task, task_kwargs={"random": seed})
        obs_spec = self.dm_env.observation_spec()
        self._keys = tuple(obs_spec)
        obs_dim = sum(int(np.prod(obs_spec[key].shape)) for key in self._keys)
        self.observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        act_spec = self.dm_env.action_spec()
        low, high = (np.asarray(b, np.float64) for b in (act_spec.minimum, act_spec.maximum))
        self._low = np.broadcast_to(low, act_spec.shape).copy()
        self._high = np.broadcast_to(high, act_spec.shape).copy()
        self.action_space = spaces.Box(-1.0, 1.0, act_spec.shape, np.float32)

    def _flatten(self, observation: Mapping[str, Any]) -> NDArray[np.float32]:
        parts = [np.ravel(observation[key]) for key in self._keys]
        return np.concatenate(parts).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            # The task draws each episode's initial state from its own RandomState; reseed it in
            # place, since the task and its helpers hold on to that object.
            self.dm_env.task.random.seed(seed)
        timestep = self.dm_env.reset()
        return self._flatten(timestep.observation), {}

    def step(
        self, action: NDArray[np.floating]
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        unit = np.asarray(action, dtype=np.float64)
        scaled = self._low + (unit + 1.0) * 0.5 * (self._high - self._low)
        timestep = self.dm_env.step(np.clip(scaled, self._low, self._high))
        terminated, truncated = dmc_end_flags(timestep)
        return (
            self._flatten(timestep.observation),
            float(timestep.reward),
            terminated,
            truncated,
            {},
        )

    def close(self) -> None:
        self.dm_env.close()
