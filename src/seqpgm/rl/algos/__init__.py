"""On-policy algorithms on one shared core (:mod:`seqpgm.rl.algos.base`)."""

from seqpgm.rl.algos.base import OnPolicyAlgorithm, OnPolicyConfig
from seqpgm.rl.algos.ppo import PPO
from seqpgm.rl.algos.sa import SkillAction, SkillActionConfig

ALGORITHMS: dict[str, type[OnPolicyAlgorithm]] = {"ppo": PPO, "sa": SkillAction}

__all__ = [
    "ALGORITHMS",
    "PPO",
    "OnPolicyAlgorithm",
    "OnPolicyConfig",
    "SkillAction",
    "SkillActionConfig",
]
