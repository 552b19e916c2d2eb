"""PNG figures for MRF results: boards (label maps, images) and envelopes (thesis figs. 4.6-4.11).

matplotlib is imported only when a figure is drawn (``pip install 'seqpgm[mrf]'``), so importing
:mod:`seqpgm.mrf` stays cheap. Every function writes its PNG atomically and returns its path.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import DependencyError, InputError
from seqpgm.mrf.envelope import LowerLinearEnvelope

if TYPE_CHECKING:
    from pathlib import Path  # at run time only _util.io needs it, imported when drawing

__all__ = ["save_boards", "save_envelopes"]


def _save(fig: Any, path: str | os.PathLike[str], title: str | None) -> Path:
    """Title, lay out and write a figure atomically as PNG, then release it."""
    from seqpgm._util.io import atomic_write  # here, to keep `import seqpgm.mrf` cheap

    plt = _pyplot()
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    finally:
        plt.close(fig)


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise DependencyError("plots need matplotlib: pip install 'seqpgm[mrf]'") from None
    return plt


def _check_panels(panels: Sequence[tuple[str, ArrayLike]]) -> list[tuple[str, NDArray]]:
    checked = []
    for index, panel in enumerate(panels):
        if not isinstance(panel, tuple | list) or len(panel) != 2:
            raise InputError(f"panels[{index}] must be a pair (caption, image), got {panel!r}")
        caption, image = panel
        array = np.asarray(image)
        if array.ndim != 2 or array.size == 0 or array.dtype.kind not in "biuf":
            raise InputError(
                f"panels[{index}] ({caption!r}) must be a non-empty 2-D array of numbers "
                f"(an image, e.g. BinaryMRF.to_image(labels)); got shape {array.shape}, "
                f"dtype {array.dtype}"
            )
        if not np.all(np.isfinite(array)):
            raise InputError(f"panels[{index}] ({caption!r}) holds non-finite values")
        checked.append((str(caption), array))
    if not checked:
        raise InputError("panels is empty: give at least one (caption, image) pair")
    return checked


def save_boards(
    path: str | os.PathLike[str],
    panels: Sequence[tuple[str, ArrayLike]],
    title: str | None = None,
) -> Path:
    """Save images side by side as one PNG (as figs. 4.6, 4.8 and 4.10 of the thesis).

    Parameters
    ----------
    path : path-like
        The PNG to write (atomically; the directory must exist).
    panels : sequence of (str, array_like of shape (H, W))
        One panel per pair: a caption and a 2-D image. Label maps (values only 0 and 1) are
        drawn black (0) and white (1); other images with a grey colour map scaled to their own
        range (e.g. the noisy unary evidence ``-mrf.to_image(mrf.unary[:, 1])``).
    title : str, optional
        A title above all panels.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    InputError
        When ``panels`` is empty or an image is not a finite, non-empty 2-D numeric array.
    DependencyError
        When matplotlib is not installed.

    Examples
    --------
    >>> result = mrf.map(envelope)                                    # doctest: +SKIP
    >>> save_boards("map.png", [("truth", mrf.to_image(truth)), ("MAP", result.image)])
    """
    checked = _check_panels(panels)
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(checked), figsize=(3.2 * len(checked), 3.4), squeeze=False)
    for ax, (caption, image) in zip(axes[0], checked, strict=True):
        is_labels = bool(np.isin(image, (0, 1)).all())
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
    envelopes: Sequence[tuple[str, LowerLinearEnvelope]],
    clique_values: ArrayLike | None = None,
    title: str | None = None,
) -> Path:
    """Plot envelopes ψ(W) over W ∈ [0, 1], one panel each (figs. 4.7, 4.9 and 4.11).

    Each panel draws ψ (eq. 4.13), faintly its active lines (those of
    :meth:`LowerLinearEnvelope.reduced`), and the clique values W_c of ``clique_values`` on
    the curve; the caption gets the number of active lines.

    Parameters
    ----------
    path : path-like
        The PNG to write (atomically; the directory must exist).
    envelopes : sequence of (str, LowerLinearEnvelope)
        A caption and an envelope per panel, e.g. ``[("LSSVM", lssvm.envelope_)]``.
    clique_values : array_like, shape (C,), optional
        W_c of cliques to mark, e.g. ``mrf.clique_values(truth)`` of the training board.
    title : str, optional
        A title above all panels.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    InputError
        When ``envelopes`` is empty, an item is not a (caption, LowerLinearEnvelope) pair, or
        ``clique_values`` is not a finite 1-D array.
    DependencyError
        When matplotlib is not installed.
    """
    items = list(envelopes)
    if not items:
        raise InputError("envelopes is empty: give at least one (caption, envelope) pair")
    for index, item in enumerate(items):
        if (
            not isinstance(item, tuple | list)
            or len(item) != 2
            or not isinstance(item[1], LowerLinearEnvelope)
        ):
            raise InputError(
                f"envelopes[{index}] must be a pair (caption, LowerLinearEnvelope), got {item!r}"
            )
    marks = np.zeros(0) if clique_values is None else np.asarray(clique_values, dtype=np.float64)
    if marks.ndim != 1 or not np.all(np.isfinite(marks)):
        raise InputError(
            f"clique_values must be a finite 1-D array (one W_c per clique), got shape "
            f"{marks.shape}"
        )
    plt = _pyplot()
    grid = np.linspace(0.0, 1.0, 501)
    fig, axes = plt.subplots(1, len(items), figsize=(4.2 * len(items), 3.4), squeeze=False)
    for ax, (caption, env) in zip(axes[0], items, strict=True):
        values = np.asarray(env(grid))
        ax.plot(grid, values, color="tab:blue", lw=2, label="ψ(W)")
        reduced = env.reduced()
        for a, b in zip(reduced.a, reduced.b, strict=True):
            ax.plot(grid, a * grid + b, color="tab:blue", lw=0.6, alpha=0.35)
        if marks.size:
            ax.scatter(marks, np.asarray(env(marks)), s=14, color="tab:red", zorder=3, label="W_c")
        span = values.max() - values.min()
        ax.set_ylim(values.min() - 0.1 * span - 1e-12, values.max() + 0.1 * span + 1e-12)
        ax.set_xlim(0.0, 1.0)
        ax.set_xlabel("W_c(y_c)")
        ax.set_title(f"{caption}: {reduced.n_lines} active lines", fontsize=10)
        ax.legend(fontsize=8, loc="best")
    return _save(fig, path, title)
