"""Skill-Action hierarchical RL and its baselines (thesis ch. 2-3).

Public API
----------
SkillAction, PPO
    Agents in the manner of Stable-Baselines3: ``SkillAction("HalfCheetah-v5", seed=0)``,
    ``.learn(total_timesteps, reset_num_timesteps=True)``, ``.predict(obs, state)`` (from its
    own seeded generator), ``.save(path)``, ``.load(path)``, ``.freeze(names)`` /
    ``.unfreeze()``.
SkillActionConfig, OnPolicyConfig
    Their hyper-parameters (the thesis / DAC settings by default).
make_env
    Vector environments for gymnasium ids with Box actions and ``dmc:domain/task``.
train, evaluate
    One run with its directory (logs, checkpoints, resume, Ctrl-C), and the evaluation of a
    run.

torch and gymnasium are imported when one of these is first used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from seqpgm._util.lazy import lazy_attributes

if TYPE_CHECKING:
    from seqpgm.rl.algos import PPO, OnPolicyConfig, SkillAction, SkillActionConfig
    from seqpgm.rl.envs import make_env
    from seqpgm.rl.training import evaluate, train

__all__ = [
    "PPO",
    "OnPolicyConfig",
    "SkillAction",
    "SkillActionConfig",
    "evaluate",
    "make_env",
    "train",
]

__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "PPO": "seqpgm.rl.algos",
        "OnPolicyConfig": "seqpgm.rl.algos",
        "SkillAction": "seqpgm.rl.algos",
        "SkillActionConfig": "seqpgm.rl.algos",
        "make_env": "seqpgm.rl.envs",
        "evaluate": "seqpgm.rl.training",
        "train": "seqpgm.rl.training",
    },
)
