"""The four DeepMind Control tasks that DAC's transfer pairs add to the suite (thesis §3.2).

Each is a suite task with another reward (REFERENCE.md, "Environments and protocol"), on the
suite's own model, physics, time limit and control step:

* ``cheetah/backward``: ``tolerance(−speed, bounds=(RUN_SPEED, ∞), margin=RUN_SPEED,
  value_at_margin=0, sigmoid="linear")`` — cheetah/run's reward for running backwards;
* ``fish/downleft``: ``tolerance(−upright, bounds=(1, 1), margin=1)`` — fish/upright's reward
  for the torso upside down;
* ``walker/squat``: walker/stand with a stand height of 0.6 instead of 1.2;
* ``walker/backward``: walker/walk rewarding the negative horizontal velocity.

Importing this module imports dm_control; :mod:`seqpgm.rl.envs.dmc` does so only when one of
these tasks is made.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from dm_control.rl import control
from dm_control.suite import cheetah, fish, walker
from dm_control.utils import rewards

__all__ = ["CUSTOM_TASKS", "SQUAT_HEIGHT", "load_custom_task"]

SQUAT_HEIGHT = 0.6
"""Torso height above which walker/squat's standing term is 1 (walker/stand: 1.2)."""


class CheetahBackward(cheetah.Cheetah):
    """cheetah/run's task, rewarded for speed backwards."""

    def get_reward(self, physics: cheetah.Physics) -> float:
        return rewards.tolerance(
            -physics.speed(),
            bounds=(cheetah._RUN_SPEED, float("inf")),
            margin=cheetah._RUN_SPEED,
            value_at_margin=0,
            sigmoid="linear",
        )


class FishDownLeft(fish.Upright):
    """fish/upright's task, rewarded for the torso's z-axis pointing down."""

    def get_reward(self, physics: fish.Physics) -> float:
        return rewards.tolerance(-physics.upright(), bounds=(1, 1), margin=1)


class PlanarWalker(walker.PlanarWalker):
    """walker's task with a stand height and a direction of motion of its own.

    The reward is the suite's: ``stand = (3·standing + upright) / 4`` with standing the
    tolerance of the torso height above ``stand_height`` (margin half of it); with a move speed
    v > 0, ``stand·(5·move + 1) / 6`` where move is the tolerance of ``direction`` × the
    horizontal velocity above v (margin v / 2, 0.5 at the margin, linear).
    """

    def __init__(
        self, move_speed: float, stand_height: float, direction: float, random: Any = None
    ) -> None:
        super().__init__(move_speed=move_speed, random=random)
        self._stand_height = stand_height
        self._direction = direction

    def get_reward(self, physics: walker.Physics) -> float:
        standing = rewards.tolerance(
            physics.torso_height(),
            bounds=(self._stand_height, float("inf")),
            margin=self._stand_height / 2,
        )
        upright = (1 + physics.torso_upright()) / 2
        stand_reward = (3 * standing + upright) / 4
        if self._move_speed == 0:
            return stand_reward
        move_reward = rewards.tolerance(
            self._direction * physics.horizontal_velocity(),
            bounds=(self._move_speed, float("inf")),
            margin=self._move_speed / 2,
            value_at_margin=0.5,
            sigmoid="linear",
        )
        return stand_reward * (5 * move_reward + 1) / 6


def _cheetah_backward(random: Any) -> control.Environment:
    physics = cheetah.Physics.from_xml_string(*cheetah.get_model_and_assets())
    return control.Environment(
        physics, CheetahBackward(random=random), time_limit=cheetah._DEFAULT_TIME_LIMIT
    )


def _fish_downleft(random: Any) -> control.Environment:
    physics = fish.Physics.from_xml_string(*fish.get_model_and_assets())
    return control.Environment(
        physics,
        FishDownLeft(random=random),
        control_timestep=fish._CONTROL_TIMESTEP,
        time_limit=fish._DEFAULT_TIME_LIMIT,
    )


def _walker(move_speed: float, stand_height: float, direction: float) -> Callable[[Any], Any]:
    def load(random: Any) -> control.Environment:
        physics = walker.Physics.from_xml_string(*walker.get_model_and_assets())
        task = PlanarWalker(move_speed, stand_height, direction, random=random)
        return control.Environment(
            physics,
            task,
            time_limit=walker._DEFAULT_TIME_LIMIT,
            control_timestep=walker._CONTROL_TIMESTEP,
        )

    return load


CUSTOM_TASKS: dict[tuple[str, str], Callable[[Any], control.Environment]] = {
    ("cheetah", "backward"): _cheetah_backward,
    ("fish", "downleft"): _fish_downleft,
    ("walker", "squat"): _walker(0.0, SQUAT_HEIGHT, 1.0),
    ("walker", "backward"): _walker(walker._WALK_SPEED, walker._STAND_HEIGHT, -1.0),
}
"""(domain, task) → a loader ``load(random)`` of the dm_control environment."""


def load_custom_task(domain: str, task: str, random: Any) -> control.Environment:
    """The custom task ``domain/task`` with its task RNG seeded by ``random``."""
    return CUSTOM_TASKS[(domain, task)](random)
