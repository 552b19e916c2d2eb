"""Named presets: the settings of the codes behind the thesis' numbers, as run settings.

* ``author`` — SA as the author's code ran it (REFERENCE.md, "What the author's code did"):
  skill entropy bonus 0.01, the two-token query, a state-dependent action std, time-limit ends
  treated as terminal, and the author's worker counts (4 envs on HalfCheetah, InvertedPendulum
  and Humanoid, 1 elsewhere).
* ``upstream`` — the baselines as DAC's repository ran them: time-limit ends terminal, the
  critic regressed on the bootstrapped discounted return, and for PPOC, AHP and DAC's low MDP
  the ratio's log-probability log(p + 1e-5) of the action density.

A preset only fills what a run does not set itself: hyper-parameters given with ``--config``
(or a sweep's ``[hparams]``) and ``--num-envs`` win. A run records the preset's name in its
``config.json`` beside every resolved hyper-parameter, and tables label it ``ALGO+PRESET``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from seqpgm.errors import ConfigError

__all__ = ["PRESETS", "Preset", "preset_settings"]

_UPSTREAM_PPO = {"time_limit": "terminal", "value_target": "discounted_return"}
_UPSTREAM_OPTIONS = {**_UPSTREAM_PPO, "log_prob": "density_plus_1e-5"}


@dataclass(frozen=True)
class Preset:
    """A named set of hyper-parameters per algorithm, and optionally env counts per task."""

    name: str
    summary: str
    hparams: dict[str, dict[str, Any]]
    """algorithm → the settings the preset gives it."""
    num_envs: dict[str, int] = field(default_factory=dict)
    """task → parallel environments (1 for a task not listed)."""
    default_num_envs: int = 1


PRESETS: dict[str, Preset] = {
    preset.name: preset
    for preset in (
        Preset(
            "author",
            "SA as the author's code ran it: skill entropy 0.01, two-token query, "
            "state-dependent std, time-limit ends terminal, the author's worker counts",
            {
                "sa": {
                    "skill_entropy_coef": 0.01,
                    "query": "two_token",
                    "state_dependent_std": True,
                    "time_limit": "terminal",
                }
            },
            {"HalfCheetah-v5": 4, "InvertedPendulum-v5": 4, "Humanoid-v5": 4},
        ),
        Preset(
            "upstream",
            "the baselines as DAC's repository ran them: time-limit ends terminal, "
            "discounted-return critic targets, log(p + 1e-5) in PPOC/AHP/DAC's ratio",
            {
                "ppo": dict(_UPSTREAM_PPO),
                "oc": {"time_limit": "terminal"},  # OC's targets are discounted returns already
                "ppoc": dict(_UPSTREAM_OPTIONS),
                "ahp": dict(_UPSTREAM_OPTIONS),
                "dac": dict(_UPSTREAM_OPTIONS),
            },
        ),
    )
}


def preset_settings(name: str, algo: str, env: str) -> tuple[dict[str, Any], int]:
    """The hyper-parameters and env count that preset ``name`` gives ``algo`` on ``env``.

    Raises
    ------
    ConfigError
        For an unknown preset, or one that does not cover the algorithm.
    """
    if name not in PRESETS:
        raise ConfigError(f"preset must be one of {', '.join(PRESETS)}, got {name!r}")
    preset = PRESETS[name]
    if algo not in preset.hparams:
        raise ConfigError(
            f"preset {name!r} is for {', '.join(preset.hparams)}, not {algo!r} ({preset.summary})"
        )
    return dict(preset.hparams[algo]), preset.num_envs.get(env, preset.default_num_envs)
