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
"""

from __future__ import annotations

from seqpgm.rl.analysis._runs import ALGORITHM_ORDER, read_runs
from seqpgm.rl.analysis.curves import BANDS, learning_curves
from seqpgm.rl.analysis.plots import plot_learning_curves
from seqpgm.rl.analysis.returns import final_returns
from seqpgm.rl.analysis.tables import TABLE_FORMATS, results_table
from seqpgm.rl.analysis.upside_down import UPSIDE_DOWN_FLAG, upside_down_share

__all__ = [
    "ALGORITHM_ORDER",
    "BANDS",
    "TABLE_FORMATS",
    "UPSIDE_DOWN_FLAG",
    "final_returns",
    "learning_curves",
    "plot_learning_curves",
    "read_runs",
    "results_table",
    "upside_down_share",
]
