"""On-policy algorithms on one shared core (:mod:`seqpgm.rl.algos.base`)."""

from seqpgm.rl._registry import ALGORITHM_PATHS, resolve_algorithm
from seqpgm.rl.algos.base import OnPolicyAlgorithm, OnPolicyConfig
from seqpgm.rl.algos.options import HierarchicalAlgorithm, OptionState
from seqpgm.rl.algos.ppo import PPO
from seqpgm.rl.algos.sa import SkillAction, SkillActionConfig

ALGORITHMS: dict[str, type[OnPolicyAlgorithm]] = {
    name: resolve_algorithm(name) for name in ALGORITHM_PATHS
}
"""Algorithm classes by their ``--algo`` name (from :mod:`seqpgm.rl._registry`)."""

__all__ = [
    "ALGORITHMS",
    "PPO",
    "HierarchicalAlgorithm",
    "OnPolicyAlgorithm",
    "OnPolicyConfig",
    "OptionState",
    "SkillAction",
    "SkillActionConfig",
]
