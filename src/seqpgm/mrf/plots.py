"""Figures for the MRF experiments (matplotlib, imported lazily)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from seqpgm._util.io import atomic_write
from seqpgm.errors import DependencyError

__all__ = ["save_boards", "save_envelopes"]


def _save(fig: object, path: str | os.PathLike[str], title: str | None) -> Path:
    """Title, lay out and write a figure atomically as PNG, then release it."""
    plt = _pyplot()
    if title:
        fig.suptitle(title, fontsize=11)  # type: ignore[attr-defined]
    fig.tight_layout()  # type: ignore[attr-defined]
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))  # type: ignore[attr-defined]
    finally:
        plt.close(fig)


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise DependencyError("plots need matplotlib: pip install 'seqpgm[mrf]'") from None
    return plt


def save_boards(
    path: str | os.PathLike[str],
    panels: Sequence[tuple[str, NDArray[np.float64]]],
    title: str | None = None,
) -> Path:
    """Save images side by side as one PNG.

    Parameters
    ----------
    path : path-like
        The PNG to write (atomically).
    panels : sequence of (caption, image)
        2-D arrays; label maps in {0, 1} are drawn black (0) and white (1), other arrays with a
        grey colour map scaled to their own range.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.4), squeeze=False)
    for ax, (caption, image) in zip(axes[0], panels, strict=True):
        is_labels = np.isin(image, (0, 1)).all()
        ax.imshow(
            image,
            cmap="gray",
            vmin=0 if is_labels else None,
            vmax=1 if is_labels else None,
            interpolation="nearest",
        )
        ax.set_title(caption, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    return _save(fig, path, title)


def save_envelopes(
    path: str | os.PathLike[str],
    envelopes: Sequence[tuple[str, object]],
    clique_values: NDArray[np.float64],
    title: str | None = None,
) -> Path:
    """Plot learned envelopes over W ∈ [0, 1] with the training cliques' W_c marked.

    Parameters
    ----------
    path : path-like
        The PNG to write (atomically).
    envelopes : sequence of (caption, LowerLinearEnvelope)
        One panel each (figs. 4.7, 4.9 and 4.11 of the thesis).
    clique_values : ndarray, shape (C,)
        W_c of the training cliques under the ground truth, drawn on each curve.
    """
    plt = _pyplot()
    grid = np.linspace(0.0, 1.0, 501)
    fig, axes = plt.subplots(1, len(envelopes), figsize=(4.2 * len(envelopes), 3.4), squeeze=False)
    for ax, (caption, env) in zip(axes[0], envelopes, strict=True):
        values = np.asarray(env(grid))
        ax.plot(grid, values, color="tab:blue", lw=2, label="ψ(W)")
        reduced = env.reduced()
        for a, b in zip(reduced.a, reduced.b, strict=True):
            ax.plot(grid, a * grid + b, color="tab:blue", lw=0.6, alpha=0.35)
        ax.scatter(
            clique_values,
            np.asarray(env(clique_values)),
            s=14,
            color="tab:red",
            zorder=3,
            label="training W_c",
        )
        span = values.max() - values.min()
        ax.set_ylim(values.min() - 0.1 * span - 1e-12, values.max() + 0.1 * span + 1e-12)
        ax.set_xlim(0.0, 1.0)
        ax.set_xlabel("W_c(y_c)")
        ax.set_title(f"{caption}: {env.n_active} active lines", fontsize=10)
        ax.legend(fontsize=8, loc="best")
    return _save(fig, path, title)
