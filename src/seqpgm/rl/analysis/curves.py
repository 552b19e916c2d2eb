"""Learning curves as the thesis draws them (§3.1, fig. 3.1): training episode returns, a rolling
mean per run, interpolated on a common step grid, mean ± std (or ± standard error) over runs."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.errors import DataError, InputError
from seqpgm.rl.analysis._runs import Run, load_runs, ordered_labels, unique_in_order

__all__ = ["BANDS", "learning_curves"]

BANDS = ("std", "sem")
"""What the band around a curve's mean spans: ± the standard deviation over runs, or ± the
standard error of the mean (as DAC's figures)."""


def learning_curves(
    run_dirs: Iterable[str | os.PathLike[str]],
    window: int = 20,
    band: str = "std",
    points: int = 200,
    label_by: Sequence[str] = (),
) -> pd.DataFrame:
    """Mean learning curve and its band per (environment, algorithm) over runs.

    Per run, the training episode returns (``kind = episode`` rows of progress.csv, at the
    step where each episode ended) are smoothed by a rolling mean over the last ``window``
    episodes (fewer for the first ``window − 1``, so a curve starts at the first episode);
    where several episodes end at one step (several envs) the value after the last of them
    is kept. Each run's curve is linearly interpolated onto one step grid per environment:
    ``points`` evenly spaced steps, rounded to integers, from the first to the last step at
    which any of the environment's runs finished an episode. A run counts at a grid step only
    within its own data (from its first to its last finished episode), never extrapolated:
    runs of different lengths are all kept, and ``n`` says how many runs each point is over.

    Parameters
    ----------
    run_dirs : iterable of path-like
        Run directories; grouped by the ``env`` and ``algo`` in their config.json.
    window : int
        Episodes in the rolling mean (the thesis: 20), ≥ 1.
    band : {"std", "sem"}
        What ``lower`` / ``upper`` span: mean ± ``std`` or mean ± ``sem``.
    points : int
        Grid steps per environment, ≥ 2.
    label_by : sequence of str
        Hyper-parameters that split an algorithm's runs into variants (see
        :func:`read_runs`).

    Returns
    -------
    pandas.DataFrame
        One row per (env, label, grid step) where at least one run has data: ``env``,
        ``algo``, ``label``, ``step``, ``mean`` (over runs), ``std`` (over runs, ddof 0, as
        ``numpy.std``), ``sem`` (the standard error, std with ddof 1 / √n; NaN when n = 1),
        ``n`` (runs at that step), ``lower`` and ``upper`` (mean ∓ the ``band`` column).
        Rows are ordered by environment (as first given), algorithm (tables' order) and step.

    Raises
    ------
    InputError
        For a bad ``window``, ``band`` or ``points``, or bad run directories (see
        :func:`read_runs`).
    DataError
        When a run has not finished any training episode yet.
    """
    _check_positive_int("window", window, 1)
    _check_positive_int("points", points, 2)
    if band not in BANDS:
        raise InputError(f"band must be one of {', '.join(BANDS)}, got {band!r}")
    runs = load_runs(run_dirs, label_by)
    # by (path, env): the two tasks of a transfer run are two runs of one directory
    smoothed = {(run.path, run.env): _smoothed_curve(run, window) for run in runs}
    algo_of = {run.label: run.algo for run in runs}
    frames = []
    for env in unique_in_order(run.env for run in runs):
        of_env = [run for run in runs if run.env == env]
        grid = _grid([smoothed[run.path, run.env] for run in of_env], points)
        for label in ordered_labels((run.label for run in of_env), algo_of):
            group = [smoothed[run.path, run.env] for run in of_env if run.label == label]
            frames.append(_group_curve(env, algo_of[label], label, grid, group))
    curves = pd.concat(frames, ignore_index=True)
    curves["lower"] = curves["mean"] - curves[band]
    curves["upper"] = curves["mean"] + curves[band]
    return curves


def _check_positive_int(name: str, value: int, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise InputError(f"{name} must be an integer ≥ {low}, got {value!r}")


def _smoothed_curve(run: Run, window: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(steps, rolling mean return) of one run, one value per distinct step."""
    episodes = run.episodes
    if episodes.empty:
        raise DataError(
            f"{run.path / 'progress.csv'} holds no finished training episode yet (run reached "
            f"step {run.steps_reached}); a learning curve needs at least one"
        )
    rolling = episodes["episode_return"].rolling(window, min_periods=1).mean()
    at_step = rolling.groupby(episodes["step"].to_numpy()).last()
    return at_step.index.to_numpy(dtype=np.float64), at_step.to_numpy(dtype=np.float64)


def _grid(
    curves: list[tuple[NDArray[np.float64], NDArray[np.float64]]], points: int
) -> NDArray[np.float64]:
    first = min(steps[0] for steps, _ in curves)
    last = max(steps[-1] for steps, _ in curves)
    return np.unique(np.round(np.linspace(first, last, points)))


def _group_curve(
    env: str,
    algo: str,
    label: str,
    grid: NDArray[np.float64],
    curves: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
) -> pd.DataFrame:
    values = np.full((len(curves), grid.size), np.nan)
    for row, (steps, returns) in enumerate(curves):
        inside = (grid >= steps[0]) & (grid <= steps[-1])
        values[row, inside] = np.interp(grid[inside], steps, returns)
    count = np.sum(np.isfinite(values), axis=0)
    keep = count > 0
    values, count = values[:, keep], count[keep]
    mean = np.nanmean(values, axis=0)
    spread = np.sqrt(np.nanmean((values - mean) ** 2, axis=0))  # ddof 0
    sample_std = np.sqrt(
        np.nansum((values - mean) ** 2, axis=0) / np.maximum(count - 1, 1)
    )  # ddof 1
    sem = np.where(count > 1, sample_std / np.sqrt(count), np.nan)
    return pd.DataFrame(
        {
            "env": env,
            "algo": algo,
            "label": label,
            "step": grid[keep].astype(np.int64),
            "mean": mean,
            "std": spread,
            "sem": sem,
            "n": count,
        }
    )
