"""Regression targets of MMPL's low-level tasks (§5.2.1, §5.3), beside the labels.

DARNN_trend regresses the close and DARNN_volat the standard deviation of the close over
M = 10 bars, each for the bar the sample predicts (``ŷ_{t+p} = DARNN(y_1..y_t, x_1..x_t)``
with p = 1, §5.2.1). For sample k, whose window ends at row e = ``ends[k]``:

``trend``
    the close of row e + 1 — the bar whose movement is the label;
``volat``
    the standard deviation (ddof 0) of the closes of rows e − M + 2 … e + 1, the M bars that
    end at the bar predicted, cut at the start of the symbol's run (and, for intraday bars, of
    its trading day), as windows are.

So a target reads nothing later than the bar its label reads, and the windows never see it.
Both are computed from the scaled close of :class:`~seqpgm.market.MarketDataset` (z-scored per
symbol with training-day statistics): that is an affine map of the close per symbol, so the
standard deviation is the raw one divided by the symbol's training std. Each target is then
z-scored per symbol with the mean and std of the *training samples* only
(:class:`TargetScaler`), as the features are (§5.3).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from seqpgm.errors import DataError
from seqpgm.market.data.samples import SPLITS, MarketDataset

__all__ = [
    "TARGETS",
    "VOLATILITY_WINDOW",
    "RegressionTargets",
    "TargetScaler",
    "raw_targets",
    "regression_targets",
]

TARGETS = ("trend", "volat")
"""Columns of the regression targets: the next close, its rolling standard deviation."""
VOLATILITY_WINDOW = 10
"""M of §5.2.1 / §5.3: bars in the rolling standard deviation of the close."""


@dataclass(frozen=True)
class TargetScaler:
    """Per-symbol z-scores of the regression targets, fitted on training samples only.

    Attributes
    ----------
    symbols : tuple of str, shape (S,)
    mean, std : ndarray, shape (S, 2)
        Mean and std (ddof 0) of each raw target over the symbol's training samples. A symbol
        without training samples gets those of all training samples pooled; a constant target
        gets std 1.
    """

    symbols: tuple[str, ...]
    mean: NDArray[np.float64]
    std: NDArray[np.float64]

    @classmethod
    def fit(
        cls,
        raw: NDArray[np.float64],
        symbol_code: NDArray[np.integer],
        train: NDArray[np.bool_],
        symbols: Sequence[str],
    ) -> TargetScaler:
        """Fit on the samples where ``train`` is true.

        Parameters
        ----------
        raw : ndarray, shape (N, 2)
            Raw targets, columns :data:`TARGETS`.
        symbol_code : ndarray of int, shape (N,)
            Index into ``symbols`` of each sample.
        train : ndarray of bool, shape (N,)

        Raises
        ------
        DataError
            When there are no training samples.
        """
        if not train.any():
            raise DataError("no training samples: the regression targets cannot be scaled")
        code, rows = symbol_code[train], raw[train]
        n_sym = len(symbols)
        count = np.bincount(code, minlength=n_sym).astype(np.float64)
        pooled_mean, pooled_std = rows.mean(axis=0), rows.std(axis=0)
        mean = np.tile(pooled_mean, (n_sym, 1))
        std = np.tile(pooled_std, (n_sym, 1))
        seen = count > 0
        for j in range(raw.shape[1]):  # two columns; bincount is the grouped sum
            mean[seen, j] = np.bincount(code, rows[:, j], minlength=n_sym)[seen] / count[seen]
            deviation = rows[:, j] - mean[code, j]
            variance = np.bincount(code, deviation**2, minlength=n_sym)[seen] / count[seen]
            std[seen, j] = np.sqrt(variance)
        std[std == 0] = 1.0
        return cls(tuple(symbols), mean, std)

    def transform(self, raw: NDArray[np.float64], symbol_code: NDArray[np.integer]) -> NDArray:
        """Scaled targets, float32 (N, 2), of samples of the symbols this scaler was fitted on."""
        return ((raw - self.mean[symbol_code]) / self.std[symbol_code]).astype(np.float32)


@dataclass(frozen=True)
class RegressionTargets:
    """The scaled regression targets of every sample of a dataset.

    Attributes
    ----------
    values : ndarray of float32, shape (N, 2)
        Columns :data:`TARGETS`, z-scored per symbol with :attr:`scaler`.
    raw : ndarray of float64, shape (N, 2)
        Before that z-score (in units of the symbol's training close std).
    scaler : TargetScaler
    window : int
        M, bars of the rolling standard deviation.
    """

    values: NDArray[np.float32]
    raw: NDArray[np.float64]
    scaler: TargetScaler
    window: int

    def column(self, name: str) -> NDArray[np.float32]:
        """The scaled target ``name`` ∈ :data:`TARGETS`, shape (N,)."""
        return self.values[:, TARGETS.index(name)]


def _run_starts(dataset: MarketDataset) -> NDArray[np.int64]:
    """First row of each row's run: a symbol, and a trading day for intraday bars."""
    n = dataset.symbol_code.size
    change = np.ones(n, dtype=bool)
    change[1:] = dataset.symbol_code[1:] != dataset.symbol_code[:-1]
    if dataset.frequency == "intraday":
        day = dataset.timestamps.astype("datetime64[D]")
        change[1:] |= day[1:] != day[:-1]
    return np.maximum.accumulate(np.where(change, np.arange(n), 0))


def raw_targets(dataset: MarketDataset, window: int = VOLATILITY_WINDOW) -> NDArray[np.float64]:
    """Unscaled targets (N, 2): the next close and the std of the ``window`` closes ending there.

    Parameters
    ----------
    dataset : MarketDataset
    window : int
        M (§5.3: 10); at least 2.

    Returns
    -------
    ndarray of float64, shape (N, 2)
        Columns :data:`TARGETS`, in the units of the scaled close.
    """
    if isinstance(window, bool) or not isinstance(window, int) or window < 2:
        raise DataError(f"the volatility window must be an integer ≥ 2, got {window!r}")
    close = dataset.features[:, dataset.target_index].astype(np.float64)
    predicted = dataset.ends + 1  # inside the window's run by construction of ``ends``
    rows = predicted[:, None] + np.arange(1 - window, 1)  # (N, M), the last column predicted
    inside = rows >= _run_starts(dataset)[predicted][:, None]
    values = np.where(inside, close[np.where(inside, rows, predicted[:, None])], 0.0)
    count = inside.sum(axis=1)
    mean = values.sum(axis=1) / count
    spread = np.where(inside, values - mean[:, None], 0.0)
    volat = np.sqrt((spread**2).sum(axis=1) / count)
    return np.stack([close[predicted], volat], axis=1)


def regression_targets(
    dataset: MarketDataset,
    window: int = VOLATILITY_WINDOW,
    scaler: TargetScaler | None = None,
) -> RegressionTargets:
    """The regression targets of MMPL's low-level tasks (§5.2.1), z-scored per symbol.

    Parameters
    ----------
    dataset : MarketDataset
    window : int
        M of the rolling standard deviation (§5.3: 10).
    scaler : TargetScaler, optional
        Statistics to reuse; fitted on the training samples of ``dataset`` when omitted.

    Returns
    -------
    RegressionTargets

    Raises
    ------
    DataError
        When ``scaler`` is omitted and the dataset has no training samples, or ``scaler`` was
        fitted on other symbols.
    """
    raw = raw_targets(dataset, window)
    codes = dataset.sample_symbols()
    if scaler is None:
        train = dataset.split == SPLITS.index("train")
        scaler = TargetScaler.fit(raw, codes, train, dataset.symbols)
    elif scaler.symbols != dataset.symbols:
        raise DataError("the target scaler was fitted on other symbols than the dataset's")
    return RegressionTargets(scaler.transform(raw, codes), raw, scaler, int(window))
