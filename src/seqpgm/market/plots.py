"""Figures for market runs (matplotlib, imported lazily)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from seqpgm._util.io import atomic_write
from seqpgm.errors import DependencyError

__all__ = ["save_consistency", "save_curves", "save_envelopes"]


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise DependencyError("plots need matplotlib: pip install 'seqpgm[market]'") from None
    return plt


def save_curves(
    path: str | os.PathLike[str], history: Sequence[Mapping[str, float]], title: str = ""
) -> Path:
    """Training curves: loss and accuracy per epoch (train, and validation when present).

    Parameters
    ----------
    path : path-like
        The PNG to write (atomically).
    history : sequence of mapping
        One entry per epoch with ``epoch``, ``train_loss``, ``train_accuracy`` and optionally
        ``val_loss``, ``val_accuracy`` (accuracies as fractions).
    """
    plt = _pyplot()
    epochs = [row["epoch"] for row in history]
    fig, (loss_ax, acc_ax) = plt.subplots(1, 2, figsize=(9, 3.5))
    for split in ("train", "val"):
        if all(f"{split}_loss" in row for row in history) and history:
            loss_ax.plot(epochs, [row[f"{split}_loss"] for row in history], "o-", label=split)
            acc_ax.plot(
                epochs, [100 * row[f"{split}_accuracy"] for row in history], "o-", label=split
            )
    loss_ax.set(xlabel="epoch", ylabel="cross-entropy", title="loss")
    acc_ax.set(xlabel="epoch", ylabel="accuracy %", title="accuracy (classes)")
    for ax in (loss_ax, acc_ax):
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()

    def write(tmp: Path) -> None:
        fig.savefig(tmp, format="png", dpi=100)

    try:
        return atomic_write(path, write)
    finally:
        plt.close(fig)


def _save(fig, path: str | os.PathLike[str]) -> Path:
    plt = _pyplot()

    def write(tmp: Path) -> None:
        fig.savefig(tmp, format="png", dpi=100)

    try:
        return atomic_write(path, write)
    finally:
        plt.close(fig)


def save_envelopes(
    path: str | os.PathLike[str], envelopes: Sequence, labels: Sequence[str], title: str = ""
) -> Path:
    """The learned lower linear envelope(s) ψ(W) over W ∈ [0, 1] (eq. 4.16), with their lines.

    Parameters
    ----------
    path : path-like
        The PNG to write (atomically).
    envelopes : sequence of LowerLinearEnvelope
        One (shared) or one per sector.
    labels : sequence of str
        Legend entry of each.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    w = np.linspace(0.0, 1.0, 201)
    for envelope, label in zip(envelopes, labels, strict=True):
        (line,) = ax.plot(w, envelope(w), lw=2, label=label)
        if len(envelopes) == 1:  # the K lines too, when one envelope leaves room for them
            for a, b in zip(envelope.a, envelope.b, strict=True):
                ax.plot(w, a * w + b, lw=0.6, ls=":", color=line.get_color())
            values = envelope(w)
            span = float(values.max() - values.min()) or 1.0
            ax.set_ylim(values.min() - 0.2 * span, values.max() + 0.2 * span)
    ax.set(xlabel="W = weighted share of 'up' in the clique", ylabel="ψ(W)", title=title)
    ax.grid(alpha=0.3)
    if len(envelopes) <= 12:
        ax.legend(fontsize="small")
    fig.tight_layout()
    return _save(fig, path)


def save_consistency(
    path: str | os.PathLike[str],
    matrices: Mapping[str, NDArray[np.float64]],
    symbols: Sequence[str],
    title: str = "",
    vmin: float = -1.0,
) -> Path:
    """Heatmaps of consistency matrices side by side (fig. 5.3), one colour scale for all.

    Parameters
    ----------
    path : path-like
        The PNG to write (atomically).
    matrices : mapping of str to ndarray, shape (S, S)
        Panel title → c_ij normalised to [−1, 1].
    symbols : sequence of str, shape (S,)
        Axis labels.
    vmin : float
        Lower end of the colour scale (upper end 1).
    """
    plt = _pyplot()
    n = len(matrices)
    size = max(3.0, 0.25 * len(symbols) + 2.0)
    fig, axes = plt.subplots(1, n, figsize=(size * n + 1.0, size), squeeze=False)
    image = None
    for ax, (name, matrix) in zip(axes[0], matrices.items(), strict=True):
        image = ax.imshow(matrix, cmap="coolwarm", vmin=vmin, vmax=1.0)
        ax.set_title(name)
        ticks = np.arange(len(symbols))
        if len(symbols) <= 40:
            ax.set_xticks(ticks, symbols, rotation=90, fontsize="x-small")
            ax.set_yticks(ticks, symbols, fontsize="x-small")
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), shrink=0.8, label="consistency c_ij")
    if title:
        fig.suptitle(title)
    return _save(fig, path)
