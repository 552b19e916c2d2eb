"""Bar files → validated bars → samples (windows, labels, splits, scaling) and panels (§5.3).

reading
    :func:`read_bars`: CSV / Parquet files (one long file, a directory of them, or one file
    per symbol named after it), column aliases, strict parsing; time zones
    (:mod:`.timezones`) and adjusted prices.
validation
    :func:`validate_bars`: every problem that keeps the data from being used as is.
loading
    :func:`load_bars`: a :class:`LoadPolicy` per problem, and what it changed.
samples
    :func:`make_dataset`: a :class:`MarketDataset` of windows, labels, a split by days and
    per-symbol scaling (:class:`Scaler`) fitted on the training days.
targets
    :func:`regression_targets`: MMPL's next close and rolling std of the close per sample,
    z-scored with training-sample statistics (:class:`TargetScaler`).
panel
    :func:`make_panel` (steps × symbols, for the MRF) and :func:`read_sectors`.
"""

from __future__ import annotations

from seqpgm.market.data.loading import Bars, LoadPolicy, load_bars
from seqpgm.market.data.panel import Panel, Sectors, make_panel, read_sectors
from seqpgm.market.data.reading import COLUMNS, DRIVING, NUMERIC, PRICES, REQUIRED, read_bars
from seqpgm.market.data.samples import (
    LABELS,
    SPLITS,
    MarketDataset,
    Scaler,
    label_warnings,
    make_dataset,
    shift_warnings,
    split_days,
)
from seqpgm.market.data.targets import (
    TARGETS,
    VOLATILITY_WINDOW,
    RegressionTargets,
    TargetScaler,
    regression_targets,
)
from seqpgm.market.data.timezones import check_zone
from seqpgm.market.data.validation import Problem, ValidationReport, validate_bars

__all__ = [
    "COLUMNS",
    "DRIVING",
    "LABELS",
    "NUMERIC",
    "PRICES",
    "REQUIRED",
    "SPLITS",
    "TARGETS",
    "VOLATILITY_WINDOW",
    "Bars",
    "LoadPolicy",
    "MarketDataset",
    "Panel",
    "Problem",
    "RegressionTargets",
    "Scaler",
    "Sectors",
    "TargetScaler",
    "ValidationReport",
    "check_zone",
    "label_warnings",
    "load_bars",
    "make_dataset",
    "make_panel",
    "read_bars",
    "read_sectors",
    "regression_targets",
    "shift_warnings",
    "split_days",
    "validate_bars",
]
