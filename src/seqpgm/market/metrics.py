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

__all__ = ["binary_metrics", "grouped_metrics"]


def _from_counts(
    tp: NDArray[np.float64], fp: NDArray[np.float64], fn: NDArray[np.float64], n: NDArray
) -> dict[str, NDArray[np.float64]]:
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(tp + fp > 0, tp / (tp + fp), 0.0)
        recall = np.where(tp + fn > 0, tp / (tp + fn), 0.0)
        f1 = np.where(precision + recall > 0, 2 * precision * recall / (precision + recall), 0.0)
        tn = n - tp - fp - fn
        accuracy = np.where(n > 0, (tp + tn) / np.maximum(n, 1), 0.0)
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

    def count(mask: NDArray[np.bool_]) -> NDArray[np.float64]:
        return np.bincount(code[mask], minlength=size).astype(np.float64)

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
