"""Skill-Action hierarchical RL and its baselines (thesis ch. 2-3).

Public API
----------
SkillAction, PPO
    Agents in the manner of Stable-Baselines3: ``SkillAction("HalfCheetah-v5", seed=0)``,
    ``.learn(total_steps)``, ``.predict(obs, state)``, ``.save(path)``, ``.load(path)``.
SkillActionConfig, OnPolicyConfig
    Their hyper-parameters (the thesis / DAC settings by default).
make_env
    Vector environments for gymnasium ids with Box actions and ``dmc:domain/task``.
train, evaluate
    One run with its directory (logs, checkpoints, resume), and the evaluation of a run.
"""

from seqpgm.rl.algos import PPO, OnPolicyConfig, SkillAction, SkillActionConfig
from seqpgm.rl.envs import make_env
from seqpgm.rl.train import evaluate, train

__all__ = [
    "PPO",
    "OnPolicyConfig",
    "SkillAction",
    "SkillActionConfig",
    "evaluate",
    "make_env",
    "train",
]
