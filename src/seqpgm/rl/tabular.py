"""Tabular Q-learning with a narrow Q[s, a] or a wide Q[s, a, a_{t−1}] value (thesis §3.4.1).

The thesis argues that a value function of the state alone cannot tell apart situations that
differ only in the agent's own past (the turkey task, :mod:`seqpgm.rl.envs.turkey`), while a
*wide* value function, one that also depends on the previous action, can. This module is the
smallest learner that shows it: the same ε-greedy Q-learning update, on a table indexed either
by the observation (narrow) or by the observation and the previous action (wide).

Example
-------
>>> import gymnasium as gym
>>> import seqpgm.rl.envs  # registers seqpgm/Turkey-v0
>>> from seqpgm.rl.tabular import TabularQLearning
>>> wide = TabularQLearning(gym.make("seqpgm/Turkey-v0"), wide=True, seed=0).learn(2000)
>>> float(wide.evaluate(100, seed=0).mean())
10.0
"""

from __future__ import annotations

import numbers
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from seqpgm.errors import InputError

__all__ = ["TabularQLearning"]


class TabularQLearning:
    """Watkins' Q-learning with ε-greedy exploration on a table (thesis §3.4.1).

    The table ``q_table[s, c, a]`` holds the value of action ``a`` at observation ``s`` in
    context ``c``. Narrow (``wide=False``): one context, Q[s, a]. Wide (``wide=True``): the
    context is the previous action of the episode, or ``num_actions`` at its first step, so
    the table is Q[s, a, a_{t−1}]. Each step updates

        Q[s_t, c_t, a_t] += α (r_{t+1} + γ max_a Q[s_{t+1}, c_{t+1}, a] − Q[s_t, c_t, a_t]),

    without the bootstrap term when the step terminates the episode (a truncated one is
    bootstrapped). Greedy choices break ties uniformly at random, so a learner whose values
    cannot tell two actions apart acts at random, as the thesis' robot "randomly cooks".

    Parameters
    ----------
    env : gymnasium.Env or str
        A task, or a gymnasium id to make one, with a ``Discrete`` action space and either a
        ``Discrete`` observation space or one-hot observations in a 1-d ``Box(0, 1)`` (such as
        ``seqpgm/Turkey-v0``). Its episodes must end (terminate or truncate).
    wide : bool
        Whether the table also depends on the previous action.
    learning_rate : float
        α, in (0, 1].
    epsilon : float
        Probability of a uniformly random action while learning, in [0, 1].
    gamma : float
        Discount γ, in [0, 1].
    seed : int
        Seeds the exploration and tie-breaking generator and the task's first reset.

    Attributes
    ----------
    q_table : ndarray of float64, shape (num_observations, num_contexts, num_actions)
        The values; ``num_contexts`` is 1 (narrow) or ``num_actions + 1`` (wide). Zero before
        :meth:`learn`.
    num_episodes : int
        Episodes learnt from so far.

    Raises
    ------
    InputError
        For a task with other spaces or a hyper-parameter outside its range.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any] | str,
        *,
        wide: bool = False,
        learning_rate: float = 0.1,
        epsilon: float = 0.1,
        gamma: float = 1.0,
        seed: int = 0,
    ) -> None:
        if not isinstance(wide, bool):
            raise InputError(f"wide must be True or False, got {wide!r}")
        _check_real(learning_rate, "learning_rate", 0.0, 1.0, low_open=True)
        _check_real(epsilon, "epsilon", 0.0, 1.0)
        _check_real(gamma, "gamma", 0.0, 1.0)
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise InputError(f"seed must be a non-negative int, got {seed!r}")
        self.env = gym.make(env) if isinstance(env, str) else env
        self.num_observations = _num_observations(self.env.observation_space)
        if not isinstance(self.env.action_space, spaces.Discrete):
            raise InputError(
                f"TabularQLearning needs a Discrete action space, got {self.env.action_space}"
                " (for the turkey task use seqpgm/Turkey-v0, not its continuous variant)"
            )
        self.num_actions = int(self.env.action_space.n)
        self.wide = wide
        self.learning_rate = float(learning_rate)
        self.epsilon = float(epsilon)
        self.gamma = float(gamma)
        self.seed = int(seed)
        num_contexts = self.num_actions + 1 if wide else 1
        self.q_table = np.zeros((self.num_observations, num_contexts, self.num_actions))
        self.num_episodes = 0
        self._rng = np.random.default_rng(self.seed)

    @property
    def start_context(self) -> int:
        """The context at an episode's first step: "no previous action" (wide) or the only one."""
        return self.num_actions if self.wide else 0

    def learn(self, episodes: int) -> TabularQLearning:
        """Learn from ``episodes`` more episodes of ε-greedy play; returns ``self``.

        Parameters
        ----------
        episodes : int
            Number of episodes, ≥ 1.
        """
        _check_episodes(episodes)
        for _ in range(int(episodes)):
            # gymnasium's contract: seed the task once, at its first reset
            obs, _ = self.env.reset(seed=self.seed if self.num_episodes == 0 else None)
            state, context = self._observation_index(obs), self.start_context
            done = False
            while not done:
                if self._rng.random() < self.epsilon:
                    action = int(self._rng.integers(self.num_actions))
                else:
                    action = self._greedy(state, context, self._rng)
                obs, reward, terminated, truncated, _ = self.env.step(action)
                next_state, next_context = self._observation_index(obs), self._context(action)
                target = float(reward)
                if not terminated:
                    target += self.gamma * self.q_table[next_state, next_context].max()
                value = self.q_table[state, context, action]
                self.q_table[state, context, action] = value + self.learning_rate * (target - value)
                state, context, done = next_state, next_context, terminated or truncated
            self.num_episodes += 1
        return self

    def predict(self, obs: Any, state: int | None = None) -> tuple[int, int]:
        """The greedy action at ``obs``, ties broken by the learner's own generator.

        Parameters
        ----------
        obs
            An observation of the task.
        state : int or None
            The previous action of the episode; None at its first step. Ignored when narrow.

        Returns
        -------
        action : int
        state : int
            The state to pass with the next observation of the episode (this action).
        """
        if state is None:
            context = self.start_context
        elif isinstance(state, numbers.Integral) and 0 <= state < self.num_actions:
            context = self._context(int(state))
        else:
            raise InputError(
                f"state must be None or a previous action in [0, {self.num_actions}), got {state!r}"
            )
        action = self._greedy(self._observation_index(obs), context, self._rng)
        return action, action

    def evaluate(self, episodes: int, seed: int = 0) -> NDArray[np.float64]:
        """Undiscounted returns of the greedy policy over ``episodes`` episodes.

        Ties are broken by a generator seeded with ``seed``, so an evaluation does not change
        the learner's own generator and repeats exactly.

        Parameters
        ----------
        episodes : int
            Number of episodes, ≥ 1.
        seed : int
            Seed of the tie-breaking generator.

        Returns
        -------
        ndarray of float64, shape (episodes,)
        """
        _check_episodes(episodes)
        rng = np.random.default_rng(seed)
        returns = np.zeros(int(episodes))
        for episode in range(int(episodes)):
            obs, _ = self.env.reset()
            context, done = self.start_context, False
            while not done:
                action = self._greedy(self._observation_index(obs), context, rng)
                obs, reward, terminated, truncated, _ = self.env.step(action)
                returns[episode] += float(reward)
                context, done = self._context(action), terminated or truncated
        return returns

    def _context(self, action: int) -> int:
        return action if self.wide else 0

    def _greedy(self, state: int, context: int, rng: np.random.Generator) -> int:
        values = self.q_table[state, context]
        best = np.flatnonzero(values == values.max())
        return int(best[0] if best.size == 1 else rng.choice(best))

    def _observation_index(self, obs: Any) -> int:
        if isinstance(self.env.observation_space, spaces.Discrete):
            return int(obs) - int(self.env.observation_space.start)
        obs = np.asarray(obs)
        hot = np.flatnonzero(obs == 1)
        if obs.shape != (self.num_observations,) or hot.size != 1 or np.count_nonzero(obs) != 1:
            raise InputError(f"TabularQLearning needs one-hot observations, got {obs!r}")
        return int(hot[0])


def _num_observations(space: spaces.Space[Any]) -> int:
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    one_hot_box = (
        isinstance(space, spaces.Box)
        and len(space.shape) == 1
        and np.all(space.low == 0)
        and np.all(space.high == 1)
    )
    if not one_hot_box:
        raise InputError(
            "TabularQLearning needs a Discrete observation space or one-hot observations in a "
            f"1-d Box(0, 1), got {space}"
        )
    return int(space.shape[0])


def _check_real(value: Any, name: str, low: float, high: float, *, low_open: bool = False) -> None:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    ok = ok and (low < value if low_open else low <= value) and value <= high
    if not ok:
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}]"
        raise InputError(f"{name} must be a number in {interval}, got {value!r}")


def _check_episodes(episodes: Any) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, numbers.Integral) or episodes < 1:
        raise InputError(f"episodes must be an int ≥ 1, got {episodes!r}")
