"""Skill-Action hierarchical RL and its baselines (thesis ch. 2-3).

Public API
----------
SkillAction, PPO
    Agents in the manner of Stable-Baselines3: ``SkillAction("HalfCheetah-v5", seed=0)``,
    ``.learn(total_timesteps, reset_num_timesteps=True)``, ``.predict(obs, state)`` (from its
    own seeded generator), ``.save(path)``, ``.load(path)``, ``.freeze(names)`` /
    ``.unfreeze()``.
WideSkillAction
    SA with the wide skill-action value Q_O[s_t, ô_t, ô_{t−1}] of §3.4.2 (``--algo wsa``).
OptionCritic, PPOC, AHP, DAC
    The option baselines of §3.1 on the same core (4 options, DAC's networks and settings),
    with the same methods; ``predict``'s state is the option.
SkillActionConfig, WideSkillActionConfig, OnPolicyConfig, OptionCriticConfig, PPOCConfig, DACConfig
    Their hyper-parameters (the thesis / DAC settings by default; AHP takes OnPolicyConfig's
    fields and ``num_options``).
make_env
    Vector environments for gymnasium ids with Box actions and ``dmc:domain/task``.
train, evaluate
    One run with its directory (logs, checkpoints, resume, Ctrl-C), and the evaluation of a
    run.
evaluate_policy
    Stable-Baselines3's ``evaluate_policy(model, env, n_eval_episodes, deterministic)`` for an
    agent object and an environment: (mean, std) of the returns, or every episode's.
read_runs, learning_curves, plot_learning_curves, final_returns, results_table, upside_down_share
    Analysis of run directories (:mod:`seqpgm.rl.analysis`): the runs' settings, the thesis'
    learning curves and figure, final returns at a step and tables 3.1-3.2, and the share of
    evaluation steps a HalfCheetah agent spends upside down. They return pandas DataFrames.

torch, gymnasium and pandas are imported when one of these is first used. Importing this package
registers the gymnasium ids ``seqpgm/Turkey-v0`` and ``seqpgm/TurkeyContinuous-v0`` (the turkey
task of §3.4.1; at once if gymnasium is loaded, else when it is first imported), so
``gym.make("seqpgm/Turkey-v0")`` and ``gym.register_envs(seqpgm.rl)`` work as with other
gymnasium plug-ins.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from seqpgm._util.lazy import lazy_attributes
from seqpgm.rl._gym_ids import register_on_import

if TYPE_CHECKING:
    from seqpgm.rl.algos import (
        AHP,
        DAC,
        PPO,
        PPOC,
        DACConfig,
        OnPolicyConfig,
        OptionCritic,
        OptionCriticConfig,
        PPOCConfig,
        SkillAction,
        SkillActionConfig,
        WideSkillAction,
        WideSkillActionConfig,
    )
    from seqpgm.rl.analysis import (
        final_returns,
        learning_curves,
        plot_learning_curves,
        read_runs,
        results_table,
        upside_down_share,
    )
    from seqpgm.rl.envs import make_env
    from seqpgm.rl.evaluation import evaluate_policy
    from seqpgm.rl.training import evaluate, train

__all__ = [
    "AHP",
    "DAC",
    "PPO",
    "PPOC",
    "DACConfig",
    "OnPolicyConfig",
    "OptionCritic",
    "OptionCriticConfig",
    "PPOCConfig",
    "SkillAction",
    "SkillActionConfig",
    "WideSkillAction",
    "WideSkillActionConfig",
    "evaluate",
    "evaluate_policy",
    "final_returns",
    "learning_curves",
    "make_env",
    "plot_learning_curves",
    "read_runs",
    "results_table",
    "train",
    "upside_down_share",
]

register_on_import()

__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "PPO": "seqpgm.rl.algos",
        "OnPolicyConfig": "seqpgm.rl.algos",
        "OptionCritic": "seqpgm.rl.algos",
        "OptionCriticConfig": "seqpgm.rl.algos",
        "PPOC": "seqpgm.rl.algos",
        "PPOCConfig": "seqpgm.rl.algos",
        "AHP": "seqpgm.rl.algos",
        "DAC": "seqpgm.rl.algos",
        "DACConfig": "seqpgm.rl.algos",
        "SkillAction": "seqpgm.rl.algos",
        "SkillActionConfig": "seqpgm.rl.algos",
        "WideSkillAction": "seqpgm.rl.algos",
        "WideSkillActionConfig": "seqpgm.rl.algos",
        "make_env": "seqpgm.rl.envs",
        "evaluate": "seqpgm.rl.training",
        "evaluate_policy": "seqpgm.rl.evaluation",
        "train": "seqpgm.rl.training",
        "read_runs": "seqpgm.rl.analysis",
        "learning_curves": "seqpgm.rl.analysis",
        "plot_learning_curves": "seqpgm.rl.analysis",
        "final_returns": "seqpgm.rl.analysis",
        "results_table": "seqpgm.rl.analysis",
        "upside_down_share": "seqpgm.rl.analysis",
    },
)
