"""``evaluate_policy``: Stable-Baselines3's evaluation of an agent object on an environment,
beside :func:`seqpgm.rl.evaluate`, which evaluates a run directory."""

from __future__ import annotations

from typing import Any

import numpy as np

from seqpgm.errors import InputError

__all__ = ["evaluate_policy"]


def evaluate_policy(
    model: Any,
    env: Any,
    n_eval_episodes: int = 10,
    deterministic: bool = True,
    reward_threshold: float | None = None,
    return_episode_rewards: bool = False,
    *,
    seed: int | None = None,
) -> tuple[float, float] | tuple[list[float], list[int]]:
    """Run ``n_eval_episodes`` episodes of ``model`` on ``env``, as SB3's ``evaluate_policy``.

    Parameters
    ----------
    model : agent
        Anything with SB3's ``predict(obs, state, episode_start, deterministic)`` returning
        ``(action, state)``: PPO, SkillAction and the option baselines (whose state, the skill
        or option, is passed back at every step and reset at an episode's start).
    env : gymnasium.Env or str
        An environment instance (used as it is, never closed), or an id as ``rl train``
        takes it (a gymnasium id or ``dmc:domain/task``; made here, seeded with ``seed``, and
        closed after).
    n_eval_episodes : int
        Episodes to run, ≥ 1.
    deterministic : bool
        Mean actions and the most likely skills (True, SB3's default) or samples from the
        model's own ``predict_generator``.
    reward_threshold : float, optional
        Raise InputError when the mean return is below it (SB3 asserts).
    return_episode_rewards : bool
        Return every episode's return and length instead of their mean and std.
    seed : int, optional
        Seeds the first ``reset`` (the episodes after it continue the env's generator); for
        an id, also the environment. None: the env's own state.

    Returns
    -------
    (mean, std) : tuple of float
        Of the episodes' undiscounted returns (std with ddof 0, as numpy's and SB3's).
    (returns, lengths) : tuple of list
        With ``return_episode_rewards``.

    Notes
    -----
    SB3's ``render``, ``callback`` and ``warn`` (about a missing ``Monitor`` wrapper: returns
    here are summed from the rewards ``env.step`` gives) are not taken. Vector environments are
    not taken either: give one environment.
    """
    if isinstance(n_eval_episodes, bool) or not isinstance(n_eval_episodes, int | np.integer):
        raise InputError(f"n_eval_episodes must be a positive integer, got {n_eval_episodes!r}")
    if n_eval_episodes < 1:
        raise InputError(f"n_eval_episodes must be a positive integer, got {n_eval_episodes!r}")
    if not callable(getattr(model, "predict", None)):
        raise InputError(
            f"model must have a predict(obs, state) method, got {type(model).__name__}"
        )
    made = isinstance(env, str)
    if made:
        from seqpgm.rl.envs.make import _make_one

        env = _make_one(env, 0 if seed is None else seed, None)
    elif not callable(getattr(env, "step", None)) or hasattr(env, "num_envs"):
        raise InputError(
            f"env must be one gymnasium.Env (not a vector env) or an env id, got "
            f"{type(env).__name__}"
        )
    try:
        returns, lengths = _run_episodes(model, env, int(n_eval_episodes), deterministic, seed)
    finally:
        if made:
            env.close()
    mean, std = float(np.mean(returns)), float(np.std(returns))
    if reward_threshold is not None and mean < reward_threshold:
        raise InputError(f"mean return {mean:.4g} is below reward_threshold {reward_threshold:g}")
    if return_episode_rewards:
        return returns, lengths
    return mean, std


def _run_episodes(
    model: Any, env: Any, n_episodes: int, deterministic: bool, seed: int | None
) -> tuple[list[float], list[int]]:
    returns: list[float] = []
    lengths: list[int] = []
    obs, _ = env.reset(seed=seed)
    for _ in range(n_episodes):
        state, total, length, done = None, 0.0, 0, False
        start = np.ones(1, dtype=bool)
        while not done:
            action, state = model.predict(
                obs, state=state, episode_start=start, deterministic=deterministic
            )
            obs, reward, terminated, truncated, _ = env.step(action)
            start = np.zeros(1, dtype=bool)
            total += float(reward)
            length += 1
            done = bool(terminated or truncated)
        returns.append(total)
        lengths.append(length)
        obs, _ = env.reset()
    return returns, lengths
