"""The HalfCheetah upside-down check: how much of its evaluation a run's agent spends on its back.

A HalfCheetah policy can learn to run on its back and plateau there (≈ 1000-2500 return, see
REFERENCE.md); the project's SA seeds 1-2 did so for 300k-500k+ steps. So the analysis reports,
per run, the share of evaluation steps with the torso upside down. The torso's pitch is the
hinge joint ``rooty`` of the root (gymnasium's HalfCheetah model: ``rootx`` slide, ``rootz``
slide, ``rooty`` hinge, so ``qpos[2]``; looked up by name here); 0 is upright, and the torso is
upside down where cos(angle) < 0.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from seqpgm.errors import DataError, InputError

__all__ = ["UPSIDE_DOWN_FLAG", "is_half_cheetah", "upside_down_share"]

UPSIDE_DOWN_FLAG = 0.1
"""A run is flagged "upside down" when more than this share of its evaluation steps is. An
upright runner spends none (PPO at 1M steps: 0.0 over 3 episodes); a policy that flips over
during its episodes spends much more (SA, seed 0, 1M steps: 0.41, return ≈ 1000), but rarely
all of it, so the flag is not "more than half"."""

_SNAPSHOT = re.compile(r"step_(\d+)\.pt")


def is_half_cheetah(env_id: str) -> bool:
    """Whether ``env_id`` is a gymnasium HalfCheetah task (any version)."""
    return env_id.split("-")[0] == "HalfCheetah"


def upside_down_share(
    run_dir: str | os.PathLike[str],
    at: int | None = None,
    episodes: int = 3,
    seed_offset: int = 10_000,
    deterministic: bool = False,
) -> dict[str, Any]:
    """Share of evaluation steps a HalfCheetah run's agent spends with its torso upside down.

    The agent runs ``episodes`` fresh episodes exactly as :func:`seqpgm.rl.evaluate` runs them
    (the same loop: env and ``predict_generator`` seeded with the training seed +
    ``seed_offset``, sampled actions unless ``deterministic``). Every step's state, the one
    the agent acts on, counts: upside down where cos(rooty angle) < 0.

    Parameters
    ----------
    run_dir : path-like
        A HalfCheetah run directory.
    at : int, optional
        Use the agent as it was at this step: the first kept snapshot
        ``checkpoints/step_N.pt`` with N ≥ ``at`` (``step_{at}.pt`` itself when the run kept
        one there), else ``final.pt``, else ``checkpoint.pt``. None: ``final.pt``, else
        ``checkpoint.pt``.
    episodes : int
        Evaluation episodes (1000 steps each), ≥ 1.
    seed_offset : int
        Added to the training seed to seed the evaluation (as :func:`seqpgm.rl.evaluate`).
    deterministic : bool
        Mean actions (and most likely skills) instead of samples.

    Returns
    -------
    dict
        ``share`` (in [0, 1]), ``upside_down`` (share > :data:`UPSIDE_DOWN_FLAG`),
        ``share_se`` (its standard error over the episodes), ``borderline`` (the flag is
        within two standard errors of the threshold: more episodes, or another seed offset,
        may turn it), ``episode_shares`` (each episode's share), ``steps``
        (evaluation steps), ``upside_down_steps``, ``returns`` (per episode), ``checkpoint``
        (the file used) and ``checkpoint_step`` (the agent's training step in it).

    Raises
    ------
    InputError
        When ``run_dir`` is not a run directory of a HalfCheetah task, or for a bad ``at`` or
        ``episodes``.
    DataError
        When the run holds no agent file, or the task's model has no ``rooty`` hinge.
    """
    from seqpgm.rl.analysis._runs import read_config
    from seqpgm.rl.training import _run_episodes

    if at is not None and (isinstance(at, bool) or not isinstance(at, int) or at < 1):
        raise InputError(f"at must be a positive step count or None, got {at!r}")
    directory = Path(run_dir)
    env_id = read_config(directory)["env"]
    if not is_half_cheetah(env_id):
        raise InputError(
            f"the upside-down check is defined for HalfCheetah runs; {directory} is a run on "
            f"{env_id}"
        )
    agent_file = agent_file_at(directory, at)
    angles: list[float] = []

    def record_pitch(env: Any) -> None:
        task = env.envs[0].unwrapped  # a single synchronous env (the evaluation loop's)
        angles.append(float(task.data.qpos[_pitch_index(task.model, env_id)]))

    returns, lengths, step = _run_episodes(
        agent_file, episodes, deterministic, seed_offset, record_pitch
    )
    flipped = np.cos(np.asarray(angles)) < 0
    share = float(flipped.mean())
    per_episode = np.array(
        [part.mean() for part in np.split(flipped, np.cumsum(lengths)[:-1]) if part.size]
    )
    # the share's standard error over episodes: a policy that flips in some episodes and not
    # in others gives a share that moves with the episodes drawn
    se = float(per_episode.std(ddof=1) / np.sqrt(per_episode.size)) if per_episode.size > 1 else 0.0
    return {
        "share": share,
        "upside_down": share > UPSIDE_DOWN_FLAG,
        "share_se": se,
        "borderline": abs(share - UPSIDE_DOWN_FLAG) < 2 * se,
        "episode_shares": per_episode.tolist(),
        "steps": int(flipped.size),
        "upside_down_steps": int(flipped.sum()),
        "returns": returns,
        "checkpoint": str(agent_file),
        "checkpoint_step": step,
    }


def agent_file_at(directory: Path, at: int | None) -> Path:
    """The agent file :func:`upside_down_share` uses for step ``at`` (see there)."""
    from seqpgm.rl.training import _latest_agent_file

    if at is not None and (directory / "checkpoints").is_dir():
        snapshots = sorted(
            (int(match.group(1)), path)
            for path in (directory / "checkpoints").iterdir()
            if (match := _SNAPSHOT.fullmatch(path.name))
        )
        for step, path in snapshots:
            if step >= at:
                return path
    return _latest_agent_file(directory)


def _pitch_index(model: Any, env_id: str) -> int:
    """Where the root's pitch (hinge ``rooty``) sits in ``qpos``."""
    import mujoco

    try:
        joint = model.joint("rooty")
    except KeyError:
        raise DataError(f"{env_id}'s model has no joint 'rooty' (the torso's pitch)") from None
    if model.jnt_type[joint.id] != mujoco.mjtJoint.mjJNT_HINGE:
        raise DataError(f"{env_id}'s joint 'rooty' is not a hinge; its angle is not the pitch")
    return int(joint.qposadr[0])
