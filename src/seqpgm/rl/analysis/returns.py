"""The final return of each run at a step (thesis §3.1: the mean of the last 20 training
episodes), with the HalfCheetah upside-down check beside it."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from seqpgm.errors import InputError
from seqpgm.rl.analysis._runs import Run, load_runs
from seqpgm.rl.analysis.upside_down import is_half_cheetah, upside_down_share

__all__ = ["agent_step_notes", "final_returns"]


def final_returns(
    run_dirs: Iterable[str | os.PathLike[str]],
    at: int,
    window: int = 20,
    upside_down: bool = True,
    upside_down_episodes: int = 20,
    label_by: Sequence[str] = (),
    upside_down_mode: str = "sampled",
) -> pd.DataFrame:
    """The final return of every run at step ``at``, one row per run, none dropped.

    Parameters
    ----------
    run_dirs : iterable of path-like
        Run directories (see :func:`read_runs`).
    at : int
        The step of the table (the thesis: 1 000 000), ≥ 1. The first task of a transfer
        run is read at the switch (or at ``at``, if earlier): the value at the end of each task.
    window : int
        The final return is the mean return of the last ``window`` training episodes that
        finished at or before ``at`` (of all of them when fewer finished), ≥ 1.
    upside_down : bool
        Run :func:`upside_down_share` for every HalfCheetah run (at ``at``); other
        environments are skipped.
    upside_down_episodes : int
        Evaluation episodes of that check. One run's share varies from episode to episode
        (a policy may flip in one episode and not in the next): with 3 sampled episodes one
        SA agent gave 0.13, 0.20, 0.20 and one PPO agent 0.00-0.08 at other seeds, so the
        default is 20 (docs/reproduction.md).
    upside_down_mode : str
        How the agent acts in that check (:data:`seqpgm.rl.training.EVAL_MODES`): "sampled"
        (default) as in the training episodes the final return is the mean of.
    label_by : sequence of str
        Hyper-parameters that split an algorithm's runs into variants (see :func:`read_runs`).

    Returns
    -------
    pandas.DataFrame
        ``run``, ``env``, ``algo``, ``label``, ``seed``, ``at``, ``steps_planned``,
        ``steps_reached``, ``reached`` (``steps_reached ≥ at``: a run that has not is kept,
        flagged False, with the mean of what it has), ``final_return`` (NaN when no episode
        finished by ``at``), ``episodes`` (how many episodes that mean is over), and
        ``upside_down_share``, ``upside_down`` (share > ``UPSIDE_DOWN_FLAG``, 0.1),
        ``upside_down_se`` and ``upside_down_borderline`` (see :func:`upside_down_share`),
        ``upside_down_checkpoint``,
        ``upside_down_step`` (the agent file used and its step): NaN / NA / "" / -1 where
        the check did not run.

    Raises
    ------
    InputError
        For a bad ``at``, ``window`` or ``upside_down_episodes`` or bad run directories.
    DataError
        For malformed run files, or a HalfCheetah run without an agent file to check.
    """
    for name, value in (("at", at), ("window", window), ("episodes", upside_down_episodes)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise InputError(f"{name} must be a positive integer, got {value!r}")
    from seqpgm.rl.training import eval_mode

    eval_mode(upside_down_mode)
    runs = load_runs(run_dirs, label_by)
    rows = [
        _final_row(run, int(at), window, upside_down, upside_down_episodes, upside_down_mode)
        for run in runs
    ]
    table = pd.DataFrame(rows)
    table["upside_down"] = table["upside_down"].astype("boolean")
    table["upside_down_borderline"] = table["upside_down_borderline"].astype("boolean")
    return table


def _final_row(
    run: Run, at: int, window: int, upside_down: bool, episodes: int, mode: str
) -> dict[str, Any]:
    if run.part_end is not None:  # a transfer run's first task: its value at the switch
        at = min(at, run.part_end)
    finished = run.episodes[run.episodes["step"] <= at].tail(window)
    row: dict[str, Any] = {
        "run": str(run.path),
        "env": run.env,
        "algo": run.algo,
        "label": run.label,
        "seed": run.seed,
        "at": at,
        "steps_planned": run.steps_planned,
        "steps_reached": run.steps_reached,
        "reached": run.steps_reached >= at,
        "final_return": float(finished["episode_return"].mean()) if len(finished) else np.nan,
        "episodes": len(finished),
        "upside_down_share": np.nan,
        "upside_down_se": np.nan,
        "upside_down_borderline": pd.NA,
        "upside_down": pd.NA,
        "upside_down_checkpoint": "",
        "upside_down_step": -1,
    }
    if upside_down and is_half_cheetah(run.env):
        check = upside_down_share(run.path, at=at, episodes=episodes, deterministic=mode)
        row.update(
            upside_down_share=check["share"],
            upside_down_se=check["share_se"],
            upside_down_borderline=check["borderline"],
            upside_down=check["upside_down"],
            upside_down_checkpoint=check["checkpoint"],
            upside_down_step=check["checkpoint_step"],
        )
    return row


def agent_step_notes(final: pd.DataFrame, runs: Sequence[Run]) -> list[str]:
    """One line per run whose upside-down check could not use its agent at the table's step:
    the agent file it used is more than one update (rollout × envs steps) away from ``at``
    (no snapshot kept there, e.g. a run without ``checkpoints/``)."""
    update_steps = {
        str(run.path): int(run.hparams.get("rollout_length", 2048)) * run.num_envs for run in runs
    }
    notes = []
    for row in final.itertuples():
        step = int(row.upside_down_step)
        if step >= 0 and abs(step - int(row.at)) >= update_steps.get(row.run, 2048):
            notes.append(
                f"note: the upside-down check of {row.run} used its agent at step {step}, not "
                f"at {row.at}: the run kept no snapshot there"
            )
    return notes
