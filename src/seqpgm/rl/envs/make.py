"""Vector environments from gymnasium ids and ``dmc:domain/task`` ids, with checks up front."""

from __future__ import annotations

import difflib
import functools
import numbers
import signal
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
from gymnasium import spaces
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv
from gymnasium.wrappers import TimeLimit

from seqpgm.errors import DependencyError, InputError
from seqpgm.rl.envs._state import TAG, StateWrapper
from seqpgm.rl.envs._wrappers import ClipAction
from seqpgm.rl.envs.dmc import DMC_PREFIX, DMCEnv, parse_dmc_id
from seqpgm.rl.envs.transfer import is_transfer_id, transfer_pair
from seqpgm.rl.envs.turkey import TURKEY_CONTINUOUS_ID, TURKEY_ID

__all__ = ["SEED_LIMIT", "make_env"]

SEED_LIMIT = 2**32
"""Seeds lie below this (dm_control's RandomState takes 32-bit seeds; one rule for every id)."""

# Discrete-action tasks of seqpgm and the Box-action variant the agents can train on.
_BOX_VARIANTS = {TURKEY_ID: TURKEY_CONTINUOUS_ID}


def make_env(
    env_id: str,
    seed: int,
    num_envs: int = 1,
    *,
    asynchronous: bool | None = None,
    max_episode_steps: int | None = None,
) -> VectorEnv:
    """Make a seeded gymnasium vector env of ``num_envs`` copies of a continuous-control task.

    Parameters
    ----------
    env_id : str
        A gymnasium id with a ``Box`` action space (e.g. ``"HalfCheetah-v5"``), or a DeepMind
        Control task ``"dmc:domain/task"`` (e.g. ``"dmc:cartpole/balance"``; the custom tasks
        of :mod:`~seqpgm.rl.envs.dmc_tasks` too). Transfer ids (``dmc-transfer:NAME``) are
        runs of two tasks, not environments: :func:`~seqpgm.rl.training.train` runs them.
    seed : int
        Sub-env ``i`` uses ``seed + i``: for its first reset when ``reset`` is called without a
        seed, for its action space, and (dm_control) for the task's random state. The batched
        ``envs.action_space`` is seeded with ``seed``. Must lie in [0, 2**32 − num_envs].
    num_envs : int
        Number of sub-envs, ≥ 1.
    asynchronous : bool or None
        True: an ``AsyncVectorEnv`` (one worker process per sub-env); False: a ``SyncVectorEnv``
        (all in this process). None (default): async exactly when ``num_envs > 1``.
    max_episode_steps : int or None
        Time limit in steps, reported as truncation. None keeps the task's own limit (1000 steps
        for most MuJoCo tasks; dm_control tasks end by their time limit, also a truncation).

    Returns
    -------
    gymnasium.vector.VectorEnv
        Autoresets in ``SAME_STEP`` mode (see the module docstring: the final observation of an
        episode that ends arrives in ``infos["final_obs"]``). Observations have shape
        ``(num_envs, obs_dim)``; actions ``(num_envs, act_dim)`` are clipped to the action-space
        bounds before they reach the task, so unbounded Gaussian samples are fine. For dm_control
        tasks observations are the task's observation dict flattened, in the order of its
        observation spec, into one float32 vector, and actions live in [−1, 1] and are rescaled
        to the task's bounds. Call ``envs.reset()`` to start and ``envs.close()`` at the end.

    Raises
    ------
    InputError
        For an id that is not a str, an unknown gymnasium id (with close names suggested), an
        unknown dm_control domain or task (with the valid ones listed), a task whose action or
        observation space is not a ``Box``, or a bad ``seed`` / ``num_envs`` /
        ``asynchronous`` / ``max_episode_steps``.
    DependencyError
        If the task needs a package that is not installed (e.g. dm_control for ``dmc:`` ids).
    """
    _check_make_args(env_id, seed, num_envs, asynchronous, max_episode_steps)
    if is_transfer_id(env_id):
        first, second = transfer_pair(env_id)
        raise InputError(
            f"{env_id!r} is a transfer run, not one environment: train it with `seqpgm rl "
            f"train --env {env_id}` (or seqpgm.rl.train), or make an agent on {first!r} and "
            f"call its switch_task({second!r})"
        )
    seed, num_envs = int(seed), int(num_envs)
    if max_episode_steps is not None:
        max_episode_steps = int(max_episode_steps)
    # Built in this process first, so that a bad id or space raises here with a clear message
    # rather than in a worker process.
    first = _make_one(env_id, seed, max_episode_steps)
    tag = {
        "env_id": env_id,
        "max_episode_steps": max_episode_steps,
        "state_support": first.state_support,
    }
    if asynchronous is None:
        asynchronous = num_envs > 1
    envs: VectorEnv
    if asynchronous:
        first.close()
        workers: list[Callable[[], gym.Env]] = [
            functools.partial(_make_in_worker, env_id, seed + i, max_episode_steps)
            for i in range(num_envs)
        ]
        envs = AsyncVectorEnv(workers, autoreset_mode=AutoresetMode.SAME_STEP)
    else:
        env_fns: list[Callable[[], gym.Env]] = [
            functools.partial(_make_one, env_id, seed + i, max_episode_steps)
            for i in range(1, num_envs)
        ]
        envs = SyncVectorEnv([lambda: first, *env_fns], autoreset_mode=AutoresetMode.SAME_STEP)
    envs.action_space.seed(seed)
    envs.metadata[TAG] = tag
    return envs


def _check_int(value: Any, name: str, low: int, high: int | None = None) -> None:
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if ok and low <= value and (high is None or value <= high):
        return
    valid = f"an int ≥ {low}" if high is None else f"an int in [{low}, {high}]"
    raise InputError(f"{name} must be {valid}, got {value!r}")


def _check_make_args(
    env_id: Any, seed: Any, num_envs: Any, asynchronous: Any, max_episode_steps: Any
) -> None:
    if not isinstance(env_id, str):
        raise InputError(
            "env_id must be a str such as 'HalfCheetah-v5' or 'dmc:cartpole/balance', got "
            f"{type(env_id).__name__} {env_id!r}"
        )
    _check_int(num_envs, "num_envs", 1)
    _check_int(seed, "seed", 0, SEED_LIMIT - int(num_envs))
    if asynchronous is not None and not isinstance(asynchronous, bool):
        raise InputError(f"asynchronous must be None, True or False, got {asynchronous!r}")
    if max_episode_steps is not None:
        _check_int(max_episode_steps, "max_episode_steps", 1)


def _make_in_worker(env_id: str, seed: int, max_episode_steps: int | None) -> StateWrapper:
    """:func:`_make_one` in an async worker process, which leaves SIGINT and SIGTERM to the
    main process: Ctrl-C reaches the whole process group, and a worker that died of it would
    take the vector env down before the main process could save a checkpoint."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return _make_one(env_id, seed, max_episode_steps)


class MujocoWarning(UserWarning):
    """A warning of the MuJoCo library (its model compiler or the simulation)."""


def _warn_from_mujoco(message: str) -> None:
    warnings.warn(f"MuJoCo: {message}", MujocoWarning, stacklevel=2)


@functools.cache
def _route_mujoco_warnings() -> None:
    """Turn MuJoCo's warnings, which it prints for every model it compiles (gymnasium's
    HalfCheetah: a deprecated ``settotalmass``, once per env and evaluation), into Python
    warnings: shown once per message, and filterable. Left alone when a handler is set."""
    try:
        import mujoco
    except ImportError:
        return
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_warn_from_mujoco)


def _make_one(env_id: str, seed: int, max_episode_steps: int | None) -> StateWrapper:
    """One sub-env: the task, its time limit, action clipping and the state wrapper outside."""
    _route_mujoco_warnings()
    env: gym.Env
    if env_id.startswith(DMC_PREFIX):
        env = DMCEnv(*parse_dmc_id(env_id), seed=seed)
        if max_episode_steps is not None:
            env = TimeLimit(env, max_episode_steps)
    else:
        env = _make_gym(env_id, max_episode_steps)
    _check_spaces(env, env_id)
    wrapped = StateWrapper(ClipAction(env), env_id, seed)
    wrapped.action_space.seed(seed)
    return wrapped


def _make_gym(env_id: str, max_episode_steps: int | None) -> gym.Env:
    # "module:Id" ids register themselves on import, so only plain ids can be checked up front.
    if ":" not in env_id and env_id not in gym.registry:
        raise InputError(_unknown_gym_id(env_id))
    try:
        return gym.make(env_id, max_episode_steps=max_episode_steps)
    except gym.error.DependencyNotInstalled as exc:
        raise DependencyError(f"{env_id!r} needs a package that is not installed: {exc}") from None
    except gym.error.Error as exc:
        raise InputError(f"{_unknown_gym_id(env_id)} (gymnasium: {exc})") from None
    except ModuleNotFoundError as exc:
        raise InputError(
            f"env_id {env_id!r} asks gymnasium to import module {exc.name!r}, which is not "
            "installed"
        ) from None


def _unknown_gym_id(env_id: str) -> str:
    by_lower = {name.lower(): name for name in gym.registry}
    close = difflib.get_close_matches(env_id.lower(), list(by_lower), n=5, cutoff=0.6)
    message = f"unknown gymnasium environment id {env_id!r}"
    if close:
        message += "; did you mean " + ", ".join(repr(by_lower[c]) for c in close) + "?"
    else:
        message += "; gymnasium.pprint_registry() lists the registered ids"
    return message + " (DeepMind Control tasks are written 'dmc:domain/task')"


def _check_spaces(env: gym.Env, env_id: str) -> None:
    problem = None
    if not isinstance(env.action_space, spaces.Box):
        problem = (
            f"{env_id!r} has action space {env.action_space}; seqpgm.rl needs a continuous "
            "gymnasium.spaces.Box action space (e.g. 'HalfCheetah-v5', 'dmc:cartpole/balance')"
        )
        if env_id in _BOX_VARIANTS:
            problem += f"; {_BOX_VARIANTS[env_id]!r} is this task with a Box action"
    elif not isinstance(env.observation_space, spaces.Box):
        problem = (
            f"{env_id!r} has observation space {env.observation_space}; seqpgm.rl needs a "
            "gymnasium.spaces.Box observation space"
        )
    if problem is not None:
        env.close()
        raise InputError(problem)
