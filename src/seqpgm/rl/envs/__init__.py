"""Environments for :mod:`seqpgm.rl`: gymnasium ids and DeepMind Control tasks as vector envs.

:func:`make_env` turns an id into a gymnasium vector env: any gymnasium id whose action space is a
``Box`` (the ten MuJoCo ``*-v5`` tasks are the reference set), or a DeepMind Control task written
``dmc:domain/task``. :func:`get_env_state` / :func:`set_env_state` capture and restore everything
that decides the next step of such a vector env, as torch tensors and plain Python values, so
that a run killed and resumed from a checkpoint steps bit-identically to one that was not. That
is possible for gymnasium MuJoCo envs and dm_control tasks; :func:`env_state_support` says
whether a vector env is one of them (and if not, why not).

Modules: :mod:`~seqpgm.rl.envs.make` (ids, checks, :func:`make_env`),
:mod:`~seqpgm.rl.envs.dmc` (the dm_control adapter), ``_state`` (exact state capture) and
:mod:`~seqpgm.rl.envs.turkey` (the turkey task of thesis §3.4.1; importing this package
registers its gymnasium ids ``seqpgm/Turkey-v0`` and ``seqpgm/TurkeyContinuous-v0``).

Autoreset
---------
The vector envs autoreset in gymnasium's ``SAME_STEP`` mode. When sub-env ``i`` ends at a step,
the observation that step returns for ``i`` is already the first one of its next episode; the
last observation of the finished episode is ``infos["final_obs"][i]`` and its info dict
``infos["final_info"]`` (both valid where ``infos["_final_obs"][i]`` is True). A learner that
bootstraps truncated episodes must take the bootstrap value at ``final_obs``, not at the returned
observation. (The default ``NEXT_STEP`` mode would instead spend the following step on the reset
and ignore its action.)
"""

from __future__ import annotations

from seqpgm.errors import DependencyError

try:
    import gymnasium  # noqa: F401
    import torch  # noqa: F401
except ImportError as exc:  # pragma: no cover - the rl extra is installed in development
    raise DependencyError(
        f"seqpgm.rl.envs needs gymnasium[mujoco] and torch ({exc}); install them with "
        "pip install 'seqpgm[rl]'"
    ) from exc

from seqpgm.rl.envs._state import env_state_support, get_env_state, set_env_state
from seqpgm.rl.envs.dmc import DMC_PREFIX
from seqpgm.rl.envs.make import SEED_LIMIT, make_env
from seqpgm.rl.envs.turkey import TURKEY_CONTINUOUS_ID, TURKEY_ID

__all__ = [
    "DMC_PREFIX",
    "SEED_LIMIT",
    "TURKEY_CONTINUOUS_ID",
    "TURKEY_ID",
    "env_state_support",
    "get_env_state",
    "make_env",
    "set_env_state",
]
