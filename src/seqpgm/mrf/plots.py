"""Figures for the MRF experiments (matplotlib, imported lazily)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from seqpgm._util.io import atomic_write
from seqpgm.errors import DependencyError

__all__ = ["save_boards"]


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
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    finally:
        plt.close(fig)
