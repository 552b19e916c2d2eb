"""The test metrics of a run: predictions, table 5.2's pooled metrics, baselines, the summary.

:func:`_score` writes ``predictions.parquet`` and returns what ``metrics.json`` holds, for a
network alone, the two-stage models (with ``without_mrf``) and the end-to-end stage (with
``without_e2e``); :func:`_summary` gives the lines printed after training and evaluation.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from torch import nn

from seqpgm._util.io import atomic_write
from seqpgm.errors import DataError
from seqpgm.market.data import LABELS, SPLITS, MarketDataset, Sectors
from seqpgm.market.metrics import baselines, binary_metrics, constant_prediction, grouped_metrics
from seqpgm.market.windows import _softmax, predict_logits

if TYPE_CHECKING:
    from seqpgm.market.stage2 import MRFStage
    from seqpgm.market.train_config import TrainConfig

__all__: list[str] = []

_TABLE_METRICS = ("accuracy", "precision", "recall", "f1")


def _score(
    model: nn.Module,
    dataset: MarketDataset,
    config: TrainConfig,
    split: str,
    out: Path,
    sectors: Sectors | None,
    train_labels: dict[str, int],
    mrf: MRFStage | None = None,
    two_stage: MRFStage | None = None,
) -> dict[str, Any]:
    """Predict ``split``, write predictions.parquet into ``out``, return the metrics.

    ``train_labels`` (class → training samples) gives the majority-class baseline. With
    ``mrf`` (stage 2 on the same samples) the metrics are the MRF's, the network's alone
    under ``without_mrf``, and predictions.parquet gains ``pred_mrf`` and ``unary_diff_mrf``.
    With ``two_stage`` too (``mrf`` is then the end-to-end stage's), the two-stage model's
    metrics are under ``without_e2e``, ``without_mrf`` is stage 1's network alone, and
    predictions.parquet gains ``pred_two_stage``.
    """
    samples = dataset.indices(split)
    if samples.size == 0:
        raise DataError(f"the {split} split of the data holds no samples")
    network_stage = two_stage if two_stage is not None else mrf
    if network_stage is not None:
        logits = network_stage.logits
    else:
        logits = predict_logits(model, dataset, samples)
    probs = _softmax(logits)
    pred_class = probs.argmax(1)
    label3 = dataset.label3[samples]
    label_up = label3 == 2
    network_up = pred_class == config.up_class
    pred_up = network_up if mrf is None else mrf.pred_up.astype(bool)
    codes = dataset.sample_symbols(samples)
    symbols = np.asarray(dataset.symbols, dtype=object)
    table = pd.DataFrame(
        {
            "symbol": symbols[codes].astype(str),
            "timestamp": dataset.target_times(samples),
            "window_end": dataset.timestamps[dataset.ends[samples]],
            "split": split if split != "all" else np.asarray(SPLITS)[dataset.split[samples]],
            "label3": np.asarray(LABELS)[label3],
            "label": label_up.astype(np.int8),
            "pred": network_up.astype(np.int8),
            "prob_up": probs[:, config.up_class],
        }
    )
    if config.n_classes == 3:
        table["pred3"] = np.asarray(LABELS)[pred_class]
        table["prob_down"], table["prob_flat"] = probs[:, 0], probs[:, 1]
    if mrf is not None:
        table["pred_mrf"] = mrf.pred_up
        table["unary_diff_mrf"] = mrf.unary_diff
    if two_stage is not None:
        table["pred_two_stage"] = two_stage.pred_up
    atomic_write(out / "predictions.parquet", lambda tmp: table.to_parquet(tmp, index=False))
    metrics: dict[str, Any] = {"split": split, **binary_metrics(label_up, pred_up)}
    network: dict[str, Any] = metrics if mrf is None else binary_metrics(label_up, network_up)
    if config.n_classes == 3:
        network["accuracy_3class"] = float((pred_class == label3).mean())
    if mrf is not None:
        metrics["without_mrf"] = network
        metrics["mrf_gain"] = {k: metrics[k] - network[k] for k in _TABLE_METRICS}
        metrics["mrf"] = mrf.report
    if two_stage is not None:
        before = binary_metrics(label_up, two_stage.pred_up.astype(bool))
        metrics["without_e2e"] = before
        metrics["e2e_gain"] = {k: metrics[k] - before[k] for k in _TABLE_METRICS}
    metrics["model"] = config.model
    metrics["features"] = config.features
    majority = max(train_labels, key=train_labels.get) if train_labels else "not up"
    metrics["baselines"] = baselines(label_up, majority == "up")
    metrics["baselines"]["majority"]["class"] = majority
    metrics["constant_prediction"] = constant_prediction(pred_up)
    metrics["per_symbol"] = grouped_metrics(label_up, pred_up, codes, dataset.symbols)
    if sectors is not None:
        metrics["per_sector"] = _sector_metrics(label_up, pred_up, codes, dataset, sectors)
    return metrics


def _sector_metrics(
    label_up: np.ndarray,
    pred_up: np.ndarray,
    codes: np.ndarray,
    dataset: MarketDataset,
    sectors: Sectors,
) -> dict[str, dict[str, float | int]]:
    lookup = {s: i for i, s in enumerate(dataset.symbols)}
    out = {}
    for name, members in zip(sectors.names, sectors.members, strict=True):
        chosen = np.isin(codes, [lookup[s] for s in members if s in lookup])
        if chosen.any():
            out[name] = binary_metrics(label_up[chosen], pred_up[chosen])
    return out


def _summary(metrics: dict[str, Any]) -> list[str]:
    """The lines printed after training and evaluation: the model, its baselines, a warning."""
    lines = [
        f"{metrics['split']}: accuracy {metrics['accuracy']:.2%}, precision "
        f"{metrics['precision']:.2%}, recall {metrics['recall']:.2%}, F1 {metrics['f1']:.2%} "
        f"over {metrics['n']:,} samples (up {metrics['up_rate']:.1%}, predicted up "
        f"{metrics['predicted_up_rate']:.1%})"
    ]
    if "without_mrf" in metrics:
        alone, gain = metrics["without_mrf"], metrics["mrf_gain"]
        lines[0] += " with the MRF"
        lines.append(
            f"{metrics['split']}: accuracy {alone['accuracy']:.2%}, precision "
            f"{alone['precision']:.2%}, recall {alone['recall']:.2%}, F1 {alone['f1']:.2%} "
            f"without it (stage 1 alone); the MRF's gain: "
            + ", ".join(f"{k} {100 * gain[k]:+.2f} points" for k in _TABLE_METRICS)
        )
    if "without_e2e" in metrics:
        before, gain = metrics["without_e2e"], metrics["e2e_gain"]
        lines.append(
            f"{metrics['split']}: accuracy {before['accuracy']:.2%}, F1 {before['f1']:.2%} "
            "before the end-to-end stage (two-stage); its gain: "
            + ", ".join(f"{k} {100 * gain[k]:+.2f} points" for k in _TABLE_METRICS)
        )
    if "baselines" in metrics:
        majority, up = metrics["baselines"]["majority"], metrics["baselines"]["always_up"]
        named = repr(majority["class"])
        if majority["class"] != majority["predicts"]:
            named += f", so {majority['predicts']!r}"
        lines.append(
            f"baselines: the training samples' majority class ({named}) accuracy "
            f"{majority['accuracy']:.2%}; always 'up' accuracy {up['accuracy']:.2%}, "
            f"F1 {up['f1']:.2%}"
        )
    if metrics.get("constant_prediction"):
        lines.append(
            f"warning: the model predicts {metrics['constant_prediction']!r} for every one of "
            f"the {metrics['n']:,} {metrics['split']} samples: it has learned no more than a "
            "constant (see docs/deviations.md on DARNN and daily prices)"
        )
    return lines
