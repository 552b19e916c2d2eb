"""Action clipping that keeps the action space's bounds visible."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

__all__ = ["ClipAction"]


class ClipAction(gym.ActionWrapper):
    """Clips actions to the action-space bounds.

    gymnasium's own ``ClipAction`` widens the action space to ±inf, which would hide the bounds
    from the agent; this one keeps the bounded space.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._low = env.action_space.low
        self._high = env.action_space.high

    def action(self, action: NDArray[np.floating]) -> NDArray[np.floating]:
        return np.clip(action, self._low, self._high)
