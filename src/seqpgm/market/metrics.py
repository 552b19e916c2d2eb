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
    "CONSTANT_SHARE",
    "baselines",
    "best_constant",
    "binary_metrics",
    "constant_class",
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


CONSTANT_SHARE = 0.99
"""A model that gives one class for at least this share of the samples is marked constant."""


def best_constant(up_rate: float) -> str:
    """The constant answer most accurate on samples of which ``up_rate`` are up.

    'up' from an up share of one half on: at exactly one half both answers are equally
    accurate, and 'up' is the one with a non-zero precision, recall and F1.
    """
    return "up" if up_rate >= 0.5 else "not up"


def baselines(
    label_up: ArrayLike, training_majority: str | None = None
) -> dict[str, dict[str, float | int | str]]:
    """Metrics of the two constant predictors a model has to beat.

    Parameters
    ----------
    label_up : array_like of bool or {0, 1}, shape (N,)
        The labels of the samples scored (the test split, usually).
    training_majority : str, optional
        The majority class of the training samples (``'down'``, ``'flat'``, ``'up'`` or
        ``'not up'``), recorded beside the baseline for reference.

    Returns
    -------
    dict
        ``majority``: the best constant answer *on these samples* (their majority class, see
        :func:`best_constant`; ``predicts`` says which), so that no constant predictor can
        beat it; ``always_up``; each the :func:`binary_metrics` of predicting that constant.
        With ``training_majority``, also ``training_majority`` (``class``, ``predicts``, and
        its metrics here): a constant chosen on the training days, which a model's constant
        answer may beat on the test days without having learned anything.
    """
    truth = np.asarray(label_up).astype(bool)
    up_rate = float(truth.mean()) if truth.size else 0.0
    predicts = best_constant(up_rate)
    out: dict[str, dict[str, float | int | str]] = {
        "majority": {
            "predicts": predicts,
            "chosen_on": "the samples scored",
            **binary_metrics(truth, np.full(truth.shape, predicts == "up")),
        },
        "always_up": binary_metrics(truth, np.full(truth.shape, True)),
    }
    if training_majority is not None:
        train_up = training_majority == "up"
        out["training_majority"] = {
            "class": training_majority,
            "predicts": "up" if train_up else "not up",
            **binary_metrics(truth, np.full(truth.shape, train_up)),
        }
    return out


def constant_prediction(pred_up: ArrayLike, share: float = CONSTANT_SHARE) -> str | None:
    """``'up'`` or ``'not up'`` when at least ``share`` of the predictions are that class.

    A model that answers one class for (nearly) every sample has learned nothing about the
    samples, whatever its accuracy: training, evaluation and the tables mark it, and never
    show it as the best model. None for no predictions.
    """
    pred = np.asarray(pred_up).astype(bool)
    if pred.size == 0:
        return None
    return constant_class(float(pred.mean()), share)


def constant_class(predicted_up_rate: float, share: float = CONSTANT_SHARE) -> str | None:
    """:func:`constant_prediction` from the share of samples predicted up."""
    if predicted_up_rate >= share:
        return "up"
    if 1.0 - predicted_up_rate >= share:
        return "not up"
    return None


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
