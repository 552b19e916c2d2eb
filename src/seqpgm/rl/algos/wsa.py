"""Wide Skill-Action (thesis §3.4.2): SA whose skill-action value depends on the previous skill.

The thesis proposes extending SA's values "to wide functions by adding a first-order
dependency on ô_{t−1}": the critic becomes Q_O[s_t, ô_t, ô_{t−1}], so the skill value upon
arrival V[s_t, ô_{t−1}] = Σ_o P(o | s_t, ô_{t−1}) Q_O[s_t, o, ô_{t−1}] (eq. 2.28 made wide) and
the action stream's δ^A_t = r_t + γ Q_O[s_{t+1}, ô_{t+1}, ô_t] − Q_O[s_t, ô_t, ô_{t−1}] can tell
apart states reached under different skills (§3.4.1). Everything else is SA's: the skill
policy, the decoder, Algorithm 1's two advantage streams and PPO. The update goes through
autograd (SA's hand-written gradient covers the one-skill critic).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from seqpgm.errors import ConfigError
from seqpgm.rl.algos.base import OnPolicyConfig
from seqpgm.rl.algos.sa import SkillAction, SkillActionConfig

__all__ = ["WideSkillAction", "WideSkillActionConfig"]


@dataclass
class WideSkillActionConfig(SkillActionConfig):
    """SA's settings with the wide critic switched on."""

    wide_value: bool = True  # redefined

    def validate(self) -> None:
        super().validate()
        if self.wide_value is not True:
            raise ConfigError(
                "wsa is SA with wide_value = true; for the one-skill critic use --algo sa"
            )


class WideSkillAction(SkillAction):
    """``WideSkillAction("HalfCheetah-v5", seed=0).learn(1_000_000)``: SA with the critic
    Q_O[s_t, ô_t, ô_{t−1}] (``SkillAction(..., wide_value=True)`` is the same agent)."""

    config_class: ClassVar[type[OnPolicyConfig]] = WideSkillActionConfig
    algo_name: ClassVar[str] = "wsa"
