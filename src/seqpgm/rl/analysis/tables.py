"""Tables 3.1/3.2's layout: algorithms × environments, mean ± std of the final return over runs,
the number of runs, the best mean of each environment in bold, and what was left out below."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import pandas as pd

from seqpgm.errors import InputError
from seqpgm.rl.analysis._runs import ordered_labels, unique_in_order
from seqpgm.rl.analysis.upside_down import UPSIDE_DOWN_FLAG

__all__ = ["TABLE_FORMATS", "results_table"]

TABLE_FORMATS = ("markdown", "csv", "latex")

_NEEDED = ("run", "env", "algo", "label", "at", "steps_reached", "reached", "final_return")
_EMPTY = {"markdown": "–", "latex": "--"}


@dataclass(frozen=True)
class _Cell:
    mean: float
    std: float
    n: int
    upside_down: int | None  # runs flagged; None where the check did not run
    best: bool
    not_reached: list[str]


def results_table(final: pd.DataFrame, fmt: str = "markdown") -> str:
    """Format :func:`final_returns` as the thesis' tables 3.1/3.2.

    Rows are algorithms (ppo, sa, oc, ppoc, ahp, dac where present, then any other, by name;
    variants of one algorithm follow it), columns environments (in the order first given).
    A cell is "mean ± std (n)" over the runs that reached the step and finished an episode
    by it (std over runs with ddof 0, as ``numpy.std``); where the upside-down check ran it
    adds how many of those runs were flagged, e.g. "3461 ± 221 (5; 2 upside down)". The best
    mean of each column is bold. Values ≥ 1000 in magnitude get no decimals, others one
    (two below 1).

    Parameters
    ----------
    final : pandas.DataFrame
        As :func:`final_returns` returns it (runs of one ``at``).
    fmt : {"markdown", "csv", "latex"}
        Markdown (bold ``**…**``) or a LaTeX ``tabular`` (bold ``\\textbf{…}``), each followed
        by notes: every run not at the step ("not at step 1000000: RUN (reached 600000)"),
        every run without an episode by it, and every run flagged upside down. CSV: one row
        per (algorithm, environment) with ``mean``, ``std``, ``n``, ``best``,
        ``upside_down_runs`` (empty where not checked), ``not_reached`` (a count) and
        ``not_reached_runs``.

    Returns
    -------
    str
        The table, ending in a newline.

    Raises
    ------
    InputError
        For an unknown ``fmt``, a frame that lacks :func:`final_returns`' columns, is empty,
        or mixes steps within an environment (a transfer run's first task is read at its
        switch, so its two columns have steps of their own).
    """
    if fmt not in TABLE_FORMATS:
        raise InputError(f"fmt must be one of {', '.join(TABLE_FORMATS)}, got {fmt!r}")
    missing = [name for name in _NEEDED if name not in final.columns]
    if missing:
        raise InputError(
            f"results_table needs final_returns()'s columns; missing {', '.join(missing)}"
        )
    if final.empty:
        raise InputError("results_table: the frame holds no run")
    # One step per column: a transfer run's first task is read at its switch, not at `at`.
    steps = final.groupby("env", sort=False)["at"].unique()
    mixed = steps[steps.map(len) > 1]
    if not mixed.empty:
        raise InputError(
            f"results_table: the runs of {mixed.index[0]} are at different steps "
            f"({sorted(int(v) for v in mixed.iloc[0])}); make one table per step"
        )
    envs = unique_in_order(final["env"])
    algo_of = dict(zip(final["label"], final["algo"], strict=True))
    labels = ordered_labels(final["label"], algo_of)
    cells = _cells(final, labels, envs)
    if fmt == "csv":
        return _csv(cells, labels, envs, algo_of)
    notes = _notes(final)
    if fmt == "markdown":
        return _markdown(cells, labels, envs, notes)
    return _latex(cells, labels, envs, notes)


def _cells(final: pd.DataFrame, labels: list[str], envs: list[str]) -> dict[tuple[str, str], _Cell]:
    counted = final["reached"].astype(bool) & final["final_return"].notna()
    checked = (
        final["upside_down_share"].notna()
        if "upside_down_share" in final
        else pd.Series(False, index=final.index)
    )
    cells = {}
    for label in labels:
        for env in envs:
            of_cell = (final["label"] == label) & (final["env"] == env)
            if not of_cell.any():
                continue
            values = final.loc[of_cell & counted, "final_return"].to_numpy(dtype=np.float64)
            flagged = None
            if (of_cell & counted & checked).any():
                shares = final.loc[of_cell & counted & checked, "upside_down_share"]
                flagged = int((shares > UPSIDE_DOWN_FLAG).sum())
            unreached = final.loc[of_cell & ~final["reached"].astype(bool)]
            cells[label, env] = _Cell(
                mean=float(values.mean()) if values.size else np.nan,
                std=float(values.std()) if values.size else np.nan,
                n=int(values.size),
                upside_down=flagged,
                best=False,
                not_reached=[
                    f"{run} (reached {steps})"
                    for run, steps in zip(unreached["run"], unreached["steps_reached"], strict=True)
                ],
            )
    for env in envs:
        means = [cell.mean for (_, e), cell in cells.items() if e == env and cell.n]
        for key, cell in cells.items():
            if key[1] == env and cell.n and cell.mean == max(means):
                cells[key] = _Cell(**{**cell.__dict__, "best": True})
    return cells


def _number_format(mean: float) -> str:
    magnitude = abs(mean)
    return ".0f" if magnitude >= 1000 else ".1f" if magnitude >= 1 else ".2f"


def _cell_text(cell: _Cell | None, plus_minus: str) -> str | None:
    """The cell's "mean ± std (n…)", or None for a cell without a counted run."""
    if cell is None or cell.n == 0:
        return None
    number = _number_format(cell.mean)
    count = f"{cell.n}" if cell.upside_down is None else f"{cell.n}; {cell.upside_down} upside down"
    return f"{cell.mean:{number}}{plus_minus}{cell.std:{number}} ({count})"


def _notes(final: pd.DataFrame) -> list[str]:
    notes = [
        f"not at step {at}: {run} (reached {steps})"
        for run, at, steps, reached in zip(
            final["run"], final["at"], final["steps_reached"], final["reached"], strict=True
        )
        if not reached
    ]
    no_episode = final["reached"].astype(bool) & final["final_return"].isna()
    notes += [
        f"no training episode finished by step {at}: {run}"
        for run, at in zip(final["run"][no_episode], final["at"][no_episode], strict=True)
    ]
    if "upside_down_share" in final:
        flagged = final["upside_down_share"] > UPSIDE_DOWN_FLAG
        notes += [
            f"upside down: {run} ({share:.0%} of its evaluation steps)"
            for run, share in zip(
                final["run"][flagged], final["upside_down_share"][flagged], strict=True
            )
        ]
    if "upside_down_borderline" in final:
        borderline = final["upside_down_borderline"].fillna(False).astype(bool)
        notes += [
            f"borderline upside-down check: {run} ({share:.0%} ± {se:.0%} over the "
            f"episodes; the {UPSIDE_DOWN_FLAG:.0%} threshold is within two standard errors)"
            for run, share, se in zip(
                final["run"][borderline],
                final["upside_down_share"][borderline],
                final["upside_down_se"][borderline],
                strict=True,
            )
        ]
    return notes


def _markdown(
    cells: dict[tuple[str, str], _Cell], labels: list[str], envs: list[str], notes: list[str]
) -> str:
    lines = [
        "| algorithm | " + " | ".join(envs) + " |",
        "|---|" + "---|" * len(envs),
    ]
    for label in labels:
        row = []
        for env in envs:
            cell = cells.get((label, env))
            text = _cell_text(cell, " ± ")
            row.append(_EMPTY["markdown"] if text is None else f"**{text}**" if cell.best else text)
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    if notes:
        lines += ["", *(f"- {note}" for note in notes)]
    return "\n".join(lines) + "\n"


def _latex_escape(text: str) -> str:
    for char in "\\&%$#_{}":
        text = text.replace(char, "\\" + char)
    return text


def _latex(
    cells: dict[tuple[str, str], _Cell], labels: list[str], envs: list[str], notes: list[str]
) -> str:
    lines = [
        "\\begin{tabular}{l" + "c" * len(envs) + "}",
        "\\hline",
        "algorithm & " + " & ".join(_latex_escape(env) for env in envs) + " \\\\",
        "\\hline",
    ]
    for label in labels:
        row = []
        for env in envs:
            cell = cells.get((label, env))
            text = _cell_text(cell, " $\\pm$ ")
            if text is None:
                row.append(_EMPTY["latex"])
            else:
                row.append(f"\\textbf{{{text}}}" if cell.best else text)
        lines.append(f"{_latex_escape(label)} & " + " & ".join(row) + " \\\\")
    lines += ["\\hline", "\\end{tabular}"]
    lines += [f"% {note}" for note in notes]
    return "\n".join(lines) + "\n"


def _csv(
    cells: dict[tuple[str, str], _Cell],
    labels: list[str],
    envs: list[str],
    algo_of: dict[str, str],
) -> str:
    rows = [
        {
            "label": label,
            "algo": algo_of[label],
            "env": env,
            "mean": cell.mean,
            "std": cell.std,
            "n": cell.n,
            "best": cell.best,
            "upside_down_runs": "" if cell.upside_down is None else cell.upside_down,
            "not_reached": len(cell.not_reached),
            "not_reached_runs": "; ".join(cell.not_reached),
        }
        for label in labels
        for env in envs
        if (cell := cells.get((label, env))) is not None
    ]
    buffer = io.StringIO()
    pd.DataFrame(rows).to_csv(buffer, index=False, lineterminator="\n")
    return buffer.getvalue()
