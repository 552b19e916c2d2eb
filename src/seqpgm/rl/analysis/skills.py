"""Skill durations and option usage from a run's ``skills.csv`` (thesis §3.1.2, fig. 3.2).

A hierarchical run (SA and the option baselines) logs the skill of every training step as
``env,episode,t,skill`` (the baselines add ``termination``: 1 where the previous option ended
and one was chosen anew). These tools read that log once, check it, and cut it into
*episodes* (consecutive steps of one env with t = 0, 1, 2, …) and *runs* (maximal stretches
of one episode with the same skill). A run never crosses an episode or an env: the log
interleaves the envs of a vector run step by step, and each env's rows are taken apart
before anything is counted.

A run resumed without its environments' exact state starts a fresh episode under the same
episode number (the abandoned one is not counted as finished); its t starts again at 0, and
that is where a new episode begins here, whatever its number.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.errors import DataError, InputError

__all__ = ["SkillLog", "option_usage", "read_skill_log", "skill_durations"]

_COLUMNS = ("env", "episode", "t", "skill")


@dataclass(frozen=True)
class SkillLog:
    """A checked ``skills.csv`` cut into episodes.

    Arrays hold one entry per logged step, in file order (the order of training).

    Attributes
    ----------
    path : Path
        The ``skills.csv`` read.
    algo : str
        The run's algorithm (config.json).
    num_options : int
        Skills (SA) or options (baselines) 0 … num_options − 1.
    env, episode, t, skill : ndarray of int64, shape (steps,)
        The logged columns.
    termination : ndarray of int64, shape (steps,), or None
        The baselines' column (1 where an option was chosen anew); None for SA.
    segment : ndarray of int64, shape (steps,)
        The episode each step belongs to, numbered 0, 1, … in the order the episodes end.
    """

    path: Path
    algo: str
    num_options: int
    env: NDArray[np.int64]
    episode: NDArray[np.int64]
    t: NDArray[np.int64]
    skill: NDArray[np.int64]
    termination: NDArray[np.int64] | None
    segment: NDArray[np.int64]

    def by_env(self) -> NDArray[np.int64]:
        """Row indices grouped by env, file order kept within each env: each episode's steps
        are then consecutive."""
        return np.argsort(self.env, kind="stable")

    def runs(self) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """Every run (maximal stretch of one skill within one episode): its episode
        (``segment``), skill and length in steps, each of shape (runs,)."""
        order = self.by_env()
        segment, skill = self.segment[order], self.skill[order]
        starts = np.flatnonzero(
            np.r_[True, (segment[1:] != segment[:-1]) | (skill[1:] != skill[:-1])]
        )
        return segment[starts], skill[starts], np.diff(np.r_[starts, order.size])


def hierarchical_config(run_dir: str | os.PathLike[str]) -> tuple[dict[str, Any], int]:
    """A run's checked config.json and its number of skills / options.

    Raises
    ------
    InputError
        When ``run_dir`` is not a run directory, or its algorithm chooses no skills (PPO).
    DataError
        When config.json names an algorithm this seqpgm does not know.
    """
    from seqpgm.rl._registry import ALGORITHM_PATHS, resolve_algorithm
    from seqpgm.rl.algos import HierarchicalAlgorithm
    from seqpgm.rl.algos._option_baseline import OptionBaselineConfig
    from seqpgm.rl.algos.sa import SkillActionConfig
    from seqpgm.rl.analysis._runs import read_config

    directory = Path(run_dir)
    config = read_config(directory)
    algo = config["algo"]
    if algo not in ALGORITHM_PATHS:
        raise DataError(
            f"{directory}/config.json names the algorithm {algo!r}; this seqpgm knows "
            f"{', '.join(ALGORITHM_PATHS)}"
        )
    agent_class = resolve_algorithm(algo)
    if not issubclass(agent_class, HierarchicalAlgorithm):
        hierarchical = [name for name in ALGORITHM_PATHS if _is_hierarchical(name)]
        raise InputError(
            f"{directory} is a {algo} run: {algo} chooses no skills, so it has no skills to "
            f"analyse (the skill tools read runs of {', '.join(hierarchical)})"
        )
    hparams = agent_class.config_class.from_dict(config["hparams"], where=f"{directory} config")
    if isinstance(hparams, SkillActionConfig):
        return config, hparams.num_skills
    if isinstance(hparams, OptionBaselineConfig):
        return config, hparams.num_options
    raise DataError(f"{algo}'s config has neither num_skills nor num_options")  # pragma: no cover


def _is_hierarchical(name: str) -> bool:
    from seqpgm.rl._registry import resolve_algorithm
    from seqpgm.rl.algos import HierarchicalAlgorithm

    return issubclass(resolve_algorithm(name), HierarchicalAlgorithm)


def read_skill_log(run_dir: str | os.PathLike[str]) -> SkillLog:
    """Read and check a hierarchical run's ``skills.csv``.

    Parameters
    ----------
    run_dir : path-like
        A run directory of SA or an option baseline.

    Returns
    -------
    SkillLog

    Raises
    ------
    InputError
        When ``run_dir`` is not a run of a hierarchical algorithm (e.g. PPO).
    DataError
        When ``skills.csv`` is missing, empty, lacks a column, holds a value that is not an
        integer in range (the message names the line, the header being line 1), a step whose
        t does not follow the one before in its env, or no step at all.
    """
    config, num_options = hierarchical_config(run_dir)
    path = Path(run_dir) / "skills.csv"
    if not path.is_file():
        raise DataError(f"{path} is missing: the run logged no skills (was it trained here?)")
    try:
        table = pd.read_csv(path)
    except pd.errors.EmptyDataError:
        raise DataError(f"{path} is empty: it lacks even the header row") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError) as exc:
        reason = (str(exc).strip().splitlines() or [""])[0]
        raise DataError(f"{path} cannot be read as CSV: {reason}") from None
    missing = [name for name in _COLUMNS if name not in table.columns]
    if missing:
        raise DataError(
            f"{path} lacks the column(s) {', '.join(missing)} (expected a header "
            f"{','.join(_COLUMNS)}[,termination])"
        )
    if table.empty:
        raise DataError(f"{path} holds the header only: the run has not logged a step yet")
    names = [*_COLUMNS, *(["termination"] if "termination" in table.columns else [])]
    columns = {name: _integer_column(table[name], path, name) for name in names}
    limits = {
        "skill": (num_options, f"the run has {num_options} skills"),
        "termination": (2, "0 or 1"),
    }
    for name, (limit, valid) in limits.items():
        if name in columns and (columns[name] >= limit).any():
            line = int(np.flatnonzero(columns[name] >= limit)[0]) + 2
            raise DataError(
                f"{path} line {line}: {name} must be below {limit} ({valid}), got "
                f"{columns[name][line - 2]}"
            )
    segment = _segments(columns["env"], columns["episode"], columns["t"], path)
    return SkillLog(
        path=path,
        algo=config["algo"],
        num_options=num_options,
        env=columns["env"],
        episode=columns["episode"],
        t=columns["t"],
        skill=columns["skill"],
        termination=columns.get("termination"),
        segment=segment,
    )


def _integer_column(values: pd.Series, path: Path, name: str) -> NDArray[np.int64]:
    """A column as int64, refusing anything but non-negative integers (naming the line)."""
    numbers = pd.to_numeric(values, errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(numbers) | (numbers < 0) | (numbers % 1 != 0)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"{path} line {first + 2}: {name} must be a non-negative integer, got "
            f"{values.iloc[first]!r} (a damaged or truncated log?)"
        )
    return numbers.astype(np.int64)


def _segments(
    env: NDArray[np.int64], episode: NDArray[np.int64], t: NDArray[np.int64], path: Path
) -> NDArray[np.int64]:
    """Episode ids (0, 1, … in the order the episodes end) of every step."""
    order = np.argsort(env, kind="stable")
    e, ep, tt = env[order], episode[order], t[order]
    new_env = np.r_[True, e[1:] != e[:-1]]
    new_episode = new_env | np.r_[True, ep[1:] != ep[:-1]]
    restart = tt == 0  # t = 0: an episode begins (also a fresh one after a resume)
    follows = np.r_[False, tt[1:] == tt[:-1] + 1] & ~new_episode
    broken = ~(restart | follows)
    going_back = ~new_env & np.r_[False, ep[1:] < ep[:-1]]
    if broken.any() or going_back.any():
        at = int(np.flatnonzero(broken | going_back)[0])
        first, previous = int(order[at]), int(order[at - 1])
        before = (
            "as the env's first row"
            if new_env[at]
            else f"after episode {episode[previous]} t = {t[previous]}"
        )
        raise DataError(
            f"{path} line {first + 2}: env {env[first]} episode {episode[first]} t = "
            f"{t[first]} {before}; each env's steps must run t = 0, 1, 2, … within an episode "
            "(rows lost, or two runs' logs in one file?)"
        )
    starts = restart | new_episode
    local = np.cumsum(starts) - 1  # episode ids by env, then by start
    # number the episodes by where they end in the file: the order of training
    last_row = np.zeros(local[-1] + 1, dtype=np.int64)
    np.maximum.at(last_row, local, order)
    rank = np.empty_like(last_row)
    rank[np.argsort(last_row, kind="stable")] = np.arange(last_row.size)
    segment = np.empty_like(local)
    segment[order] = rank[local]
    return segment


def skill_durations(run_dir: str | os.PathLike[str]) -> pd.DataFrame:
    """The average duration of each skill per training episode (thesis fig. 3.2).

    A skill's duration is the length of a run: consecutive steps of one episode of one env
    with that skill. Per episode and skill, the mean of its runs' lengths.

    Parameters
    ----------
    run_dir : path-like
        A run of SA or an option baseline.

    Returns
    -------
    pandas.DataFrame
        One row per (training episode, skill), every skill in every episode, with columns
        ``training_episode`` (0, 1, … in the order the episodes ended), ``env`` and
        ``episode`` (as logged), ``step`` (environment steps of all envs logged up to the
        episode's last step), ``episode_length`` (its logged steps; the last episode of each
        env may be unfinished), ``skill``, ``mean_duration`` (steps; 0 where the skill was
        not used in the episode), ``runs`` (how many runs of it) and ``steps_active``.

    Raises
    ------
    InputError, DataError
        As :func:`read_skill_log`.
    """
    log = read_skill_log(run_dir)
    return _durations(log)


def _durations(log: SkillLog) -> pd.DataFrame:
    run_segment, run_skill, run_length = log.runs()
    m, episodes = log.num_options, int(log.segment.max()) + 1
    cell = run_segment * m + run_skill
    runs = np.bincount(cell, minlength=episodes * m)
    active = np.bincount(cell, weights=run_length, minlength=episodes * m).astype(np.int64)
    mean = np.divide(active, runs, out=np.zeros(episodes * m), where=runs > 0)
    rows = np.arange(log.segment.size)
    last_row = np.zeros(episodes, dtype=np.int64)
    np.maximum.at(last_row, log.segment, rows)
    first_row = np.full(episodes, log.segment.size, dtype=np.int64)
    np.minimum.at(first_row, log.segment, rows)
    per_episode = np.arange(episodes).repeat(m)
    return pd.DataFrame(
        {
            "training_episode": per_episode,
            "env": log.env[first_row][per_episode],
            "episode": log.episode[first_row][per_episode],
            # every logged row is one environment step, so a row's position is a step count
            "step": (last_row + 1)[per_episode],
            "episode_length": np.bincount(log.segment, minlength=episodes)[per_episode],
            "skill": np.tile(np.arange(m), episodes),
            "mean_duration": mean,
            "runs": runs,
            "steps_active": active,
        }
    )


def option_usage(run_dir: str | os.PathLike[str], last_episodes: int | None = None) -> pd.DataFrame:
    """How often each skill / option is active and how often it terminates, from the log.

    For runs without a skill context matrix (the option baselines) this is what there is to
    look at instead of the heatmap of W_S; it works for SA too (which has no terminations).

    Parameters
    ----------
    run_dir : path-like
        A run of SA or an option baseline.
    last_episodes : int, optional
        Count only the last this many training episodes (by where they end); None: all.

    Returns
    -------
    pandas.DataFrame
        One row per option: ``option``, ``steps`` (steps it was active), ``share`` (of all
        counted steps), ``runs`` (maximal stretches of it within an episode),
        ``mean_duration`` (steps per run; 0 where never active), ``terminations`` (steps
        where it had been active and the log's ``termination`` is 1 — the option ended,
        whichever option was chosen next; NaN for SA, which logs none; an episode's first
        step ends nothing) and ``termination_rate`` (terminations per step active).

    Raises
    ------
    InputError
        For a bad ``last_episodes``, and as :func:`read_skill_log`.
    DataError
        As :func:`read_skill_log`.
    """
    if last_episodes is not None and (
        isinstance(last_episodes, bool) or not isinstance(last_episodes, int) or last_episodes < 1
    ):
        raise InputError(f"last_episodes must be a positive integer or None, got {last_episodes!r}")
    log = read_skill_log(run_dir)
    durations = _durations(log)
    episodes = int(log.segment.max()) + 1
    first_counted = 0 if last_episodes is None else max(0, episodes - last_episodes)
    counted = durations[durations["training_episode"] >= first_counted]
    per_option = counted.groupby("skill")[["steps_active", "runs"]].sum()
    steps = per_option["steps_active"].to_numpy()
    runs = per_option["runs"].to_numpy()
    terminations = np.full(log.num_options, np.nan)
    if log.termination is not None:
        order = log.by_env()
        seg, skill, ended = log.segment[order], log.skill[order], log.termination[order]
        # row i ends the option of row i − 1 when both belong to the same episode
        ends = (seg[1:] == seg[:-1]) & (ended[1:] == 1) & (seg[:-1] >= first_counted)
        terminations = np.bincount(skill[:-1][ends], minlength=log.num_options).astype(float)
    return pd.DataFrame(
        {
            "option": np.arange(log.num_options),
            "steps": steps,
            "share": steps / steps.sum(),
            "runs": runs,
            "mean_duration": np.divide(steps, runs, out=np.zeros(log.num_options), where=runs > 0),
            "terminations": terminations,
            "termination_rate": np.divide(
                terminations, steps, out=np.full(log.num_options, np.nan), where=steps > 0
            ),
        }
    )
