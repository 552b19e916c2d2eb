"""Convergence speed (thesis §3.1.1: SA "in 40 % of the steps"): the steps at which a run's
smoothed learning curve first reaches a given return, and tables 3.1/3.2's layout of them."""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from seqpgm.errors import InputError
from seqpgm.rl.analysis._runs import Run, load_runs, ordered_labels, unique_in_order

__all__ = ["parse_steps_to", "steps_to_return", "steps_to_table"]

_FRACTION = re.compile(r"(?:(?P<fraction>[0-9.]+)\*)?(?P<label>[A-Za-z][\w+.\-\[\]=, ]*)")


def first_step_reaching(run: Run, target: float, window: int = 20) -> float:
    """The step of the first training episode at which the mean return of the last
    ``window`` episodes (the smoothed curve; a full window, so one lucky early episode does not
    count) is ≥ ``target``; NaN when it never is."""
    episodes = run.episodes
    if len(episodes) < window:
        return math.nan
    smoothed = episodes["episode_return"].rolling(window).mean().to_numpy()
    hit = np.flatnonzero(smoothed >= target)
    return float(episodes["step"].to_numpy()[hit[0]]) if hit.size else math.nan


def parse_steps_to(specs: Sequence[str]) -> tuple[dict[str, float], Any]:
    """``--steps-to`` values: ``ENV=RETURN`` for one environment, and at most one default for
    the others: a ``RETURN``, or ``LABEL`` / ``F*LABEL`` (F times that row's mean final return
    in each environment, e.g. ``0.9*ppo``).

    Returns
    -------
    per_env : dict of str to float
    default : float, (fraction, label) or None
    """
    per_env: dict[str, float] = {}
    default: Any = None
    for spec in specs:
        text = spec.strip()
        env, sep, value = text.rpartition("=")
        if sep and env and _is_number(value):
            per_env[env] = float(value)
            continue
        if default is not None:
            raise InputError(
                f"--steps-to: {spec!r} is a second default target (after {default!r}); give "
                "one RETURN or [F*]LABEL, and ENV=RETURN for the other environments"
            )
        if _is_number(text):
            default = float(text)
            continue
        match = _FRACTION.fullmatch(text)
        if match is None or (match["fraction"] and not _is_number(match["fraction"])):
            raise InputError(
                f"--steps-to: {spec!r} is none of RETURN, ENV=RETURN, LABEL or F*LABEL "
                "(e.g. 1500, Swimmer-v5=60, ppo, 0.9*ppo)"
            )
        fraction = float(match["fraction"]) if match["fraction"] else 1.0
        if not 0 < fraction <= 10:
            raise InputError(f"--steps-to: the fraction of {spec!r} must be in (0, 10]")
        default = (fraction, match["label"])
    return per_env, default


def _is_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def steps_to_return(
    run_dirs: Iterable[str | os.PathLike[str]],
    specs: Sequence[str],
    final: pd.DataFrame | None = None,
    window: int = 20,
    label_by: Sequence[str] = (),
) -> pd.DataFrame:
    """For every run, the first step at which its smoothed curve reaches its env's target.

    Parameters
    ----------
    run_dirs : iterable of path-like
        Run directories.
    specs : sequence of str
        The targets (:func:`parse_steps_to`).
    final : pandas.DataFrame, optional
        :func:`~seqpgm.rl.analysis.final_returns` of these runs: needed for a ``[F*]LABEL``
        target (the label's mean final return per environment over the runs that reached
        the table's step).
    window : int
        Episodes of the smoothed curve (20, as the final return).

    Returns
    -------
    pandas.DataFrame
        ``run``, ``env``, ``algo``, ``label``, ``seed``, ``target``, ``steps`` (NaN where the
        curve never reaches the target) and ``steps_reached`` (how far the run got).

    Raises
    ------
    InputError
        For a bad spec, a label no run has, a target from a negative mean return (a fraction
        of it is ambiguous: give ENV=RETURN), or an environment without a target.
    """
    per_env, default = parse_steps_to(specs)
    runs = load_runs(run_dirs, label_by)
    envs = unique_in_order(run.env for run in runs)
    unknown = sorted(set(per_env) - set(envs))
    if unknown:
        raise InputError(f"--steps-to names {', '.join(unknown)}, which no run is on")
    targets = dict(per_env)
    for env in envs:
        if env in targets:
            continue
        if default is None:
            raise InputError(f"--steps-to gives no target for {env}: add {env}=RETURN")
        targets[env] = default if isinstance(default, float) else _label_target(env, default, final)
    rows = [
        {
            "run": str(run.path),
            "env": run.env,
            "algo": run.algo,
            "label": run.label,
            "seed": run.seed,
            "target": targets[run.env],
            "steps": first_step_reaching(run, targets[run.env], window),
            "steps_reached": run.steps_reached,
        }
        for run in runs
    ]
    return pd.DataFrame(rows)


def _label_target(env: str, default: tuple[float, str], final: pd.DataFrame | None) -> float:
    fraction, label = default
    if final is None:
        raise InputError("--steps-to LABEL needs the final returns of the table's runs")
    of_label = final[(final["label"] == label) & (final["env"] == env) & final["reached"]]
    values = of_label["final_return"].dropna()
    if values.empty:
        labels = ", ".join(sorted(set(final["label"])))
        raise InputError(
            f"--steps-to {label!r}: no run of that row reached the table's step on {env} "
            f"(rows: {labels}); add {env}=RETURN"
        )
    mean = float(values.mean())
    if mean < 0 and fraction != 1.0:
        raise InputError(
            f"--steps-to {fraction}*{label}: {label}'s mean final return on {env} is negative "
            f"({mean:.3g}), where a fraction of it is ambiguous; give {env}=RETURN"
        )
    return fraction * mean


def steps_to_table(frame: pd.DataFrame, fmt: str = "markdown") -> str:
    """:func:`steps_to_return` in tables 3.1/3.2's layout: per (row, environment) the mean ±
    std of the steps over the runs that reached the target, "(k of n)" how many did; the
    fewest mean steps of each column in bold among cells where every run reached it. CSV: one
    row per cell with ``target``, ``mean``, ``std``, ``reached``, ``runs``."""
    if fmt not in ("markdown", "csv"):
        raise InputError(f"the steps-to table is markdown or csv, not {fmt!r}")
    envs = unique_in_order(frame["env"])
    algo_of = dict(zip(frame["label"], frame["algo"], strict=True))
    labels = ordered_labels(frame["label"], algo_of)
    cells: dict[tuple[str, str], dict[str, Any]] = {}
    for label in labels:
        for env in envs:
            of_cell = frame[(frame["label"] == label) & (frame["env"] == env)]
            if of_cell.empty:
                continue
            steps = of_cell["steps"].dropna().to_numpy(dtype=np.float64)
            cells[label, env] = {
                "target": float(of_cell["target"].iloc[0]),
                "mean": float(steps.mean()) if steps.size else math.nan,
                "std": float(steps.std()) if steps.size else math.nan,
                "reached": int(steps.size),
                "runs": len(of_cell),
            }
    if fmt == "csv":
        table = pd.DataFrame(
            [{"label": label, "env": env, **cell} for (label, env), cell in cells.items()]
        )
        return table.to_csv(index=False)
    best = {}
    for env in envs:
        complete = [
            c["mean"] for (_, e), c in cells.items() if e == env and c["reached"] == c["runs"]
        ]
        best[env] = min(complete) if complete else None
    targets = ", ".join(f"{env} {cells_target(cells, env):.4g}" for env in envs)
    lines = [
        f"Steps to the target return ({targets}): the first step at which the mean of the "
        "last 20 episodes reaches it; mean ± std over the runs that did (k of n).",
        "",
        "| algorithm | " + " | ".join(envs) + " |",
        "|---" * (len(envs) + 1) + "|",
    ]
    for label in labels:
        row = []
        for env in envs:
            cell = cells.get((label, env))
            if cell is None:
                row.append("")
            elif not cell["reached"]:
                row.append(f"never (0 of {cell['runs']})")
            else:
                text = f"{cell['mean'] / 1000:.0f}k ± {cell['std'] / 1000:.0f}k"
                if cell["mean"] == best[env] and cell["reached"] == cell["runs"]:
                    text = f"**{text}**"
                row.append(f"{text} ({cell['reached']} of {cell['runs']})")
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def cells_target(cells: dict[tuple[str, str], dict[str, Any]], env: str) -> float:
    """The target return of an environment's column."""
    return next(c["target"] for (_, e), c in cells.items() if e == env)
