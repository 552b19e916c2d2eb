"""Tests of seqpgm.market, and the small helpers they share."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from seqpgm.market.synthetic import synthesize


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
