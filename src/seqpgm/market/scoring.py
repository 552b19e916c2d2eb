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
from seqpgm.market.metrics import (
    CONSTANT_SHARE,
    baselines,
    binary_metrics,
    constant_class,
    grouped_metrics,
)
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
    training_majority = max(train_labels, key=train_labels.get) if train_labels else None
    metrics["baselines"] = baselines(label_up, training_majority)
    # Every level of an MRF model is marked on its own: its network alone may answer one
    # class while the MRF does not, or the other way round.
    for level in (metrics, metrics.get("without_mrf"), metrics.get("without_e2e")):
        if level is not None:
            level["constant_prediction"] = constant_class(level["predicted_up_rate"])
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


def _constant_note(level: dict[str, Any]) -> str:
    """`` (constant 'not up': 100.0% of the samples)`` for a constant level, else ``''``."""
    constant = level.get("constant_prediction")
    if not constant:
        return ""
    share = level["predicted_up_rate"] if constant == "up" else 1 - level["predicted_up_rate"]
    return f" (constant {constant!r}: {share:.1%} of the samples)"


def _gain_line(
    split: str, before: dict[str, Any], after: dict[str, Any], gain: dict[str, float], what: str
) -> str:
    """The gain of ``after`` over ``before``, said plainly when ``after`` is a constant."""
    points = ", ".join(f"{k} {100 * gain[k]:+.2f} points" for k in _TABLE_METRICS)
    constant = after.get("constant_prediction")
    if constant:
        return (
            f"{what}: {points}; but with it the model answers {constant!r} for "
            f"{'all' if after['predicted_up_rate'] in (0.0, 1.0) else 'nearly all'} {split} "
            f"samples: that is the constant answer's score against the network's, not a gain "
            "of the MRF"
        )
    return f"{what}: {points}"


def _summary(metrics: dict[str, Any]) -> list[str]:
    """The lines printed after training and evaluation: the model, its baselines, warnings."""
    split = metrics["split"]
    lines = [
        f"{split}: accuracy {metrics['accuracy']:.2%}, precision "
        f"{metrics['precision']:.2%}, recall {metrics['recall']:.2%}, F1 {metrics['f1']:.2%} "
        f"over {metrics['n']:,} samples (up {metrics['up_rate']:.1%}, predicted up "
        f"{metrics['predicted_up_rate']:.1%}){_constant_note(metrics)}"
    ]
    if "without_mrf" in metrics:
        alone = metrics["without_mrf"]
        lines[0] += " with the MRF"
        lines.append(
            f"{split}: accuracy {alone['accuracy']:.2%}, precision "
            f"{alone['precision']:.2%}, recall {alone['recall']:.2%}, F1 {alone['f1']:.2%} "
            f"without it (stage 1 alone){_constant_note(alone)}; "
            + _gain_line(split, alone, metrics, metrics["mrf_gain"], "the MRF's gain")
        )
    if "without_e2e" in metrics:
        before = metrics["without_e2e"]
        lines.append(
            f"{split}: accuracy {before['accuracy']:.2%}, F1 {before['f1']:.2%} "
            f"before the end-to-end stage (two-stage){_constant_note(before)}; "
            + _gain_line(split, before, metrics, metrics["e2e_gain"], "its gain")
        )
    if "baselines" in metrics:
        majority, up = metrics["baselines"]["majority"], metrics["baselines"]["always_up"]
        line = (
            f"baselines: the best constant answer on these {split} samples, their majority "
            f"{majority['predicts']!r}, accuracy {majority['accuracy']:.2%}; always 'up' "
            f"accuracy {up['accuracy']:.2%}, F1 {up['f1']:.2%}"
        )
        trained = metrics["baselines"].get("training_majority")
        if trained is not None and trained["predicts"] != majority["predicts"]:
            line += (
                f"; the training samples' majority ({trained['class']!r}) is the other "
                f"answer here, accuracy {trained['accuracy']:.2%}"
            )
        lines.append(line)
    if metrics.get("in_sample"):
        lines.append(f"note: in-sample: {metrics['in_sample']}")
    constant = metrics.get("constant_prediction")
    if constant:
        lines.append(
            f"warning: the model predicts {constant!r} for at least {CONSTANT_SHARE:.0%} of "
            f"the {metrics['n']:,} {split} samples: it has learned no more than a constant "
            "(see docs/deviations.md on DARNN and daily prices)"
        )
    return lines
