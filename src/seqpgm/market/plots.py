"""Figures for market runs (matplotlib, imported lazily)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from seqpgm._util.io import atomic_write
from seqpgm.errors import DependencyError

__all__ = ["save_curves"]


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
