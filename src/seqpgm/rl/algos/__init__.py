"""On-policy algorithms on one shared core (:mod:`seqpgm.rl.algos.base`)."""

from seqpgm.rl._registry import ALGORITHM_PATHS, resolve_algorithm
from seqpgm.rl.algos.ahp import AHP
from seqpgm.rl.algos.base import OnPolicyAlgorithm, OnPolicyConfig
from seqpgm.rl.algos.dac import DAC, DACConfig
from seqpgm.rl.algos.oc import OptionCritic, OptionCriticConfig
from seqpgm.rl.algos.options import HierarchicalAlgorithm, OptionState
from seqpgm.rl.algos.ppo import PPO
from seqpgm.rl.algos.ppoc import PPOC, PPOCConfig
from seqpgm.rl.algos.sa import SkillAction, SkillActionConfig
from seqpgm.rl.algos.wsa import WideSkillAction, WideSkillActionConfig

ALGORITHMS: dict[str, type[OnPolicyAlgorithm]] = {
    name: resolve_algorithm(name) for name in ALGORITHM_PATHS
}
"""Algorithm classes by their ``--algo`` name (from :mod:`seqpgm.rl._registry`)."""

__all__ = [
    "AHP",
    "ALGORITHMS",
    "DAC",
    "PPO",
    "PPOC",
    "DACConfig",
    "HierarchicalAlgorithm",
    "OnPolicyAlgorithm",
    "OnPolicyConfig",
    "OptionCritic",
    "OptionCriticConfig",
    "OptionState",
    "PPOCConfig",
    "SkillAction",
    "SkillActionConfig",
    "WideSkillAction",
    "WideSkillActionConfig",
]
