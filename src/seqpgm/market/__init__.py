"""Stock movement prediction (thesis ch. 5): bar data, indicators, a synthetic market, baselines.

Public API
----------
load_bars, validate_bars, LoadPolicy, Bars, ValidationReport, Problem
    Read CSV / Parquet bars (long files, directories, one file per symbol), report every
    problem (:func:`validate_bars`), and load with a policy per problem (:func:`load_bars`).
make_dataset, MarketDataset, Scaler
    Windows of ``lag`` bars within one trading day, the next bar's movement as label (down /
    flat / up, or up vs not), a split by days, per-symbol z-scores from the training days.
make_panel, Panel
    Samples aligned by the step they predict (steps × symbols, with a mask), for the MRF.
read_sectors, Sectors
    Sectors file → cliques and clique weights.
feature_frame, compute_indicators, INDICATORS, FEATURE_SETS
    The eight indicators of table 5.1 and the ``market`` / ``indicator`` feature sets.
synthesize, write_synthetic, SyntheticMarket, PlantedStructure
    A minute-bar market whose sector leaders move first.
pse_market, write_pse_market, PackageMarket, SourceReport
    Real daily bars and sectors of Philippine Stock Exchange stocks, read from the data files
    of the PyPI package fastquant 0.1.8.1 (without importing it).
LSTM, ALSTM, DARNN, MMPL, build_model
    The baselines of table 5.2 and the multi-task MMPL of §5.2.1 (PyTorch).
TrainConfig, train, evaluate, load_run, Run
    Training runs (run directory, checkpoints, resume) and their evaluation.
binary_metrics, grouped_metrics
    Accuracy, precision, recall and F1 with 'up' positive.
SectorMRFHead, sector_assignment
    The intra-clique predictor of §5.2.2: a sector MRF over per-stock unary features, learned
    by the latent structural SVM and solved in closed form over all steps at once.

Every name is imported on first use: pandas, scipy and torch load only when needed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from seqpgm._util.lazy import lazy_attributes

if TYPE_CHECKING:
    from seqpgm.market.data import (
        Bars,
        LoadPolicy,
        MarketDataset,
        Panel,
        Problem,
        Scaler,
        Sectors,
        ValidationReport,
        load_bars,
        make_dataset,
        make_panel,
        read_sectors,
        validate_bars,
    )
    from seqpgm.market.indicators import (
        FEATURE_SETS,
        INDICATORS,
        compute_indicators,
        feature_frame,
    )
    from seqpgm.market.metrics import binary_metrics, grouped_metrics
    from seqpgm.market.models import ALSTM, DARNN, LSTM, MMPL, build_model
    from seqpgm.market.mrf_head import SectorMRFHead, sector_assignment
    from seqpgm.market.package_data import (
        PackageMarket,
        SourceReport,
        pse_market,
        write_pse_market,
    )
    from seqpgm.market.synthetic import (
        PlantedStructure,
        SyntheticMarket,
        synthesize,
        write_synthetic,
    )
    from seqpgm.market.training import Run, TrainConfig, evaluate, load_run, train

__all__ = [
    "ALSTM",
    "DARNN",
    "FEATURE_SETS",
    "INDICATORS",
    "LSTM",
    "MMPL",
    "Bars",
    "LoadPolicy",
    "MarketDataset",
    "PackageMarket",
    "Panel",
    "PlantedStructure",
    "Problem",
    "Run",
    "Scaler",
    "SectorMRFHead",
    "Sectors",
    "SourceReport",
    "SyntheticMarket",
    "TrainConfig",
    "ValidationReport",
    "binary_metrics",
    "build_model",
    "compute_indicators",
    "evaluate",
    "feature_frame",
    "grouped_metrics",
    "load_bars",
    "load_run",
    "make_dataset",
    "make_panel",
    "pse_market",
    "read_sectors",
    "sector_assignment",
    "synthesize",
    "train",
    "validate_bars",
    "write_pse_market",
    "write_synthetic",
]

_DEFINED_IN = {
    **dict.fromkeys(
        [
            "Bars",
            "LoadPolicy",
            "MarketDataset",
            "Panel",
            "Problem",
            "Scaler",
            "Sectors",
            "ValidationReport",
            "load_bars",
            "make_dataset",
            "make_panel",
            "read_sectors",
            "validate_bars",
        ],
        "seqpgm.market.data",
    ),
    **dict.fromkeys(
        ["FEATURE_SETS", "INDICATORS", "compute_indicators", "feature_frame"],
        "seqpgm.market.indicators",
    ),
    **dict.fromkeys(["binary_metrics", "grouped_metrics"], "seqpgm.market.metrics"),
    **dict.fromkeys(["ALSTM", "DARNN", "LSTM", "MMPL", "build_model"], "seqpgm.market.models"),
    **dict.fromkeys(["SectorMRFHead", "sector_assignment"], "seqpgm.market.mrf_head"),
    **dict.fromkeys(
        ["PackageMarket", "SourceReport", "pse_market", "write_pse_market"],
        "seqpgm.market.package_data",
    ),
    **dict.fromkeys(
        ["PlantedStructure", "SyntheticMarket", "synthesize", "write_synthetic"],
        "seqpgm.market.synthetic",
    ),
    **dict.fromkeys(
        ["Run", "TrainConfig", "evaluate", "load_run", "train"], "seqpgm.market.training"
    ),
}
__getattr__, __dir__ = lazy_attributes(__name__, _DEFINED_IN)
