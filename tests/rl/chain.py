"""A tiny deterministic gymnasium task for hand-checked rollouts (not MuJoCo: no exact state).

Importing this module registers its ids with gymnasium.
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces

CHAIN = "seqpgm_test/Chain-v0"  # ends by its time limit after 3 steps (truncated)
CHAIN_TERMINATING = "seqpgm_test/ChainTerminating-v0"  # ends by termination after 3 steps


class Chain(gym.Env):
    """After k steps of an episode the observation is (k, k²/4, 1) and the reward of step k is
    k, whatever the action; the episode terminates after ``terminate_at`` steps, if given."""

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, terminate_at: int | None = None) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (3,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.terminate_at = terminate_at
        self.k = 0

    def _obs(self):
        return np.array([self.k, self.k**2 / 4, 1.0])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        return self._obs(), {}

    def step(self, action):
        self.k += 1
        return self._obs(), float(self.k), self.k == self.terminate_at, False, {}


if CHAIN not in gym.registry:
    gym.register(CHAIN, entry_point=Chain, max_episode_steps=3)
    gym.register(CHAIN_TERMINATING, entry_point=Chain, kwargs={"terminate_at": 3})


GRID = "seqpgm_test/Grid-v0"  # observations (2, 3) and actions (2, 2): several axes each


class Grid(gym.Env):
    """Observations of shape (2, 3), actions of shape (2, 2); reward −|a|², 5 steps."""

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (2, 3), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2, 2), np.float32)
        self.k = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        return np.full((2, 3), 0.0), {}

    def step(self, action):
        assert action.shape == (2, 2)
        self.k += 1
        return np.full((2, 3), float(self.k)), -float(np.sum(action**2)), False, False, {}


if GRID not in gym.registry:
    gym.register(GRID, entry_point=Grid, max_episode_steps=5)


CHAIN_STAGGERED = "seqpgm_test/ChainStaggered-v0"  # sub-env seed s: episodes of 2 + s % 2 steps
CHAIN_ENDS_AT_LIMIT = "seqpgm_test/ChainEndsAtLimit-v0"  # terminates at the time limit (step 3)


class StaggeredChain(Chain):
    """A Chain whose episodes terminate after 2 steps for an even first seed, 3 for an odd one:
    two sub-envs seeded s and s + 1 start episodes at different steps."""

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.terminate_at = 2 + seed % 2
        return super().reset(seed=seed, options=options)


if CHAIN_STAGGERED not in gym.registry:
    gym.register(CHAIN_STAGGERED, entry_point=StaggeredChain, max_episode_steps=10)
    gym.register(
        CHAIN_ENDS_AT_LIMIT, entry_point=Chain, kwargs={"terminate_at": 3}, max_episode_steps=3
    )
