"""The learning-curve figure (thesis fig. 3.1): one panel per environment, one colour per
algorithm, the same in every panel, mean line and shaded band over runs."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from seqpgm.errors import DependencyError, InputError
from seqpgm.rl.analysis._runs import ordered_labels, unique_in_order

__all__ = ["plot_learning_curves"]

_NEEDED = ("env", "algo", "label", "step", "mean", "lower", "upper", "n")


def plot_learning_curves(
    curves: pd.DataFrame,
    path: str | os.PathLike[str],
    title: str | None = None,
    band: str | None = None,
) -> Path:
    """Draw :func:`learning_curves` as one PNG.

    Parameters
    ----------
    curves : pandas.DataFrame
        As :func:`learning_curves` returns it.
    path : path-like
        The PNG to write (atomically; its directory must exist).
    title : str, optional
        A title above all panels.
    band : str, optional
        What the band spans ("std" or "sem"), for the y-axis label.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    InputError
        When ``curves`` is empty or lacks :func:`learning_curves`' columns, or the PNG's
        directory does not exist.
    DependencyError
        When matplotlib is not installed.
    """
    missing = [name for name in _NEEDED if name not in curves.columns]
    if missing:
        raise InputError(f"curves lack learning_curves()'s column(s) {', '.join(missing)}")
    if curves.empty:
        raise InputError("curves is empty: nothing to draw")
    target = Path(path)
    if not target.parent.is_dir():
        raise InputError(f"--out {target}: the directory {target.parent} does not exist")
    plt = _pyplot()
    envs = unique_in_order(curves["env"])
    algo_of = dict(zip(curves["label"], curves["algo"], strict=True))
    labels = ordered_labels(curves["label"], algo_of)
    palette = plt.get_cmap("tab10")
    colour = {label: palette(index % 10) for index, label in enumerate(labels)}
    columns = min(3, len(envs))
    rows = math.ceil(len(envs) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.6 * columns, 3.4 * rows), squeeze=False)
    ylabel = "episode return (rolling mean)" + (f", band ± {band}" if band else "")
    for ax, env in zip(axes.flat, envs, strict=False):
        of_env = curves[curves["env"] == env]
        for label in labels:
            group = of_env[of_env["label"] == label]
            if group.empty:
                continue
            steps = group["step"].to_numpy()
            ax.plot(
                steps,
                group["mean"].to_numpy(),
                color=colour[label],
                linewidth=1.4,
                label=f"{label} (n={int(group['n'].max())})",
            )
            lower, upper = group["lower"].to_numpy(), group["upper"].to_numpy()
            finite = np.isfinite(lower) & np.isfinite(upper)  # sem is NaN over one run
            ax.fill_between(
                steps, lower, upper, where=finite, color=colour[label], alpha=0.2, linewidth=0
            )
        ax.set_title(env, fontsize=10)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    for ax in list(axes.flat)[len(envs) :]:
        ax.set_visible(False)
    return _save(fig, target, title)


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")  # files only, never a window
        import matplotlib.pyplot as plt
    except ImportError:
        raise DependencyError("plots need matplotlib: pip install 'seqpgm[rl]'") from None
    return plt


def _save(fig: Any, path: Path, title: str | None) -> Path:
    """Title, lay out and write a figure atomically as PNG, then release it."""
    from seqpgm._util.io import atomic_write

    plt = _pyplot()
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    finally:
        plt.close(fig)
