"""The thanksgiving-turkey task of thesis §3.4.1, where Q[s, a] fails and Q[s, a, a_{t−1}] succeeds.

A robot that sees the turkey only through a camera must stuff it and then roast it. It observes
either a raw or a cooked turkey and cannot see whether the turkey is stuffed. Roasting a stuffed
turkey earns +10, roasting an unstuffed one −10, stuffing 0. Because stuffing leaves the image
unchanged, a value function of the observation alone, Q[s, a], sees one situation (a raw turkey)
where there are two (stuffed or not), while Q[s, a, a_{t−1}] tells them apart by the previous
action.

Importing this module (which ``import seqpgm.rl.envs`` does) registers two gymnasium ids:

``seqpgm/Turkey-v0``
    The task as the thesis states it: ``Discrete(2)`` actions (0 stuff, 1 roast), for tabular
    learners such as :class:`seqpgm.rl.tabular.TabularQLearning`.
``seqpgm/TurkeyContinuous-v0``
    The same task with a ``Box(-1, 1, (1,))`` action, for the Box-action agents of
    :mod:`seqpgm.rl` (PPO, SA, the option baselines): a < 0 stuffs, a ≥ 0 roasts, so a
    Gaussian policy's mean starts at the boundary between the two.

Episode rules (where the thesis is silent)
------------------------------------------
* An episode is one turkey. It starts raw and unstuffed: observation "raw".
* Stuffing stuffs the turkey (stuffing a stuffed turkey changes nothing) and earns 0; the
  observation stays "raw".
* Roasting earns +10 if the turkey is stuffed, −10 if not, shows the cooked turkey and
  *terminates* the episode: there is one turkey to roast.
* After ``max_steps`` steps (default 2: one to stuff, one to roast) the episode *terminates*
  whatever was done; a turkey still raw then earns nothing. This is part of the task (the
  guests arrive), not a time limit, so it is reported as termination and must not be
  bootstrapped.

Why these rules. With them (obs, a_{t−1}) is the full state: "raw" after no action is an
unstuffed turkey at the first step, "raw" after stuffing is a stuffed turkey at the last step,
and roasting ends the episode. So Q[s, a, a_{t−1}] learns the optimal policy (stuff, then roast;
return 10 γ) exactly. A memoryless policy that stuffs with probability p earns
−10 (1 − p)(1 − γ p) ≤ 0 (:func:`memoryless_return`): every memoryless policy that ever roasts
loses on average, and the best of them is never to roast (return 0); the thesis' "random cook",
p = 1/2, earns −2.5 undiscounted. With a longer episode a *stochastic* memoryless policy
could stuff many times and roast at a random later step, which approaches +10 as the episode
grows (a memoryless escape from the aliasing that the thesis' argument does not consider);
``max_steps`` > 2 lets one study that, and :func:`best_memoryless_policy` gives its exact
value. The recommended discount is γ = 1 (an episode has at most ``max_steps`` steps); the
optimal policy and the memoryless bound 0 are the same for every γ in (0, 1].

Observations are one-hot ``float32`` vectors of ``Box(0, 1, (2,))`` (``[1, 0]`` raw,
``[0, 1]`` cooked), so that both the Box-observation networks of :mod:`seqpgm.rl` and a
tabular learner can read them. ``info["stuffed"]`` reports the hidden state for tests and
diagnostics; an agent that reads it no longer solves the thesis' problem.
"""

from __future__ import annotations

import numbers
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

from seqpgm.errors import InputError
from seqpgm.rl._gym_ids import TURKEY_CONTINUOUS_ID, TURKEY_ID, register_ids

__all__ = [
    "COOKED",
    "RAW",
    "ROAST",
    "STUFF",
    "TURKEY_CONTINUOUS_ID",
    "TURKEY_ID",
    "TurkeyEnv",
    "best_memoryless_policy",
    "memoryless_return",
    "optimal_return",
]


STUFF, ROAST = 0, 1
"""Action indices (of the discrete task; the continuous one maps a < 0 to STUFF)."""
RAW, COOKED = 0, 1
"""Observation indices: the position of the 1 in the one-hot observation."""

STUFFED_ROAST_REWARD = 10.0
UNSTUFFED_ROAST_REWARD = -10.0
STUFF_REWARD = 0.0


class TurkeyEnv(gym.Env[NDArray[np.float32], Any]):
    """The turkey task of thesis §3.4.1 (the module docstring states the episode rules).

    Parameters
    ----------
    continuous : bool
        False (``seqpgm/Turkey-v0``): actions are ``Discrete(2)``, 0 stuff and 1 roast. True
        (``seqpgm/TurkeyContinuous-v0``): the action is a float array of shape (1,) in
        ``Box(-1, 1)``; a < 0 stuffs and a ≥ 0 roasts (only the sign matters, so values
        outside [−1, 1] are read the same way).
    max_steps : int
        Steps after which the episode terminates if the turkey was not roasted, ≥ 1 (default 2).

    Raises
    ------
    InputError
        From the constructor for a bad ``max_steps``; from :meth:`step` for an action outside
        the action space (or a NaN), or a step before :meth:`reset` or after the episode ended.
    """

    metadata = {"render_modes": []}  # noqa: RUF012  (gymnasium's convention)

    def __init__(self, continuous: bool = False, max_steps: int = 2) -> None:
        if not isinstance(continuous, bool):
            raise InputError(f"continuous must be True or False, got {continuous!r}")
        _check_max_steps(max_steps)
        self.continuous = continuous
        self.max_steps = int(max_steps)
        self.observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)
        self.action_space: spaces.Space[Any]
        if continuous:
            self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        else:
            self.action_space = spaces.Discrete(2)
        # None before the first reset and after an episode ends: stepping then is an error.
        self.steps: int | None = None
        self.stuffed = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode with a raw, unstuffed turkey.

        The task is deterministic; ``seed`` seeds ``np_random`` (gymnasium's contract) and
        nothing else depends on it. ``options`` is not used.

        Returns
        -------
        obs : ndarray of float32, shape (2,)
            ``[1, 0]``, the raw turkey.
        info : dict
            ``{"stuffed": False, "steps": 0}``.
        """
        super().reset(seed=seed)
        self.steps, self.stuffed = 0, False
        return _one_hot(RAW), self._info()

    def step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Stuff or roast the turkey.

        Parameters
        ----------
        action : int or ndarray
            0 (stuff) or 1 (roast); for the continuous task a float array of shape (1,),
            negative to stuff, non-negative to roast.

        Returns
        -------
        obs : ndarray of float32, shape (2,)
            ``[0, 1]`` after roasting, else ``[1, 0]``.
        reward : float
            +10 roasting a stuffed turkey, −10 roasting an unstuffed one, 0 stuffing.
        terminated : bool
            True after roasting and after ``max_steps`` steps.
        truncated : bool
            Always False (the task has no time limit of its own; see the module docstring).
        info : dict
            ``"stuffed"`` (the hidden state after the step) and ``"steps"`` (steps so far).
        """
        if self.steps is None:
            raise InputError(
                "TurkeyEnv.step was called before reset() or after the episode ended (the "
                "turkey was roasted or max_steps was reached); call reset() first"
            )
        roast = self._roasts(action)
        self.steps += 1
        if roast:
            reward = STUFFED_ROAST_REWARD if self.stuffed else UNSTUFFED_ROAST_REWARD
            obs = _one_hot(COOKED)
        else:
            reward, obs = STUFF_REWARD, _one_hot(RAW)
            self.stuffed = True
        info = self._info()
        terminated = roast or self.steps == self.max_steps
        if terminated:
            self.steps = None
        return obs, reward, terminated, False, info

    def _roasts(self, action: Any) -> bool:
        """Whether ``action`` roasts; raises InputError for an action the task does not have."""
        if self.continuous:
            try:
                value = np.asarray(action)
            except ValueError:  # e.g. a ragged nested list
                value = np.empty(0)
            if value.shape != (1,) or value.dtype.kind not in "iuf" or np.isnan(value[0]):
                raise InputError(
                    "TurkeyContinuous takes a real array of shape (1,) (negative: stuff, "
                    f"non-negative: roast), got {action!r}"
                )
            return bool(value[0] >= 0)
        if isinstance(action, bool | np.bool_) or action not in self.action_space:
            raise InputError(f"Turkey takes the action 0 (stuff) or 1 (roast), got {action!r}")
        return int(action) == ROAST

    def _info(self) -> dict[str, Any]:
        return {"stuffed": self.stuffed, "steps": self.steps}


def _one_hot(index: int) -> NDArray[np.float32]:
    obs = np.zeros(2, np.float32)
    obs[index] = 1.0
    return obs


def optimal_return(max_steps: int = 2, gamma: float = 1.0) -> float:
    """Expected discounted return of the optimal policy (stuff, then roast), thesis §3.4.1.

    Parameters
    ----------
    max_steps : int
        The task's ``max_steps``, ≥ 1.
    gamma : float
        Discount in [0, 1].

    Returns
    -------
    float
        10 γ when there is time to stuff and roast (``max_steps`` ≥ 2); otherwise 0 (never
        roasting an unstuffed turkey is best).
    """
    _check_analysis_args(max_steps, gamma)
    return gamma * STUFFED_ROAST_REWARD if max_steps >= 2 else STUFF_REWARD


def memoryless_return(stuff_probability: float, max_steps: int = 2, gamma: float = 1.0) -> float:
    """Expected discounted return of the memoryless policy that stuffs with probability p.

    Every policy of a raw-turkey observation alone is such a policy (the cooked turkey is
    only seen when the episode ends). Roasting at the first step earns −10; otherwise the
    turkey is stuffed and the first roast, at step j ≤ ``max_steps``, earns 10 γ^{j−1}:

        V(p) = (1 − p) (−10 + 10 Σ_{j=1}^{max_steps−1} (γ p)^j),

    which for ``max_steps`` = 2 is −10 (1 − p)(1 − γ p).

    Parameters
    ----------
    stuff_probability : float
        p in [0, 1].
    max_steps : int
        The task's ``max_steps``, ≥ 1.
    gamma : float
        Discount in [0, 1].

    Returns
    -------
    float
    """
    _check_analysis_args(max_steps, gamma)
    if not 0.0 <= stuff_probability <= 1.0:
        raise InputError(f"stuff_probability must lie in [0, 1], got {stuff_probability!r}")
    return float(_memoryless_polynomial(max_steps, gamma)(stuff_probability))


def best_memoryless_policy(max_steps: int = 2, gamma: float = 1.0) -> tuple[float, float]:
    """The best memoryless policy and its return: the most Q[s, a] can reach (thesis §3.4.1).

    Maximises the polynomial :func:`memoryless_return` over p in [0, 1] exactly, among the
    end points and the real roots of its derivative.

    Parameters
    ----------
    max_steps : int
        The task's ``max_steps``, ≥ 1.
    gamma : float
        Discount in [0, 1].

    Returns
    -------
    stuff_probability : float
        The maximising p (the largest one if several tie). For ``max_steps`` ≤ 2 it is 1:
        never roasting, with return 0.
    value : float
        Its expected discounted return.
    """
    _check_analysis_args(max_steps, gamma)
    value_of = _memoryless_polynomial(max_steps, gamma)
    roots = value_of.deriv().roots()
    real = roots.real[(np.abs(roots.imag) < 1e-12) & (roots.real >= 0) & (roots.real <= 1)]
    candidates = np.concatenate([[1.0, 0.0], np.sort(real)[::-1]])
    values = value_of(candidates)
    best = int(np.argmax(values))
    return float(candidates[best]), float(values[best])


def _memoryless_polynomial(max_steps: int, gamma: float) -> Polynomial:
    # (1 − p) · (−10 + 10 Σ_{j=1}^{k−1} γ^j p^j), coefficients in increasing powers of p
    inner = STUFFED_ROAST_REWARD * gamma ** np.arange(max_steps, dtype=float)
    inner[0] = UNSTUFFED_ROAST_REWARD
    return Polynomial([1.0, -1.0]) * Polynomial(inner)


def _check_max_steps(max_steps: Any) -> None:
    if not isinstance(max_steps, numbers.Integral) or isinstance(max_steps, bool) or max_steps < 1:
        raise InputError(f"max_steps must be an int ≥ 1, got {max_steps!r}")


def _check_analysis_args(max_steps: Any, gamma: Any) -> None:
    _check_max_steps(max_steps)
    if isinstance(gamma, bool) or not isinstance(gamma, numbers.Real) or not 0.0 <= gamma <= 1.0:
        raise InputError(f"gamma must be a number in [0, 1], got {gamma!r}")


register_ids(gym)  # what `import seqpgm.rl` has done already, unless gymnasium came later
