"""Higher-order consistency within a sector (thesis §5.4.3, fig. 5.3).

The binary label series y_i of every symbol i of a sector (1 = up) is cut into
N = ⌈T / P⌉ consecutive intervals of P steps (§5.4.3: P = 9, after the ≈ 4-minute
information diffusion of Yan 2012). In interval n,

    d_ij^n = Σ_{t ∈ n} y_i^t − Σ_{t ∈ n} y_j^t,

the difference of the two symbols' counts of up moves, and c_ij = −‖d_ij‖₁ = −Σ_n |d_ij^n|.
A step counts for a pair only where both symbols have a sample (the mask); a symbol absent at
a step adds nothing to either count there.

Normalisation to [−1, 1], which the thesis leaves unspecified, is done two ways here:

``bound`` (the default)
    c̃_ij = 1 − 2‖d_ij‖₁ / n_ij, n_ij the steps where both are present: |d_ij^n| is at most
    the steps of interval n, so c̃ = 1 for equal up counts in every interval and −1 when one
    symbol is up at every step of an interval and the other at none. The same affine map for
    every panel, so truth, model and model + MRF are compared on one colour scale.
``minmax``
    c̃ = 2 (c − min c) / (max c − min c) − 1 over the matrix (the diagonal, c_ii = 0, is its
    maximum): each panel spans the whole colour scale.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import DataError, InputError
from seqpgm.market.metrics import CONSTANT_SHARE, constant_prediction

__all__ = ["SCALES", "consistency_figure", "consistency_matrix"]

SCALES = ("bound", "minmax")


def consistency_matrix(
    labels: ArrayLike, mask: ArrayLike | None = None, interval: int = 9, scale: str = "bound"
) -> NDArray[np.float64]:
    """c_ij of §5.4.3 for every pair of symbols, normalised to [−1, 1].

    Parameters
    ----------
    labels : array_like of {0, 1}, shape (T, S)
        Binary labels (1 = up) of S symbols at T consecutive steps.
    mask : array_like of bool, shape (T, S), optional
        True where the symbol has a sample (all when omitted).
    interval : int
        P, the steps of each interval (the last one may be shorter).
    scale : {'bound', 'minmax'}
        See the module docstring.

    Returns
    -------
    ndarray, shape (S, S)
        Symmetric; NaN for a pair never present together (``bound``).
    """
    y = np.asarray(labels)
    present = np.ones(y.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if y.ndim != 2 or present.shape != y.shape:
        raise InputError(
            f"labels must have shape (T, S) and mask the same, got {y.shape} and {present.shape}"
        )
    if isinstance(interval, bool) or not isinstance(interval, int) or interval < 1:
        raise InputError(f"interval must be a positive integer, got {interval!r}")
    if scale not in SCALES:
        raise InputError(f"scale must be one of {', '.join(SCALES)}, got {scale!r}")
    if np.any((y[present] != 0) & (y[present] != 1)):
        raise InputError("labels must be 0 or 1 where mask is True")
    n_steps, n_symbols = y.shape
    n_intervals = -(-n_steps // interval)
    pad = n_intervals * interval - n_steps
    up = np.pad(np.where(present, y, 0).astype(np.float64), ((0, pad), (0, 0)))
    on = np.pad(present.astype(np.float64), ((0, pad), (0, 0)))
    up = up.reshape(n_intervals, interval, n_symbols)
    on = on.reshape(n_intervals, interval, n_symbols)
    # up_with[n, i, j]: up moves of i in interval n at steps where j is present too.
    up_with = np.einsum("npi,npj->nij", up, on)
    distance = np.abs(up_with - up_with.transpose(0, 2, 1)).sum(axis=0)  # ‖d_ij‖₁
    if scale == "minmax":
        c = -distance
        span = c.max() - c.min()
        return np.ones_like(c) if span == 0 else 2.0 * (c - c.min()) / span - 1.0
    together = np.einsum("npi,npj->ij", on, on)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(together > 0, 1.0 - 2.0 * distance / together, np.nan)


def _sector_symbols(run: Path, sector: str, symbols: tuple[str, ...]) -> list[str]:
    """The sector's symbols in the run, leaders (highest index weight) first."""
    from seqpgm.market.training import _run_config, _run_sectors

    config, _ = _run_config(run)
    sectors = _run_sectors(config, run, symbols)
    if sectors is None:
        raise DataError(f"{run} was trained without sectors")
    if sector not in sectors.names:
        shown = ", ".join(sectors.names[:12]) + (" …" if len(sectors.names) > 12 else "")
        raise InputError(f"--sector {sector!r} is not a sector of {run}; its sectors: {shown}")
    g = sectors.names.index(sector)
    order = np.argsort(-sectors.weights[g], kind="stable")
    return [sectors.members[g][k] for k in order]


def consistency_figure(
    run: str | os.PathLike[str],
    sector: str,
    out: str | os.PathLike[str],
    interval: int = 9,
    scale: str = "bound",
) -> str:
    """Fig. 5.3 of a run: heatmaps of truth, model and model + MRF over one sector's symbols.

    Parameters
    ----------
    run : path-like
        Run directory of an MRF model (its predictions.parquet has ``pred_mrf``).
    sector : str
        A sector of the run (its sectors file, or ``auto-NN`` of ``--sectors auto``).
    out : path-like
        The PNG to write.
    interval : int
        P (§5.4.3: 9).
    scale : {'bound', 'minmax'}
        See the module docstring.

    Returns
    -------
    str
        A line with what was drawn and the mean off-diagonal c̃ of each panel, and a warning
        line for each of the model and the model + MRF that answers one class for at least
        99 % of the sector's test samples (its c̃ ≈ +1 then says nothing).

    Raises
    ------
    DataError
        For a directory without a run or without MRF predictions.
    InputError
        For a sector the run does not have.
    """
    from seqpgm.market.plots import save_consistency

    path = Path(run)
    predictions = path / "predictions.parquet"
    if not predictions.is_file():
        raise DataError(f"{path} holds no predictions.parquet: it is not a finished market run")
    table = pd.read_parquet(predictions)
    if "pred_mrf" not in table:
        raise DataError(
            f"{predictions} holds no MRF predictions (column pred_mrf): the run is not an MRF "
            "model; train one with --model darnn-mrf or mmpl-mrf"
        )
    symbols = tuple(dict.fromkeys(table["symbol"].astype(str)))
    members = [s for s in _sector_symbols(path, sector, symbols) if s in set(symbols)]
    if len(members) < 2:
        raise DataError(f"sector {sector!r} has {len(members)} symbol(s) with test predictions")
    chosen = table[table["symbol"].isin(members)]
    stamps, step = np.unique(chosen["timestamp"].to_numpy(), return_inverse=True)
    column = pd.Index(members).get_indexer(chosen["symbol"].astype(str))
    mask = np.zeros((stamps.size, len(members)), dtype=bool)
    mask[step, column] = True
    panels = {}
    for title, name in (("truth", "label"), ("model", "pred"), ("model + MRF", "pred_mrf")):
        values = np.zeros(mask.shape, dtype=np.int8)
        values[step, column] = chosen[name].to_numpy()
        panels[title] = consistency_matrix(values, mask, interval, scale)
    off = ~np.eye(len(members), dtype=bool)
    save_consistency(
        out, panels, members, f"{sector}: consistency c_ij over intervals of P = {interval}"
    )
    means = ", ".join(f"{k} {np.nanmean(v[off]):+.3f}" for k, v in panels.items())
    lines = [
        f"wrote {out}: sector {sector} ({len(members)} symbols), {stamps.size:,} test steps in "
        f"intervals of {interval}; mean off-diagonal consistency: {means}"
    ]
    # A constant answer agrees with itself everywhere: c = +1 that says nothing learned.
    for title, name in (("model", "pred"), ("model + MRF", "pred_mrf")):
        constant = constant_prediction(chosen[name].to_numpy())
        if constant:
            lines.append(
                f"warning: the {title} answers {constant!r} for at least {CONSTANT_SHARE:.0%} "
                f"of the sector's test samples: its consistency is that of a constant answer, "
                "not of co-movement it learned"
            )
    return "\n".join(lines)
