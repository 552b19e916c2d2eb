"""Tests of seqpgm.market, and the small helpers they share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from seqpgm.market.synthetic import synthesize

QUIET = {"echo": lambda line: None, "progress": False}  # train / evaluate without output


def tiny_bars(
    n_sectors: int = 2, stocks_per_sector: int = 3, days: int = 5, seed: int = 0, **options
) -> pd.DataFrame:
    """A small synthetic market in the input format (symbol, timestamp, OHLCV, amount)."""
    return synthesize(n_sectors, stocks_per_sector, days, seed, **options).bars


def write_bars(frame: pd.DataFrame, path: Path) -> Path:
    """Write ``frame`` as CSV or Parquet, chosen by the suffix of ``path``."""
    if path.suffix == ".csv":
        frame.to_csv(path, index=False)
    else:
        frame.to_parquet(path, index=False)
    return path


def corrupt(frame: pd.DataFrame, kind: str) -> pd.DataFrame:
    """``frame`` (from :func:`tiny_bars`, one sector of three stocks) with one kind of problem."""
    frame = frame.copy()
    if kind == "duplicates":
        return pd.concat([frame, frame.iloc[[10, 11]]], ignore_index=True)
    if kind == "unsorted":
        frame.iloc[[30, 31]] = frame.iloc[[31, 30]].to_numpy()
        return frame
    if kind == "nonfinite":
        frame.loc[[7, 8], "volume"] = [np.nan, np.inf]
    elif kind == "nonpositive":
        frame.loc[12, ["open", "low", "close"]] = [0.0, 0.0, 0.0]
    elif kind == "ohlc":
        frame.loc[5, "high"] = frame.loc[5, "low"] - 0.01
    elif kind == "negative_volume":
        frame.loc[20, "volume"] = -100.0
    elif kind == "gaps":
        frame = frame.drop(index=range(300, 310))
    elif kind == "late_start":
        frame = frame[~((frame["symbol"] == "S0_01") & (frame["timestamp"].dt.day == 5))]
    elif kind == "early_end":
        frame = frame[~((frame["symbol"] == "S0_02") & (frame["timestamp"].dt.day == 7))]
    return frame


# What validation counts for each kind of problem `corrupt` plants.
PROBLEM_COUNTS = {
    "duplicates": 2,
    "unsorted": 1,
    "nonfinite": 2,
    "nonpositive": 1,
    "ohlc": 1,
    "negative_volume": 1,
    "gaps": 10,
    "late_start": 1,
    "early_end": 1,
}
