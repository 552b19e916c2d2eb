"""The eight technical indicators of table 5.1 and the two feature sets of §5.3.

=========== ================================ ==================== =================
category    indicator                        column               ta (defaults)
=========== ================================ ==================== =================
momentum    Awesome Oscillator               ``ao``               (5, 34)
momentum    Money Flow Index                 ``mfi``              14
volume      Chaikin Money Flow               ``cmf``              20
volume      on-balance volume mean           ``obv_mean``         written here, 10
volatility  Bollinger upper / lower band     ``bb_high/bb_low``   (20, 2)
trend       Average Directional Index        ``adx``              14
trend       MACD line                        ``macd``             (12, 26)
=========== ================================ ==================== =================

They are computed with the ``ta`` package's defaults (§5.3: "all hyperparameters are using
package's default settings"), per symbol and, for intraday bars, per trading day, so that no
indicator mixes two days; for daily bars over each symbol's whole series. ``ta`` (≥ 0.4.5)
dropped the on-balance volume mean, so it is written here: the 10-bar rolling mean of the
signed volume (+v on an up close, −v on a down close, 0 when unchanged). ``ta``'s ADX returns
0, not NaN, for its first 2·14 − 1 bars; those are treated as missing. The first
:data:`WARMUP` bars of each day (symbol) leave some indicator undefined and are dropped.

Rolling-window indicators are computed for all days of a symbol at once, with one NaN row
between consecutive days so that no window reaches into the day before; the two recursive
ones (ADX, MACD) are computed day by day.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.errors import ConfigError, DataError, DependencyError

__all__ = [
    "FEATURE_SETS",
    "INDICATORS",
    "WARMUP",
    "Features",
    "compute_indicators",
    "feature_frame",
    "market_columns",
    "obv_mean",
]

AO_FAST, AO_SLOW = 5, 34
MFI_WINDOW = 14
CMF_WINDOW = 20
OBV_WINDOW = 10
BB_WINDOW, BB_DEV = 20, 2
ADX_WINDOW = 14
MACD_FAST, MACD_SLOW = 12, 26
INDICATORS = ("ao", "mfi", "cmf", "obv_mean", "bb_high", "bb_low", "adx", "macd")
FEATURE_SETS = ("market", "indicator")
_ADX_ZEROS = 2 * ADX_WINDOW - 1
WARMUP = max(
    AO_SLOW - 1,
    MFI_WINDOW - 1,
    CMF_WINDOW - 1,
    OBV_WINDOW - 1,
    BB_WINDOW - 1,
    _ADX_ZEROS,
    MACD_SLOW - 1,
)
"""Leading bars of each day (symbol) on which some indicator is undefined: 33 (AO's 34)."""
_INDICATOR_NEEDS = ("high", "low", "close", "volume")
# Undefined values after the warm-up: MFI and CMF are 0 / 0 over a stretch without volume
# or price change; their neutral values say "no money flow".
_NEUTRAL = {"mfi": 50.0, "cmf": 0.0}


def _ta():
    try:
        import ta
    except ImportError:
        raise DependencyError(
            "the indicator feature set needs the ta package: pip install 'seqpgm[market]'"
        ) from None
    return ta


@dataclass(frozen=True)
class Features:
    """Feature values of every bar, and which bars are past the warm-up.

    Attributes
    ----------
    values : ndarray of float64, shape (n, F)
        Unscaled; NaN only in rows where ``keep`` is False.
    names : tuple of str, shape (F,)
    keep : ndarray of bool, shape (n,)
    notes : tuple of str
        What was dropped or filled, for the user.
    """

    values: NDArray[np.float64]
    names: tuple[str, ...]
    keep: NDArray[np.bool_]
    notes: tuple[str, ...] = ()


def market_columns(columns: Sequence[str]) -> tuple[str, ...]:
    """The ``market`` feature set for data with ``columns``: driving series present + close."""
    order = ("open", "high", "low", "close", "volume", "amount")
    return tuple(c for c in order if c in columns)


def obv_mean(close: NDArray[np.float64], volume: NDArray[np.float64], window: int = OBV_WINDOW):
    """On-balance volume mean of one series: rolling mean of the signed volume.

    Parameters
    ----------
    close, volume : ndarray, shape (n,)
    window : int
        Rolling window in bars (ta < 0.4.5 used 10).

    Returns
    -------
    ndarray, shape (n,)
        NaN for the first ``window − 1`` bars. The first bar has no previous close and counts
        as unchanged.
    """
    close = np.asarray(close, dtype=np.float64)
    previous = np.concatenate([[np.nan], close[:-1]])
    sign = np.where(close > previous, 1.0, np.where(close < previous, -1.0, 0.0))
    signed = pd.Series(sign * np.asarray(volume, dtype=np.float64))
    return signed.rolling(window, min_periods=window).mean().to_numpy()


def _group_bounds(keys: NDArray[np.int64]) -> NDArray[np.int64]:
    """Start of each run of equal keys, and the end: shape (G + 1,)."""
    change = np.flatnonzero(keys[1:] != keys[:-1]) + 1
    return np.concatenate([[0], change, [keys.size]]).astype(np.int64)


def _separated(bounds: NDArray[np.int64]) -> tuple[NDArray[np.int64], int]:
    """Positions of the rows in a series with one NaN row between consecutive groups."""
    n = int(bounds[-1])
    group = np.repeat(np.arange(bounds.size - 1), np.diff(bounds))
    return np.arange(n) + group, n + bounds.size - 2


def _rolling_indicators(frame: pd.DataFrame, bounds: NDArray[np.int64]) -> dict[str, NDArray]:
    """AO, MFI, CMF, OBV mean and Bollinger bands of all groups in one pass each."""
    ta = _ta()
    where, length = _separated(bounds)

    def spread(column: str) -> pd.Series:
        padded = np.full(length, np.nan)
        padded[where] = frame[column].to_numpy(dtype=np.float64)
        return pd.Series(padded)

    high, low, close, volume = (spread(c) for c in ("high", "low", "close", "volume"))
    bands = ta.volatility.BollingerBands(close, window=BB_WINDOW, window_dev=BB_DEV)
    # A separator's NaN volume makes every OBV window that reaches it NaN, and its NaN close
    # makes the next day's first bar count as unchanged, as it would alone.
    signed = obv_mean(close.to_numpy(), volume.to_numpy())
    out = {
        "ao": ta.momentum.AwesomeOscillatorIndicator(
            high, low, window1=AO_FAST, window2=AO_SLOW
        ).awesome_oscillator(),
        "mfi": ta.volume.MFIIndicator(
            high, low, close, volume, window=MFI_WINDOW
        ).money_flow_index(),
        "cmf": ta.volume.ChaikinMoneyFlowIndicator(
            high, low, close, volume, window=CMF_WINDOW
        ).chaikin_money_flow(),
        "obv_mean": pd.Series(signed),
        "bb_high": bands.bollinger_hband(),
        "bb_low": bands.bollinger_lband(),
    }
    return {name: series.to_numpy(dtype=np.float64)[where] for name, series in out.items()}


def _recursive_indicators(frame: pd.DataFrame, bounds: NDArray[np.int64]) -> dict[str, NDArray]:
    """ADX and MACD, one group at a time (their recursions would run across separators)."""
    ta = _ta()
    n = int(bounds[-1])
    adx = np.full(n, np.nan)
    macd = np.full(n, np.nan)
    high, low, close = (frame[c].to_numpy(dtype=np.float64) for c in ("high", "low", "close"))
    for start, stop in itertools.pairwise(bounds):
        if stop - start <= WARMUP:
            continue  # all warm-up; ta's ADX also needs more than 2·14 bars
        part = slice(start, stop)
        c = pd.Series(close[part])
        values = ta.trend.ADXIndicator(
            pd.Series(high[part]), pd.Series(low[part]), c, window=ADX_WINDOW
        ).adx()
        adx[part] = values.to_numpy(dtype=np.float64)
        adx[start : start + _ADX_ZEROS] = np.nan  # ta's warm-up zeros are not values
        macd[part] = (
            ta.trend.MACD(c, window_slow=MACD_SLOW, window_fast=MACD_FAST)
            .macd()
            .to_numpy(dtype=np.float64)
        )
    return {"adx": adx, "macd": macd}


def _symbol_codes(frame: pd.DataFrame) -> NDArray[np.int64]:
    return pd.factorize(frame["symbol"], sort=False)[0].astype(np.int64)


def _group_keys(frame: pd.DataFrame, frequency: str) -> NDArray[np.int64]:
    codes = _symbol_codes(frame)
    if frequency != "intraday" or codes.size == 0:
        return codes
    day = frame["timestamp"].to_numpy().astype("datetime64[D]").astype(np.int64)
    return codes * (day.max() - day.min() + 1) + (day - day.min())


def compute_indicators(frame: pd.DataFrame, frequency: str) -> pd.DataFrame:
    """The eight indicators of table 5.1 for every bar.

    Parameters
    ----------
    frame : DataFrame
        ``symbol``, ``timestamp``, ``high``, ``low``, ``close``, ``volume``, sorted by symbol
        then time (as :class:`~seqpgm.market.Bars` holds them).
    frequency : {'intraday', 'daily'}
        Intraday bars restart every indicator each trading day.

    Returns
    -------
    DataFrame, shape (n, 8)
        Columns :data:`INDICATORS`, the index of ``frame``; NaN where undefined (warm-up).
    """
    bounds = _group_bounds(_group_keys(frame, frequency))
    values = {name: np.full(len(frame), np.nan) for name in INDICATORS}
    # One symbol at a time: pandas' running window sums carry round-off from row to row, and
    # a symbol must not inherit any from another symbol's later bars (bit-exact causality).
    symbols = _group_bounds(_symbol_codes(frame))
    for start, stop in itertools.pairwise(symbols):
        inside = bounds[(bounds >= start) & (bounds <= stop)] - start
        part = frame.iloc[start:stop]
        computed = _rolling_indicators(part, inside) | _recursive_indicators(part, inside)
        for name in INDICATORS:
            values[name][start:stop] = computed[name]
    return pd.DataFrame(values, index=frame.index)


def feature_frame(
    frame: pd.DataFrame, feature_set: str, frequency: str, source: str = "the data"
) -> Features:
    """Feature values of the ``market`` or ``indicator`` set (§5.3) for every bar.

    Parameters
    ----------
    frame : DataFrame
        Bars sorted by symbol then time (see :class:`~seqpgm.market.Bars`).
    feature_set : {'market', 'indicator'}
        ``market``: whichever of open, high, low, volume, amount the data has, and the close
        (the thesis' 5 driving series + target). ``indicator``: those and :data:`INDICATORS`.
    frequency : {'intraday', 'daily'}
    source : str
        Named in error messages.

    Raises
    ------
    ConfigError
        For an unknown feature set.
    DataError
        When ``indicator`` is asked for and high, low or volume is missing.
    """
    if feature_set not in FEATURE_SETS:
        raise ConfigError(f"features must be one of {', '.join(FEATURE_SETS)}; got {feature_set!r}")
    names = market_columns(frame.columns)
    values = frame[list(names)].to_numpy(dtype=np.float64)
    if feature_set == "market":
        return Features(values, names, np.ones(len(frame), dtype=bool))
    missing = [c for c in _INDICATOR_NEEDS if c not in frame.columns]
    if missing:
        raise DataError(
            f"the indicator feature set needs columns {', '.join(_INDICATOR_NEEDS)}; "
            f"{source} has no {' and no '.join(missing)}"
        )
    table = compute_indicators(frame, frequency)
    keys = _group_keys(frame, frequency)
    bounds = _group_bounds(keys)
    position = np.arange(len(frame)) - np.repeat(bounds[:-1], np.diff(bounds))
    keep = position >= WARMUP
    notes = []
    short = int((np.diff(bounds) <= WARMUP).sum())
    unit = "trading day of each symbol" if frequency == "intraday" else "symbol"
    notes.append(
        f"indicators: dropped the first {WARMUP} bars (warm-up) of each {unit}, "
        f"{int((~keep).sum()):,} bars in all"
        + (f"; {short} had no more bars than that and give no samples" if short else "")
    )
    for name, neutral in _NEUTRAL.items():
        undefined = keep & ~np.isfinite(table[name].to_numpy())
        if undefined.any():
            table.loc[undefined, name] = neutral
            notes.append(
                f"indicators: {name} undefined (no volume or price change over its window) on "
                f"{int(undefined.sum()):,} bar(s), set to its neutral value {neutral:g}"
            )
    values = np.hstack([values, table.to_numpy(dtype=np.float64)])
    return Features(values, (*names, *INDICATORS), keep, tuple(notes))
