"""The algorithm registry: names → ``"module:Class"``, readable without importing torch.

:data:`seqpgm.rl.algos.ALGORITHMS` resolves it to the classes; the command line takes its
``--algo`` choices from it, so that ``seqpgm rl --help`` needs neither torch nor gymnasium.
"""

from __future__ import annotations

import importlib

__all__ = ["ALGORITHM_PATHS", "resolve_algorithm"]

ALGORITHM_PATHS: dict[str, str] = {
    "ppo": "seqpgm.rl.algos.ppo:PPO",
    "sa": "seqpgm.rl.algos.sa:SkillAction",
    "wsa": "seqpgm.rl.algos.wsa:WideSkillAction",
    "oc": "seqpgm.rl.algos.oc:OptionCritic",
    "ppoc": "seqpgm.rl.algos.ppoc:PPOC",
    "ahp": "seqpgm.rl.algos.ahp:AHP",
    "dac": "seqpgm.rl.algos.dac:DAC",
    "sac": "seqpgm.rl.algos.sac:SAC",
    "sa-sac": "seqpgm.rl.algos.sa_sac:SkillActionSAC",
}
"""Every algorithm of :mod:`seqpgm.rl` by its ``--algo`` name."""


def resolve_algorithm(name: str) -> type:
    """The class registered under ``name`` (imports its module)."""
    module, _, attribute = ALGORITHM_PATHS[name].partition(":")
    return getattr(importlib.import_module(module), attribute)
