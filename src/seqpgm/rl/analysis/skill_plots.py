"""The figures of the skill tools (thesis figs. 3.2-3.6), each drawn from the DataFrame its
function returns, with one colour per skill shared by every figure."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from seqpgm.errors import InputError
from seqpgm.rl.analysis.plots import _pyplot, _save

__all__ = [
    "plot_option_usage",
    "plot_perturbation",
    "plot_skill_context_matrix",
    "plot_skill_durations",
    "plot_skill_sequences",
]


def _target(frame: pd.DataFrame, needed: tuple[str, ...], path: Any, source: str) -> Path:
    """Check a figure's data and output path before drawing."""
    missing = [name for name in needed if name not in frame.columns]
    if missing:
        raise InputError(f"the data lacks {source}'s column(s) {', '.join(missing)}")
    if frame.empty:
        raise InputError("the data is empty: nothing to draw")
    target = Path(path)
    if not target.parent.is_dir():
        raise InputError(f"--out {target}: the directory {target.parent} does not exist")
    return target


def _skill_colours(plt: Any, count: int) -> list[Any]:
    palette = plt.get_cmap("tab10")
    return [palette(i % 10) for i in range(count)]


def plot_skill_durations(
    durations: pd.DataFrame,
    path: str | os.PathLike[str],
    window: int = 1,
    log_scale: bool = False,
    title: str | None = None,
) -> Path:
    """Fig. 3.2: the mean duration of each skill per training episode, over training.

    Parameters
    ----------
    durations : pandas.DataFrame
        As :func:`skill_durations` returns it.
    path : path-like
        The PNG to write (its directory must exist).
    window : int
        Episodes in a rolling mean of each skill's line (1: the raw values).
    log_scale : bool
        A logarithmic duration axis (a dominant skill's ~1000 steps otherwise flatten the
        others' 1-10).

    Episodes where a skill was not used leave a gap in its line, and a rolling mean averages
    the episodes of its window that used the skill.
    title : str, optional
        The figure's title.
    """
    needed = ("training_episode", "skill", "mean_duration")
    target = _target(durations, needed, path, "skill_durations()")
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise InputError(f"window must be a positive integer, got {window!r}")
    plt = _pyplot()
    table = durations.pivot(index="training_episode", columns="skill", values="mean_duration")
    # an unused skill has no duration: it leaves a gap, and the rolling mean is over the
    # episodes of the window that used it (zeros would drag a log axis below one step)
    smooth = table.where(table > 0).rolling(window, min_periods=1).mean()
    colours = _skill_colours(plt, int(table.columns.max()) + 1)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for skill in table.columns:
        ax.plot(smooth.index, smooth[skill], color=colours[skill], lw=1.1, label=f"skill {skill}")
    if log_scale:
        ax.set_yscale("log")
    smoothing = f" (rolling mean over {window} episodes)" if window > 1 else ""
    ax.set_xlabel(f"training episode{smoothing}")
    ax.set_ylabel("mean duration (steps)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, target, title)


def plot_skill_sequences(
    sequences: pd.DataFrame,
    path: str | os.PathLike[str],
    num_skills: int,
    title: str | None = None,
) -> Path:
    """Fig. 3.3: one row per episode, one colour per active skill, time along the row.

    Parameters
    ----------
    sequences : pandas.DataFrame
        As :func:`skill_sequences` returns it.
    path : path-like
        The PNG to write.
    num_skills : int
        Skills of the agent (the legend lists them all, used or not).
    """
    target = _target(sequences, ("episode", "t", "skill"), path, "skill_sequences()")
    plt = _pyplot()
    from matplotlib.patches import Patch

    table = sequences.sort_values(["episode", "t"], kind="stable")
    episodes = list(dict.fromkeys(table["episode"]))
    episode, t, skill = (table[name].to_numpy() for name in ("episode", "t", "skill"))
    # one bar per run of a skill (consecutive steps of an episode with it)
    starts = np.flatnonzero(np.r_[True, (episode[1:] != episode[:-1]) | (skill[1:] != skill[:-1])])
    lengths = np.diff(np.r_[starts, skill.size])
    rows = np.searchsorted(episodes, episode[starts])
    colours = _skill_colours(plt, num_skills)
    fig, ax = plt.subplots(figsize=(9, 0.55 * len(episodes) + 1.3))
    short = lengths <= 2
    # short runs are drawn last, with an edge of their own colour, so that a one-step run
    # stays visible at any figure width and no longer neighbour's edge covers it
    for is_short, edge in ((False, 0.0), (True, 0.6)):
        for s in range(num_skills):
            mine = (skill[starts] == s) & (short == is_short)
            for row in np.unique(rows[mine]):
                here = mine & (rows == row)
                spans = [
                    (float(t[a]) - 0.5, float(n))
                    for a, n in zip(starts[here], lengths[here], strict=True)
                ]
                ax.broken_barh(
                    spans,
                    (row - 0.4, 0.8),
                    facecolors=colours[s],
                    edgecolor=colours[s],
                    linewidth=edge,
                    zorder=2 + is_short,
                )
    ax.set_xlim(-0.5, float(t.max()) + 0.5)
    ax.set_ylim(len(episodes) - 0.5, -0.5)  # the first episode on top
    ax.set_yticks(range(len(episodes)), [f"episode {e}" for e in episodes])
    ax.set_xlabel("time step")
    handles = [Patch(color=colours[s], label=f"skill {s}") for s in range(num_skills)]
    ax.legend(
        handles=handles,
        fontsize=8,
        ncol=num_skills,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.35 if len(episodes) < 3 else -0.18),
        frameon=False,
    )
    return _save(fig, target, title)


def plot_skill_context_matrix(
    matrix: pd.DataFrame, path: str | os.PathLike[str], title: str | None = None
) -> Path:
    """Fig. 3.4: the heatmap of W_S, skills × context dimensions, colour 0-centred.

    Parameters
    ----------
    matrix : pandas.DataFrame, shape (M, E)
        As :func:`skill_context_matrix` returns it.
    """
    if matrix.empty:
        raise InputError("the matrix is empty: nothing to draw")
    target = Path(path)
    if not target.parent.is_dir():
        raise InputError(f"--out {target}: the directory {target.parent} does not exist")
    plt = _pyplot()
    values = matrix.to_numpy(dtype=float)
    bound = float(np.abs(values).max()) or 1.0
    fig, ax = plt.subplots(figsize=(max(6.0, 0.22 * values.shape[1] + 2), 0.5 * len(values) + 1.4))
    image = ax.imshow(values, aspect="auto", cmap="RdBu_r", vmin=-bound, vmax=bound)
    ax.set_yticks(range(len(values)), [f"skill {s}" for s in matrix.index])
    step = 1 if values.shape[1] <= 20 else 2
    ax.set_xticks(range(0, values.shape[1], step))
    ax.tick_params(axis="x", labelsize=7)
    ax.set_xlabel("context dimension")
    fig.colorbar(image, ax=ax, fraction=0.04, pad=0.02)
    return _save(fig, target, title)


def plot_perturbation(
    perturbed: pd.DataFrame,
    path: str | os.PathLike[str],
    change: bool = False,
    title: str | None = None,
) -> Path:
    """Figs. 3.5-3.6: the mean primary action per action dimension against the perturbation
    of one context dimension, one panel per perturbed dimension.

    Parameters
    ----------
    perturbed : pandas.DataFrame
        As :func:`perturb_skill_context` returns it.
    change : bool
        Plot each action's change from the unperturbed decode (``change``) instead of the
        action itself (``mean_action``): small effects show, the offsets between actions go.
    """
    column = "change" if change else "mean_action"
    needed = ("dim", "perturbation", "action_dim", "action_name", column, "skill")
    target = _target(perturbed, needed, path, "perturb_skill_context()")
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator

    dims = list(dict.fromkeys(perturbed["dim"]))
    columns = min(3, len(dims))
    rows = math.ceil(len(dims) / columns)
    width = max(6.0, 4.4 * columns)  # room for a title above a single panel
    fig, axes = plt.subplots(rows, columns, figsize=(width, 3.2 * rows), squeeze=False, sharey=True)
    palette = plt.get_cmap("tab10")
    for ax, dim in zip(axes.flat, dims, strict=False):
        of_dim = perturbed[perturbed["dim"] == dim]
        for action, group in of_dim.groupby("action_dim", sort=True):
            ax.plot(
                group["perturbation"],
                group[column],
                marker=".",
                lw=1.2,
                color=palette(int(action) % 10),
                label=str(group["action_name"].iloc[0]),
            )
        skill = int(of_dim["skill"].iloc[0])
        ax.set_title(f"skill {skill}, dim {dim}", fontsize=10)
        ax.set_xlabel("perturbation added")
        ax.set_ylabel("change of mean action" if change else "mean primary action", fontsize=9)
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(dims) :]:
        ax.set_visible(False)
    # beside the last panel: inside one it would hide the lines it names
    axes.flat[len(dims) - 1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return _save(fig, target, title)


def plot_option_usage(
    usage: pd.DataFrame, path: str | os.PathLike[str], title: str | None = None
) -> Path:
    """How often each option is active (share of steps, mean duration) and how often it
    terminates (per step active), as three bar panels.

    Parameters
    ----------
    usage : pandas.DataFrame
        As :func:`option_usage` returns it.
    """
    needed = ("option", "share", "mean_duration", "termination_rate")
    target = _target(usage, needed, path, "option_usage()")
    plt = _pyplot()
    options = usage["option"].to_numpy()
    colours = _skill_colours(plt, int(options.max()) + 1)
    bar_colours = [colours[o] for o in options]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    panels = (
        ("share", "share of steps active"),
        ("mean_duration", "mean duration (steps)"),
        ("termination_rate", "terminations per step active"),
    )
    for ax, (column, label) in zip(axes, panels, strict=True):
        values = usage[column].to_numpy(dtype=float)
        ax.bar(options, np.nan_to_num(values), color=bar_colours)
        if np.isnan(values).all():
            ax.text(
                0.5,
                0.5,
                "no terminations logged\n(SA has none)",
                ha="center",
                va="center",
                transform=ax.transAxes,
                fontsize=9,
            )
        ax.set_xticks(options, [f"{o}" for o in options])
        ax.set_xlabel("option")
        ax.set_ylabel(label, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    return _save(fig, target, title)
