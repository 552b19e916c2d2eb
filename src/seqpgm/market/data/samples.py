"""Samples of bar data (§5.3): windows, labels, the split by days, per-symbol scaling.

:func:`make_dataset` turns bars into a :class:`MarketDataset`: windows of ``lag`` bars that
never cross a trading day (intraday bars) nor a symbol, the movement of the next bar as the
label, a split by days, and per-symbol z-scores fitted on the training days only. Windows
are gathered per batch from one (rows × features) array, never stored.

No look-ahead: features at a row use that row and earlier rows of the same symbol only (and,
for intraday bars, of the same day); labels use the row after the window; scaling statistics
and everything learned use training-day rows only. ``tests/market/test_lookahead.py`` checks it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.errors import ConfigError, DataError
from seqpgm.market.data.loading import Bars

__all__ = [
    "LABELS",
    "SPLITS",
    "MarketDataset",
    "Scaler",
    "label_warnings",
    "make_dataset",
    "shift_warnings",
    "split_days",
]

LABELS = ("down", "flat", "up")
"""Class codes 0, 1, 2 of the three-class label; the binary label is ``code == 2``."""
SPLITS = ("train", "val", "test")
RARE_CLASS = 0.01
"""A class with a smaller share of the training samples than this is warned about."""


def _check_fraction(value: float, name: str, allow_zero: bool) -> float:
    number = isinstance(value, int | float) and not isinstance(value, bool)
    low_ok = number and (value >= 0.0 if allow_zero else value > 0.0)
    if not (low_ok and value < 1):
        bound = "[0, 1)" if allow_zero else "(0, 1)"
        raise ConfigError(f"{name} must be a number in {bound}, got {value!r}")
    return float(value)


def split_days(
    days: NDArray[np.datetime64], test_fraction: float = 0.2, val_fraction: float = 0.0
) -> NDArray[np.int8]:
    """Split sorted trading days by time: train first, then validation, then test.

    Parameters
    ----------
    days : ndarray of datetime64, shape (D,)
        Distinct trading days, increasing.
    test_fraction : float
        Share of the days, the last ones, kept for testing (thesis: 0.2). At least one day.
    val_fraction : float
        Share of the days just before the test days kept for validation (0: none; else ≥ 1).

    Returns
    -------
    ndarray of int8, shape (D,)
        0 train, 1 validation, 2 test (indices into :data:`SPLITS`).
    """
    test_fraction = _check_fraction(test_fraction, "test_fraction", allow_zero=False)
    val_fraction = _check_fraction(val_fraction, "val_fraction", allow_zero=True)
    n = len(days)
    n_test = max(1, int(np.floor(n * test_fraction + 0.5)))
    n_val = max(1, int(np.floor(n * val_fraction + 0.5))) if val_fraction > 0 else 0
    n_train = n - n_test - n_val
    if n_train < 1:
        raise DataError(
            f"{n} trading day(s) are too few for a test share of {test_fraction} and a "
            f"validation share of {val_fraction}: at least one training day must remain"
        )
    return np.repeat(np.array([0, 1, 2], dtype=np.int8), [n_train, n_val, n_test])


@dataclass(frozen=True)
class Scaler:
    """Per-symbol z-scores (§5.3), fitted on training rows only.

    Attributes
    ----------
    symbols : tuple of str, shape (S,)
    feature_names : tuple of str, shape (F,)
    mean, std : ndarray, shape (S, F)
        Training mean and standard deviation (ddof 0) of each feature of each symbol; a
        constant feature gets std 1. NaN for a symbol without training rows.
    """

    symbols: tuple[str, ...]
    feature_names: tuple[str, ...]
    mean: NDArray[np.float64]
    std: NDArray[np.float64]

    @classmethod
    def fit(
        cls,
        values: NDArray[np.float64],
        symbol_code: NDArray[np.integer],
        use: NDArray[np.bool_],
        symbols: Sequence[str],
        feature_names: Sequence[str],
    ) -> Scaler:
        """Fit on the rows where ``use`` is true.

        Parameters
        ----------
        values : ndarray, shape (n, F)
        symbol_code : ndarray of int, shape (n,)
            Index into ``symbols`` of each row.
        use : ndarray of bool, shape (n,)
            The training rows.
        """
        n_sym, n_feat = len(symbols), values.shape[1]
        code = symbol_code[use]
        rows = values[use]
        count = np.bincount(code, minlength=n_sym)
        mean = np.full((n_sym, n_feat), np.nan)
        var = np.full((n_sym, n_feat), np.nan)
        seen = count > 0
        for j in range(n_feat):  # F is small; bincount is the vectorised grouped sum
            total = np.bincount(code, rows[:, j], minlength=n_sym)
            mean[seen, j] = total[seen] / count[seen]
            deviation = rows[:, j] - mean[code, j]
            var[seen, j] = np.bincount(code, deviation**2, minlength=n_sym)[seen] / count[seen]
        std = np.sqrt(var)
        std[std == 0] = 1.0
        return cls(tuple(symbols), tuple(feature_names), mean, std)

    def transform(
        self,
        values: NDArray[np.float64],
        symbol_code: NDArray[np.integer],
        symbols: Sequence[str],
    ) -> NDArray[np.float32]:
        """Scale ``values`` (n, F); row i belongs to ``symbols[symbol_code[i]]``.

        Returns
        -------
        ndarray of float32, shape (n, F)

        Raises
        ------
        DataError
            For a symbol the scaler has no statistics for.
        """
        fitted = np.isfinite(self.mean).all(axis=1)
        lookup = {s: i for i, s in enumerate(self.symbols) if fitted[i]}
        used, inverse = np.unique(symbol_code, return_inverse=True)
        unknown = [symbols[i] for i in used if symbols[i] not in lookup]
        if unknown:
            raise DataError(
                f"symbol(s) {', '.join(map(str, unknown[:5]))} had no bars in the training days: "
                "the per-symbol scaler has no statistics for them"
            )
        # Rows to the scaler's symbols by name: the data's symbols may be fewer or ordered apart.
        code = np.array([lookup[symbols[i]] for i in used], dtype=np.int64)[inverse]
        return ((values - self.mean[code]) / self.std[code]).astype(np.float32)

    def state(self) -> dict[str, Any]:
        """Plain lists and arrays (checkpoint-safe with ``torch.load(weights_only=True)``)."""
        return {
            "symbols": list(self.symbols),
            "feature_names": list(self.feature_names),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Scaler:
        """Inverse of :meth:`state`."""
        return cls(
            tuple(state["symbols"]),
            tuple(state["feature_names"]),
            np.asarray(state["mean"], dtype=np.float64),
            np.asarray(state["std"], dtype=np.float64),
        )


def _runs(change: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Position of each row inside its run, and the length of that run.

    ``change[i]`` is True where row i starts a new run (``change[0]`` must be True).
    """
    n = change.size
    starts = np.flatnonzero(change)
    run = np.cumsum(change) - 1
    lengths = np.diff(np.append(starts, n))
    return np.arange(n) - starts[run], lengths[run]


@dataclass(frozen=True)
class MarketDataset:
    """Samples of one feature set: windows of ``lag`` bars and the movement of the next bar.

    Sample k uses rows ``ends[k] − lag + 1 … ends[k]`` of :attr:`features` (one symbol, and
    one trading day for intraday bars) and is labelled by the close of row ``ends[k] + 1``
    against that of row ``ends[k]``. Nothing of size samples × lag is stored: :meth:`windows`
    gathers a batch when it is asked for.

    Attributes
    ----------
    features : ndarray of float32, shape (n, F)
        Scaled features of the rows kept (indicator warm-up rows removed).
    feature_names : tuple of str, shape (F,)
    target_index : int
        Column of the close (DARNN's target series).
    symbols : tuple of str, shape (S,)
    symbol_code : ndarray of int32, shape (n,)
        Index into ``symbols`` of each row.
    timestamps : ndarray of datetime64[ns], shape (n,)
    rows : ndarray of int64, shape (n,)
        Each row's index in the :class:`Bars` frame it came from.
    ends : ndarray of int64, shape (N,)
        Last row of each sample's window.
    label3 : ndarray of int8, shape (N,)
        0 down, 1 flat, 2 up (:data:`LABELS`); ``|r| ≤ tolerance`` is flat, r the return.
    split : ndarray of int8, shape (N,)
        0 train, 1 val, 2 test (:data:`SPLITS`), by the day of the bar predicted.
    lag : int
    frequency : str
    scaler : Scaler
    days : ndarray of datetime64[ns], shape (D,)
        Trading days; ``day_split`` gives their split.
    day_split : ndarray of int8, shape (D,)
    notes : tuple of str
        What building the samples left out or filled, one line each.
    """

    features: NDArray[np.float32]
    feature_names: tuple[str, ...]
    target_index: int
    symbols: tuple[str, ...]
    symbol_code: NDArray[np.int32]
    timestamps: NDArray[np.datetime64]
    rows: NDArray[np.int64]
    ends: NDArray[np.int64]
    label3: NDArray[np.int8]
    split: NDArray[np.int8]
    lag: int
    frequency: str
    scaler: Scaler
    days: NDArray[np.datetime64]
    day_split: NDArray[np.int8]
    notes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.ends.size)

    @property
    def binary(self) -> NDArray[np.int8]:
        """Binary label (N,): 1 up, 0 otherwise (§5.3)."""
        return (self.label3 == 2).astype(np.int8)

    def labels(self, kind: str = "three") -> NDArray[np.int8]:
        """``label3`` for ``kind='three'``, :attr:`binary` for ``'binary'``."""
        return self.label3 if kind == "three" else self.binary

    def indices(self, split: str) -> NDArray[np.int64]:
        """Indices of the samples of ``split`` ∈ {'train', 'val', 'test', 'all'}."""
        if split == "all":
            return np.arange(len(self))
        if split not in SPLITS:
            raise ConfigError(f"split must be one of train, val, test, all; got {split!r}")
        return np.flatnonzero(self.split == SPLITS.index(split))

    def windows(self, samples: NDArray[np.integer]) -> NDArray[np.float32]:
        """Gather the windows of ``samples`` (B,): float32 (B, lag, F), a new array."""
        offsets = np.arange(1 - self.lag, 1)
        return self.features[self.ends[np.asarray(samples)][:, None] + offsets]

    def target_times(self, samples: NDArray[np.integer] | None = None) -> NDArray[np.datetime64]:
        """Timestamps of the bars predicted (the row after each window)."""
        ends = self.ends if samples is None else self.ends[np.asarray(samples)]
        return self.timestamps[ends + 1]

    def sample_symbols(self, samples: NDArray[np.integer] | None = None) -> NDArray[np.int32]:
        """Symbol code of each sample."""
        ends = self.ends if samples is None else self.ends[np.asarray(samples)]
        return self.symbol_code[ends]

    def counts(self) -> dict[str, int]:
        """Samples per split."""
        return {name: int((self.split == i).sum()) for i, name in enumerate(SPLITS)}

    def fingerprint(self) -> str:
        """SHA-1 of the features, windows, labels and splits: equal data, equal fingerprint."""
        digest = hashlib.sha1(usedforsecurity=False)
        for array in (self.features, self.ends, self.label3, self.split, self.symbol_code):
            digest.update(np.ascontiguousarray(array).tobytes())
        digest.update("|".join((*self.feature_names, *self.symbols)).encode())
        return digest.hexdigest()


def _labels(close: NDArray[np.float64], ends: NDArray[np.int64], tolerance: float) -> NDArray:
    change = close[ends + 1] / close[ends] - 1.0
    return np.where(change > tolerance, 2, np.where(change < -tolerance, 0, 1)).astype(np.int8)


def make_dataset(
    bars: Bars,
    feature_set: str = "market",
    lag: int = 20,
    tolerance: float = 0.0,
    test_fraction: float = 0.2,
    val_fraction: float = 0.0,
    scaler: Scaler | None = None,
) -> MarketDataset:
    """Features, windows, labels, splits and scaling of bar data (§5.3).

    Parameters
    ----------
    bars : Bars
        From :func:`load_bars`.
    feature_set : {'market', 'indicator'}
        ``market``: the driving series the data has (open, high, low, volume, amount) and
        the close; ``indicator``: those and the eight indicators of table 5.1.
    lag : int
        Window length in bars (thesis: 20).
    tolerance : float
        A relative change of the close within ±tolerance is 'flat' (0: only an unchanged close).
    test_fraction, val_fraction : float
        See :func:`split_days`; the split of a sample is that of the day of the bar it predicts.
    scaler : Scaler, optional
        Statistics to reuse (evaluating a trained model on new data); fitted on the training
        days' rows when omitted.

    Returns
    -------
    MarketDataset

    Raises
    ------
    ConfigError
        For an unknown feature set, a lag < 1, a negative tolerance, or bad fractions.
    DataError
        When the data lacks a column the feature set needs, when no sample can be formed, or
        (with ``scaler``) for features or symbols the scaler was not fitted on.
    """
    from seqpgm.market.indicators import feature_frame

    if isinstance(lag, bool) or not isinstance(lag, int | np.integer) or lag < 1:
        raise ConfigError(f"lag must be a positive integer, got {lag!r}")
    if not isinstance(tolerance, int | float) or not np.isfinite(tolerance) or tolerance < 0:
        raise ConfigError(f"tolerance must be a number ≥ 0, got {tolerance!r}")
    frame = bars.frame
    stamps = frame["timestamp"].to_numpy()
    day_of_row = stamps.astype("datetime64[D]")
    days = np.unique(day_of_row)
    day_split = split_days(days, test_fraction, val_fraction)
    computed = feature_frame(frame, feature_set, bars.frequency, bars.source)
    notes = list(computed.notes)
    if feature_set == "market":
        # The market set is whatever of OHLCV + amount the data have: say what it lacks, so
        # that fewer features are never a silent difference between two datasets.
        absent = [c for c in ("open", "high", "low", "volume", "amount") if c not in frame]
        if absent:
            notes.append(
                f"features: the data have no {', '.join(absent)}, so the market set is "
                f"{', '.join(computed.names)} ({len(computed.names)} of 6 features)"
            )
    # Bars are sorted by symbol: codes in order of appearance index bars.symbols.
    codes = pd.factorize(frame["symbol"].to_numpy())[0].astype(np.int32)
    row_split = day_split[np.searchsorted(days, day_of_row)]
    keep = computed.keep.copy()
    if scaler is None:
        scaler = Scaler.fit(
            computed.values[keep], codes[keep], row_split[keep] == 0, bars.symbols, computed.names
        )
        untrained = np.flatnonzero(~np.isfinite(scaler.mean).all(axis=1))
        if untrained.size:
            # Without training rows there is nothing to scale them by (and nothing was learned).
            lost = keep & np.isin(codes, untrained)
            keep &= ~lost
            notes.append(
                f"{untrained.size} symbol(s) have no bars in the training days, so no scaling "
                f"statistics; their {int(lost.sum()):,} bar(s) are left out: "
                f"{', '.join(bars.symbols[i] for i in untrained[:5])}"
            )
    elif scaler.feature_names != computed.names:
        raise DataError(
            f"{bars.source} gives features {', '.join(computed.names)}, but the model was "
            f"trained on {', '.join(scaler.feature_names)}"
        )
    rows = np.flatnonzero(keep)
    symbol_code, row_split = codes[rows], row_split[rows]
    values = computed.values[rows]
    # Windows never cross a symbol, nor a trading day for intraday bars.
    change = np.ones(rows.size, dtype=bool)
    change[1:] = symbol_code[1:] != symbol_code[:-1]
    if bars.frequency == "intraday":
        day = day_of_row[rows]
        change[1:] |= day[1:] != day[:-1]
    position, length = _runs(change)
    ends = np.flatnonzero((position >= lag - 1) & (position <= length - 2)).astype(np.int64)
    if ends.size == 0:
        raise DataError(
            f"{bars.source}: no window of {lag} bars (plus the bar predicted) fits inside one "
            f"{'trading day' if bars.frequency == 'intraday' else 'symbol'}; use a smaller lag"
        )
    scaled = scaler.transform(values, symbol_code, bars.symbols)
    close = frame["close"].to_numpy()[rows]
    return MarketDataset(
        features=np.ascontiguousarray(scaled),
        feature_names=computed.names,
        target_index=computed.names.index("close"),
        symbols=bars.symbols,
        symbol_code=symbol_code,
        timestamps=stamps[rows],
        rows=rows.astype(np.int64),
        ends=ends,
        label3=_labels(close, ends, float(tolerance)),
        split=row_split[ends + 1].astype(np.int8),
        lag=int(lag),
        frequency=bars.frequency,
        scaler=scaler,
        days=days.astype("datetime64[ns]"),
        day_split=day_split,
        notes=tuple(notes),
    )


def label_warnings(dataset: MarketDataset, kind: str = "three") -> list[str]:
    """A warning for each class with less than :data:`RARE_CLASS` of the training samples.

    Parameters
    ----------
    dataset : MarketDataset
    kind : {'three', 'binary'}
        The labels trained on: down / flat / up, or not up / up.

    Returns
    -------
    list of str
        One line per rare class (empty when every class holds at least 1 %).
    """
    train = dataset.indices("train")
    if train.size == 0:
        return []
    names = LABELS if kind == "three" else ("not up", "up")
    counts = np.bincount(dataset.labels(kind)[train], minlength=len(names))
    share = counts / train.size
    out = []
    for code in np.flatnonzero(share < RARE_CLASS):
        hint = (
            ": a move within ±tolerance is flat, and with tolerance 0 only an unchanged close "
            "is; raise --tolerance (e.g. 1e-4) or train on --labels binary"
            if names[code] == "flat"
            else ": the model sees too few of them to learn the class"
        )
        out.append(
            f"class {names[code]!r} holds {share[code]:.2%} of the {train.size:,} training "
            f"samples ({counts[code]:,}){hint}"
        )
    return out


SHIFT_LIMIT = 1.0
"""Mean scaled value of a feature on the test days beyond which training is warned."""


def shift_warnings(dataset: MarketDataset, limit: float = SHIFT_LIMIT) -> list[str]:
    """A warning when features lie, on the test days, far from where the training days had them.

    Per-symbol z-scores (§5.3) put every feature at mean 0 over the training days. Price
    levels that trend (daily prices over years) sit several training standard deviations
    away on the test days, where the model has to extrapolate: a common cause of a model
    that predicts one class for every test sample (docs/deviations.md).

    Parameters
    ----------
    dataset : MarketDataset
    limit : float
        Largest mean |scaled value| over the test days' rows that is not warned about.

    Returns
    -------
    list of str
        One line naming the features beyond ``limit`` (empty when there are none or there
        are no test days).
    """
    day = dataset.timestamps.astype("datetime64[D]")
    row_split = dataset.day_split[np.searchsorted(dataset.days.astype("datetime64[D]"), day)]
    test = row_split == SPLITS.index("test")
    if not test.any():
        return []
    mean = dataset.features[test].astype(np.float64).mean(axis=0)
    far = np.flatnonzero(np.abs(mean) > limit)
    if far.size == 0:
        return []
    shown = ", ".join(f"{dataset.feature_names[j]} {mean[j]:+.2f}" for j in far[:6])
    more = f" and {far.size - 6} more" if far.size > 6 else ""
    return [
        f"on the test days, {far.size} feature(s) lie on average more than {limit:g} training "
        f"standard deviation(s) from their training mean ({shown}{more}): the levels have moved "
        "out of the range the training days saw (trending daily prices?), so the model "
        "extrapolates there; see docs/deviations.md"
    ]
