"""Accuracy, precision, recall and F1 with 'up' as the positive class (table 5.2).

§5.4: the four metrics "are calculated by collecting all predicted labels of constituent
stocks in each CSI index", i.e. pooled over all symbols; they are also given per symbol and per
sector here. Precision (recall) is 0 when nothing is predicted (labelled) up.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import InputError

__all__ = [
    "baselines",
    "binary_metrics",
    "constant_prediction",
    "format_table",
    "grouped_metrics",
]


def _from_counts(tp: NDArray, fp: NDArray, fn: NDArray, n: NDArray) -> dict[str, NDArray]:
    """Scores from the counts of true / false positives, false negatives and samples."""
    with np.errstate(invalid="ignore"):  # 0 / 0 where nothing is predicted (labelled) up
        precision = np.where(tp + fp > 0, tp / (tp + fp), 0.0)
        recall = np.where(tp + fn > 0, tp / (tp + fn), 0.0)
        f1 = np.where(precision + recall > 0, 2 * precision * recall / (precision + recall), 0.0)
    tn = n - tp - fp - fn
    accuracy = (tp + tn) / np.maximum(n, 1)  # 0 without samples
    return {"accuracy": accuracy, "precision": precision, "recall": recall, "f1": f1}


def _check(label_up: ArrayLike, pred_up: ArrayLike) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    truth = np.asarray(label_up)
    pred = np.asarray(pred_up)
    if truth.shape != pred.shape or truth.ndim != 1:
        raise InputError(
            f"labels and predictions must be 1-D of the same length, got {truth.shape} and "
            f"{pred.shape}"
        )
    return truth.astype(bool), pred.astype(bool)


def binary_metrics(label_up: ArrayLike, pred_up: ArrayLike) -> dict[str, float | int]:
    """Pooled metrics of binary up / not-up predictions.

    Parameters
    ----------
    label_up, pred_up : array_like of bool or {0, 1}, shape (N,)

    Returns
    -------
    dict
        ``accuracy, precision, recall, f1`` (fractions in [0, 1]), ``n`` (samples), ``up_rate``
        (share labelled up) and ``predicted_up_rate``.
    """
    truth, pred = _check(label_up, pred_up)
    tp = np.array([float(np.sum(truth & pred))])
    fp = np.array([float(np.sum(~truth & pred))])
    fn = np.array([float(np.sum(truth & ~pred))])
    n = np.array([float(truth.size)])
    scores = {k: float(v[0]) for k, v in _from_counts(tp, fp, fn, n).items()}
    return {
        **scores,
        "n": int(truth.size),
        "up_rate": float(truth.mean()) if truth.size else 0.0,
        "predicted_up_rate": float(pred.mean()) if pred.size else 0.0,
    }


def grouped_metrics(
    label_up: ArrayLike, pred_up: ArrayLike, group: ArrayLike, names: Sequence[str]
) -> dict[str, dict[str, float | int]]:
    """:func:`binary_metrics` per group, in one vectorised pass.

    Parameters
    ----------
    label_up, pred_up : array_like, shape (N,)
    group : array_like of int, shape (N,)
        Index into ``names`` of each sample.
    names : sequence of str, shape (G,)

    Returns
    -------
    dict
        ``names[g]`` → metrics, for the groups that have samples.
    """
    truth, pred = _check(label_up, pred_up)
    code = np.asarray(group, dtype=np.int64)
    size = len(names)

    def count(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
        return np.bincount(code[mask], minlength=size)

    n = count(np.ones_like(truth))
    scores = _from_counts(count(truth & pred), count(~truth & pred), count(truth & ~pred), n)
    up = count(truth)
    predicted = count(pred)
    out = {}
    for g in np.flatnonzero(n):
        out[str(names[g])] = {
            **{k: float(v[g]) for k, v in scores.items()},
            "n": int(n[g]),
            "up_rate": float(up[g] / n[g]),
            "predicted_up_rate": float(predicted[g] / n[g]),
        }
    return out


def baselines(label_up: ArrayLike, majority_up: bool) -> dict[str, dict[str, float | int | str]]:
    """Metrics of the two constant predictors a model has to beat.

    Parameters
    ----------
    label_up : array_like of bool or {0, 1}, shape (N,)
    majority_up : bool
        Whether the majority class of the *training* samples is 'up' (the majority-class
        predictor says that class for every sample; it never sees the labels it is scored on).

    Returns
    -------
    dict
        ``majority`` (with ``predicts``: ``'up'`` or ``'not up'``) and ``always_up``, each the
        :func:`binary_metrics` of predicting that constant.
    """
    shape = np.shape(label_up)
    return {
        "majority": {
            "predicts": "up" if majority_up else "not up",
            **binary_metrics(label_up, np.full(shape, bool(majority_up))),
        },
        "always_up": binary_metrics(label_up, np.full(shape, True)),
    }


def constant_prediction(pred_up: ArrayLike) -> str | None:
    """``'up'`` or ``'not up'`` when every prediction is that one class, else None.

    A model that answers one class for every sample has learned nothing about the samples,
    whatever its accuracy; training and evaluation flag it.
    """
    pred = np.asarray(pred_up)
    if pred.size == 0 or (pred.any() and not pred.all()):
        return None
    return "up" if pred[0] else "not up"


def format_table(groups: dict[str, dict[str, float | int]], name: str = "symbol") -> str:
    """Per-group metrics as a fixed-width text table, one row per group (percentages).

    Parameters
    ----------
    groups : dict
        ``name → metrics`` as :func:`grouped_metrics` returns them.
    name : str
        Header of the first column.
    """
    width = max([len(name), *(len(g) for g in groups)])
    head = (
        f"{name:<{width}}  {'n':>8}  {'accuracy':>8}  {'precision':>9}  {'recall':>6}  "
        f"{'F1':>6}  {'up':>6}  {'pred up':>7}"
    )
    rows = [head]
    for group, m in groups.items():
        rows.append(
            f"{group:<{width}}  {m['n']:>8,}  {m['accuracy']:>8.2%}  {m['precision']:>9.2%}  "
            f"{m['recall']:>6.1%}  {m['f1']:>6.1%}  {m['up_rate']:>6.1%}  "
            f"{m['predicted_up_rate']:>7.1%}"
        )
    return "\n".join(rows)
