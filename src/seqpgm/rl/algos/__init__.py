"""On-policy algorithms on one shared core (:mod:`seqpgm.rl.algos.base`) and the soft
actor-critics on the off-policy one (:mod:`seqpgm.rl.algos.off_policy`)."""

from seqpgm.rl._registry import ALGORITHM_PATHS, resolve_algorithm
from seqpgm.rl.algos.ahp import AHP
from seqpgm.rl.algos.base import OnPolicyAlgorithm, OnPolicyConfig
from seqpgm.rl.algos.dac import DAC, DACConfig
from seqpgm.rl.algos.oc import OptionCritic, OptionCriticConfig
from seqpgm.rl.algos.off_policy import OffPolicyAlgorithm, OffPolicyConfig
from seqpgm.rl.algos.options import HierarchicalAlgorithm, OptionState
from seqpgm.rl.algos.ppo import PPO
from seqpgm.rl.algos.ppoc import PPOC, PPOCConfig
from seqpgm.rl.algos.sa import SkillAction, SkillActionConfig
from seqpgm.rl.algos.sa_sac import SkillActionSAC, SkillActionSACConfig
from seqpgm.rl.algos.sac import SAC
from seqpgm.rl.algos.wsa import WideSkillAction, WideSkillActionConfig

ALGORITHMS: dict[str, type[OnPolicyAlgorithm] | type[OffPolicyAlgorithm]] = {
    name: resolve_algorithm(name) for name in ALGORITHM_PATHS
}
"""Algorithm classes by their ``--algo`` name (from :mod:`seqpgm.rl._registry`)."""

__all__ = [
    "AHP",
    "ALGORITHMS",
    "DAC",
    "PPO",
    "PPOC",
    "SAC",
    "DACConfig",
    "HierarchicalAlgorithm",
    "OffPolicyAlgorithm",
    "OffPolicyConfig",
    "OnPolicyAlgorithm",
    "OnPolicyConfig",
    "OptionCritic",
    "OptionCriticConfig",
    "OptionState",
    "PPOCConfig",
    "SkillAction",
    "SkillActionConfig",
    "SkillActionSAC",
    "SkillActionSACConfig",
    "WideSkillAction",
    "WideSkillActionConfig",
]
