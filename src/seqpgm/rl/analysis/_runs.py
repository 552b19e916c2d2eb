"""Reading run directories: each run's settings from its ``config.json`` and its episodes and
updates from ``progress.csv``, checked once here (never inferred from directory names).

A transfer run (``dmc-transfer:NAME``, thesis §3.2) is read as two parts, one per task, each
a :class:`Run` whose ``env`` names the pair and the task (``dmc-transfer:cheetah [2:
cheetah/backward]``) and whose progress holds that task's rows: curves and tables then show
each task on its own, and a table takes the first task's value at the switch.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from seqpgm.errors import DataError, InputError

__all__ = ["ALGORITHM_ORDER", "Run", "load_runs", "read_config", "read_runs"]

ALGORITHM_ORDER = ("ppo", "sa", "oc", "ppoc", "ahp", "dac")
"""Row order of the thesis' tables 3.1-3.2; other algorithms follow, by name."""

_KINDS = ("episode", "update")


@dataclass(frozen=True)
class Run:
    """One run directory as the analysis tools see it.

    ``progress`` holds the rows of ``progress.csv``: ``step`` (int64), ``kind`` (``"episode"``
    or ``"update"``) and ``episode_return`` (float, NaN on update rows), in file order.
    """

    path: Path
    env: str
    algo: str
    label: str
    seed: int
    num_envs: int
    steps_planned: int
    hparams: dict[str, Any]
    progress: pd.DataFrame
    part_end: int | None = None
    """The step at which this part of a transfer run ends (its first task: the switch);
    None for a run on one task and for a transfer run's second part."""

    @property
    def steps_reached(self) -> int:
        """The last step in progress.csv (0 before the first rollout ended)."""
        return int(self.progress["step"].iloc[-1]) if len(self.progress) else 0

    @property
    def episodes(self) -> pd.DataFrame:
        """The finished training episodes: ``step`` (when it ended) and ``episode_return``."""
        rows = self.progress[self.progress["kind"] == "episode"]
        return rows[["step", "episode_return"]].reset_index(drop=True)


def read_runs(
    run_dirs: Iterable[str | os.PathLike[str]], label_by: Sequence[str] = ()
) -> pd.DataFrame:
    """One row per run directory, read from its ``config.json`` and ``progress.csv``.

    Parameters
    ----------
    run_dirs : iterable of path-like
        Run directories written by ``seqpgm rl train`` (each at most once).
    label_by : sequence of str
        Hyper-parameter names that split an algorithm's runs into variants: the ``label`` of a
        run is its algorithm followed by ``[name=value, …]`` (e.g. ``sa [skill_entropy_coef=
        0.01]``); a run that does not set one gets the algorithm's default where the
        algorithm is registered, and an algorithm without the parameter keeps its plain name.
        Empty (default): the label is the algorithm.

    Returns
    -------
    pandas.DataFrame
        Columns ``run`` (the path as given), ``env``, ``algo``, ``label``, ``seed``,
        ``num_envs``, ``steps_planned`` (config.json's ``steps``), ``steps_reached`` (the last
        step in progress.csv, 0 when it holds no row yet), ``episodes`` (finished training
        episodes) and ``hparams`` (the hyper-parameters the run set, as sorted JSON).

    Raises
    ------
    InputError
        When ``run_dirs`` is empty, names a directory twice, or a path is not a directory or
        holds no ``config.json``.
    DataError
        When a ``config.json`` or ``progress.csv`` is missing, unreadable or malformed (the
        message names the file, and the field or line).
    """
    runs = load_runs(run_dirs, label_by)
    return pd.DataFrame(
        {
            "run": [str(run.path) for run in runs],
            "env": [run.env for run in runs],
            "algo": [run.algo for run in runs],
            "label": [run.label for run in runs],
            "seed": [run.seed for run in runs],
            "num_envs": [run.num_envs for run in runs],
            "steps_planned": [run.steps_planned for run in runs],
            "steps_reached": [run.steps_reached for run in runs],
            "episodes": [len(run.episodes) for run in runs],
            "hparams": [json.dumps(run.hparams, sort_keys=True) for run in runs],
        }
    )


def load_runs(
    run_dirs: Iterable[str | os.PathLike[str]], label_by: Sequence[str] = ()
) -> list[Run]:
    """The checked :class:`Run` of every directory, in the order given (see :func:`read_runs`)."""
    if isinstance(run_dirs, str | os.PathLike):
        run_dirs = [run_dirs]  # one directory, not its characters
    paths = [Path(path) for path in run_dirs]
    if not paths:
        raise InputError("no run directories given: pass at least one")
    seen: dict[Path, Path] = {}
    for path in paths:
        key = path.resolve()
        if key in seen:
            alias = "" if seen[key] == path else f" (also as {seen[key]})"
            raise InputError(f"run directory {path} is given twice{alias}; each run counts once")
        seen[key] = path
    labels = [str(name) for name in label_by]
    runs: list[Run] = []
    from seqpgm.rl.envs.transfer import is_transfer_id, switch_step, transfer_pair

    labelled: set[str] = set()
    for path in paths:
        config = read_config(path)
        label, used = _label(config["algo"], config["hparams"], labels, config["preset"])
        labelled |= used
        run = Run(
            path=path,
            env=config["env"],
            algo=config["algo"],
            label=label,
            seed=config["seed"],
            num_envs=config["num_envs"],
            steps_planned=config["steps"],
            hparams=config["hparams"],
            progress=_read_progress(path / "progress.csv"),
        )
        if not is_transfer_id(run.env):
            runs.append(run)
            continue
        switch = switch_step(run.steps_planned)
        for number, (task, end) in enumerate(
            zip(transfer_pair(run.env), (switch, None), strict=True), start=1
        ):
            rows = run.progress[run.progress["task"] == task].reset_index(drop=True)
            name = task.removeprefix("dmc:")
            runs.append(
                dataclasses.replace(
                    run, env=f"{run.env} [{number}: {name}]", progress=rows, part_end=end
                )
            )
    for name in labels:
        if name not in labelled:
            raise InputError(
                f"label_by: no run's algorithm has a hyper-parameter {name!r} (check the name "
                "against the hparams in the runs' config.json)"
            )
    return runs


def read_config(directory: Path) -> dict[str, Any]:
    """A run directory's config.json, checked: ``env``, ``algo``, ``seed``, ``steps``,
    ``num_envs`` (1 where an older run lacks it) and ``hparams`` ({} where absent)."""
    if not directory.is_dir():
        raise InputError(f"{directory} is not a directory (a run written by `seqpgm rl train`)")
    path = directory / "config.json"
    if not path.is_file():
        raise InputError(f"{directory} is not a run directory: it holds no config.json")
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} cannot be read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(config, dict):
        raise DataError(f"{path} must hold a JSON object (a run's config), not {config!r:.60}")
    for key, kind in (("env", str), ("algo", str)):
        if not isinstance(config.get(key), kind) or not config[key]:
            raise DataError(f"{path}: {key!r} must be a non-empty string, got {config.get(key)!r}")
    for key, low in (("seed", 0), ("steps", 1), ("num_envs", 1)):
        value = config.get(key, 1 if key == "num_envs" else None)  # num_envs: older runs lack it
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise DataError(f"{path}: {key!r} must be an integer ≥ {low}, got {value!r}")
        config[key] = value
    hparams = config.get("hparams") or {}
    if not isinstance(hparams, dict):
        raise DataError(f"{path}: 'hparams' must be an object, got {hparams!r:.60}")
    config["hparams"] = hparams
    preset = config.get("preset")  # older runs lack it: no preset
    if preset is not None and (not isinstance(preset, str) or not preset):
        raise DataError(f"{path}: 'preset' must be a preset's name or null, got {preset!r:.60}")
    config["preset"] = preset
    return config


def _read_progress(path: Path) -> pd.DataFrame:
    if not path.is_file():
        raise DataError(f"{path} is missing: the run directory is incomplete")
    try:
        table = pd.read_csv(path, dtype=str, keep_default_na=False)
    except pd.errors.EmptyDataError:
        raise DataError(f"{path} is empty: it lacks even the header row") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError) as exc:
        reason = (str(exc).strip().splitlines() or [""])[0]
        raise DataError(f"{path} cannot be read as CSV: {reason}") from None
    missing = [name for name in ("step", "kind", "episode_return") if name not in table.columns]
    if missing:
        raise DataError(f"{path} lacks the column(s) {', '.join(missing)}")
    # line numbers as an editor shows them: the header is line 1
    lines = np.arange(len(table)) + 2
    step = pd.to_numeric(table["step"], errors="coerce")
    bad = step.isna().to_numpy() | (step.to_numpy() < 0) | (step.to_numpy() % 1 != 0)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"{path} line {lines[first]}: step must be a non-negative integer, got "
            f"{table['step'].iloc[first]!r}"
        )
    step = step.astype(np.int64).to_numpy()
    kind = table["kind"].to_numpy()
    bad = ~np.isin(kind, _KINDS)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"{path} line {lines[first]}: kind must be episode or update, got {kind[first]!r}"
        )
    back = np.flatnonzero(np.diff(step) < 0)
    if back.size:
        at = int(back[0]) + 1
        raise DataError(
            f"{path} line {lines[at]}: the step goes back from {step[at - 1]} to {step[at]} "
            "(two runs' logs in one file?)"
        )
    episode_return = pd.to_numeric(table["episode_return"], errors="coerce").to_numpy()
    bad = (kind == "episode") & ~np.isfinite(episode_return)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"{path} line {lines[first]}: an episode row needs a finite episode_return, got "
            f"{table['episode_return'].iloc[first]!r}"
        )
    return pd.DataFrame(
        {
            "step": step,
            "kind": kind,
            "episode_return": np.where(kind == "episode", episode_return, np.nan),
            "task": table["task"].to_numpy() if "task" in table.columns else "",
        }
    )


def _label(
    algo: str, hparams: dict[str, Any], label_by: list[str], preset: str | None = None
) -> tuple[str, set[str]]:
    """The algorithm (``ALGO+PRESET`` for a run of a preset), with the values of those
    ``label_by`` names that it has (a hyper-parameter, or ``preset``); and those names."""
    values = _default_hparams(algo) if label_by else {}
    values.update(hparams)
    values["preset"] = preset or "none"
    used = [name for name in label_by if name in values]
    parts = [f"{name}={values[name]}" for name in used]
    name = algo if preset is None else f"{algo}+{preset}"
    return (f"{name} [{', '.join(parts)}]" if parts else name), set(used)


def _default_hparams(algo: str) -> dict[str, Any]:
    """The registered algorithm's default hyper-parameters; {} for one not registered here."""
    from seqpgm.rl._registry import ALGORITHM_PATHS, resolve_algorithm

    if algo not in ALGORITHM_PATHS:
        return {}
    return resolve_algorithm(algo).config_class().to_dict()


def ordered_labels(labels: Iterable[str], algo_of: dict[str, str]) -> list[str]:
    """Labels in the tables' row order: by :data:`ALGORITHM_ORDER`, then by name."""

    def key(label: str) -> tuple[int, str, str]:
        algo = algo_of[label]
        rank = ALGORITHM_ORDER.index(algo) if algo in ALGORITHM_ORDER else len(ALGORITHM_ORDER)
        return rank, algo, label

    return sorted(set(labels), key=key)


def unique_in_order(values: Iterable[str]) -> list[str]:
    """The distinct values, in the order they first appear."""
    return list(dict.fromkeys(values))


def group_notes(runs: Sequence[Run]) -> list[str]:
    """One line per (env, label) group whose runs differ in planned steps, env count or the
    hyper-parameters they set: they are averaged together, which may not be intended
    (``label_by`` splits hyper-parameter variants)."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        groups.setdefault((run.env, run.label), []).append(run)
    notes = []
    for (env, label), members in groups.items():
        settings = [
            {"steps": run.steps_planned, "num_envs": run.num_envs, **run.hparams} for run in members
        ]
        names = sorted(
            {
                name
                for values in settings
                for name in set(values) | set(settings[0])
                if values.get(name, _ABSENT) != settings[0].get(name, _ABSENT)
            }
        )
        if names:
            hint = ""
            if set(names) - {"steps", "num_envs"}:
                hint = "; --label-by NAME (label_by) splits hyper-parameter variants"
            notes.append(
                f"note: the {len(members)} {label} runs on {env} differ in "
                f"{', '.join(names)} and are averaged together{hint}"
            )
    return notes


_ABSENT = object()
