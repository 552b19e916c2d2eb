"""Learning curves, results tables and the HalfCheetah upside-down check over run directories
(thesis §3.1, fig. 3.1, tables 3.1-3.2).

Every function reads runs by their ``config.json`` (environment, algorithm, seed, steps) and
``progress.csv``, never by directory names, and returns a pandas DataFrame (or, for the
table and the figure, text and a PNG).

Public API
----------
read_runs
    One row per run: env, algo, seed, steps planned and reached.
learning_curves, plot_learning_curves
    Rolling-mean training returns on a common step grid, mean ± std / sem per (env, algo);
    the figure, one panel per environment.
final_returns, results_table
    The final return of each run at a step (mean of its last 20 episodes), flagged where a
    run has not reached the step; the tables in markdown, CSV or LaTeX.
upside_down_share
    The share of evaluation steps a HalfCheetah agent spends on its back.
skill_durations, plot_skill_durations
    Thesis fig. 3.2: each skill's mean duration per training episode, from ``skills.csv``.
skill_sequences, plot_skill_sequences
    Fig. 3.3: the skills the trained agent chooses on fresh episodes.
skill_context_matrix, plot_skill_context_matrix
    Fig. 3.4: the skill context matrix W_S of an SA agent.
perturb_skill_context, plot_perturbation, perturbations
    Figs. 3.5-3.6: one dimension of a skill context vector perturbed and decoded into mean
    primary actions by the agent's action policy.
option_usage, plot_option_usage
    How often each skill / option is active and terminates (the option baselines have no
    W_S to show).
"""

from __future__ import annotations

from seqpgm.rl.analysis._runs import ALGORITHM_ORDER, read_runs
from seqpgm.rl.analysis.curves import BANDS, learning_curves
from seqpgm.rl.analysis.plots import plot_learning_curves
from seqpgm.rl.analysis.returns import final_returns
from seqpgm.rl.analysis.skill_model import (
    perturb_skill_context,
    perturbations,
    skill_context_matrix,
    skill_sequences,
)
from seqpgm.rl.analysis.skill_plots import (
    plot_option_usage,
    plot_perturbation,
    plot_skill_context_matrix,
    plot_skill_durations,
    plot_skill_sequences,
)
from seqpgm.rl.analysis.skills import option_usage, skill_durations
from seqpgm.rl.analysis.tables import TABLE_FORMATS, results_table
from seqpgm.rl.analysis.upside_down import UPSIDE_DOWN_FLAG, upside_down_share

__all__ = [
    "ALGORITHM_ORDER",
    "BANDS",
    "TABLE_FORMATS",
    "UPSIDE_DOWN_FLAG",
    "final_returns",
    "learning_curves",
    "option_usage",
    "perturb_skill_context",
    "perturbations",
    "plot_learning_curves",
    "plot_option_usage",
    "plot_perturbation",
    "plot_skill_context_matrix",
    "plot_skill_durations",
    "plot_skill_sequences",
    "read_runs",
    "results_table",
    "skill_context_matrix",
    "skill_durations",
    "skill_sequences",
    "upside_down_share",
]
