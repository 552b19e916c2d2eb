"""A run's agent evaluated in each mode of :data:`seqpgm.rl.training.EVAL_MODES`, with how long
it keeps a skill in each: does a hierarchical policy commit to its skills, or does its decoder
rely on skills drawn anew from step to step?"""

from __future__ import annotations

import os
from collections.abc import Iterable

import numpy as np
import pandas as pd

__all__ = ["evaluation_modes", "modes_table"]


def evaluation_modes(
    run_dirs: Iterable[str | os.PathLike[str]], episodes: int = 10, seed_offset: int = 10_000
) -> pd.DataFrame:
    """Evaluate every run's agent (final.pt, else checkpoint.pt) in every mode.

    Returns
    -------
    pandas.DataFrame
        One row per (run, mode): ``run``, ``env``, ``label``, ``seed``, ``mode``, ``mean``,
        ``std`` (of the episode returns), ``skill_run_mean`` and ``skill_run_median`` (the
        steps a skill is kept, NaN for a flat agent) and ``skills_used`` (skills that take at
        least 5 % of the steps; 0 for a flat agent).
    """
    from seqpgm.rl.analysis._runs import load_runs
    from seqpgm.rl.training import EVAL_MODES, evaluate

    rows = []
    for run in load_runs(run_dirs):
        for mode in EVAL_MODES:
            result = evaluate(run.path, episodes, seed_offset=seed_offset, mode=mode)
            durations = result["skill_durations"]
            use = result["skill_use"]
            rows.append(
                {
                    "run": str(run.path),
                    "env": run.env,
                    "label": run.label,
                    "seed": run.seed,
                    "mode": mode,
                    "mean": result["mean"],
                    "std": result["std"],
                    "skill_run_mean": float(np.mean(durations)) if durations else np.nan,
                    "skill_run_median": float(np.median(durations)) if durations else np.nan,
                    "skills_used": int(sum(share >= 0.05 for share in use)) if use else 0,
                }
            )
    return pd.DataFrame(rows)


def modes_table(frame: pd.DataFrame) -> str:
    """:func:`evaluation_modes` as markdown: one row per run, for each mode the mean return
    and the mean / median steps a skill is kept."""
    modes = list(dict.fromkeys(frame["mode"]))
    header = "| run | " + " | ".join(modes) + " |"
    lines = [header, "|---" * (len(modes) + 1) + "|"]
    for run, rows in frame.groupby("run", sort=False):
        cells = []
        for mode in modes:
            row = rows[rows["mode"] == mode].iloc[0]
            cell = f"{row['mean']:.1f} ± {row['std']:.1f}"
            if np.isfinite(row["skill_run_mean"]):
                cell += (
                    f"; skill kept {row['skill_run_mean']:.1f} / {row['skill_run_median']:.0f} "
                    f"steps, {row['skills_used']} used"
                )
            cells.append(cell)
        lines.append(
            f"| {rows['label'].iloc[0]} s{rows['seed'].iloc[0]} ({run}) | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines) + "\n"
