"""Metrics with 'up' positive: exact values, zero divisions, groups, baselines, the table."""

import numpy as np
import pytest

from seqpgm.errors import InputError
from seqpgm.market.metrics import (
    baselines,
    binary_metrics,
    constant_prediction,
    format_table,
    grouped_metrics,
)

# tp 2, fp 1, fn 2, tn 3
TRUTH = np.array([1, 1, 1, 0, 0, 0, 0, 1])
PRED = np.array([1, 1, 0, 1, 0, 0, 0, 0])


def test_binary_metrics_by_hand():
    m = binary_metrics(TRUTH, PRED)
    assert m == {
        "accuracy": 5 / 8,
        "precision": 2 / 3,
        "recall": 2 / 4,
        "f1": 2 * (2 / 3) * 0.5 / (2 / 3 + 0.5),
        "n": 8,
        "up_rate": 0.5,
        "predicted_up_rate": 3 / 8,
    }
    assert all(type(m[k]) is float for k in ("accuracy", "precision", "recall", "f1"))
    assert type(m["n"]) is int


def test_metrics_are_not_symmetric_in_up_and_not_up():
    # Swapping the classes changes precision and recall: 'up' is the positive class.
    flipped = binary_metrics(1 - TRUTH, 1 - PRED)
    assert flipped["precision"] == 3 / 5 and flipped["recall"] == 3 / 4
    assert flipped["accuracy"] == 5 / 8
    # Swapping truth and prediction swaps precision and recall.
    swapped = binary_metrics(PRED, TRUTH)
    assert swapped["precision"] == 2 / 4 and swapped["recall"] == 2 / 3


def test_booleans_and_integers_agree():
    assert binary_metrics(TRUTH.astype(bool), PRED.astype(bool)) == binary_metrics(TRUTH, PRED)
    assert binary_metrics(list(TRUTH), list(PRED)) == binary_metrics(TRUTH, PRED)


def test_nothing_predicted_up_gives_zero_not_nan():
    m = binary_metrics([1, 0, 0], [0, 0, 0])
    assert m["precision"] == 0.0 and m["recall"] == 0.0 and m["f1"] == 0.0
    assert m["accuracy"] == 2 / 3 and m["predicted_up_rate"] == 0.0 and m["up_rate"] == 1 / 3


def test_nothing_labelled_up():
    m = binary_metrics([0, 0, 0, 0], [1, 0, 0, 0])
    assert m["precision"] == 0.0 and m["recall"] == 0.0 and m["f1"] == 0.0
    assert m["accuracy"] == 3 / 4 and m["up_rate"] == 0.0 and m["predicted_up_rate"] == 1 / 4


def test_all_right_and_all_wrong():
    right = binary_metrics([1, 0, 1], [1, 0, 1])
    assert right["accuracy"] == right["precision"] == right["recall"] == right["f1"] == 1.0
    wrong = binary_metrics([1, 0, 1], [0, 1, 0])
    assert wrong["accuracy"] == wrong["precision"] == wrong["recall"] == wrong["f1"] == 0.0


def test_precision_without_recall_and_recall_without_precision():
    # Every sample predicted up: recall 1, precision = the up rate.
    m = binary_metrics([1, 0, 0, 0], [1, 1, 1, 1])
    assert m["recall"] == 1.0 and m["precision"] == 0.25 and m["f1"] == 2 * 0.25 / 1.25
    # One of three ups found, no false alarm: precision 1, recall 1/3.
    m = binary_metrics([1, 1, 1, 0], [1, 0, 0, 0])
    assert m["precision"] == 1.0 and m["recall"] == 1 / 3 and m["f1"] == 0.5


def test_empty_input():
    m = binary_metrics([], [])
    assert m == {
        "accuracy": 0.0,
        "precision": 0.0,
        "recall": 0.0,
        "f1": 0.0,
        "n": 0,
        "up_rate": 0.0,
        "predicted_up_rate": 0.0,
    }


@pytest.mark.parametrize(
    ("truth", "pred"), [([1, 0], [1]), ([[1, 0]], [[1, 0]]), (1, 1), ([1], [[1]])]
)
def test_shapes_are_checked(truth, pred):
    with pytest.raises(InputError, match="same length"):
        binary_metrics(truth, pred)
    with pytest.raises(InputError, match="same length"):
        grouped_metrics(truth, pred, [0], ["a"])


def test_grouped_metrics_by_hand():
    truth = [1, 1, 0, 0, 1, 0]
    pred = [1, 0, 0, 1, 1, 1]
    group = [0, 0, 0, 2, 2, 2]
    out = grouped_metrics(truth, pred, group, ["a", "never", "c"])
    assert list(out) == ["a", "c"]  # groups without samples are left out, order kept
    assert out["a"] == {
        "accuracy": 2 / 3,
        "precision": 1.0,
        "recall": 0.5,
        "f1": 2 / 3,
        "n": 3,
        "up_rate": 2 / 3,
        "predicted_up_rate": 1 / 3,
    }
    assert out["c"] == {
        "accuracy": 1 / 3,
        "precision": 1 / 3,
        "recall": 1.0,
        "f1": 0.5,
        "n": 3,
        "up_rate": 1 / 3,
        "predicted_up_rate": 1.0,
    }
    assert type(out["a"]["n"]) is int


def test_grouped_zero_divisions_and_the_last_group():
    out = grouped_metrics([0, 0, 1], [0, 0, 0], [0, 0, 1], ["x", "y"])
    assert out["x"] == {
        "accuracy": 1.0,
        "precision": 0.0,
        "recall": 0.0,
        "f1": 0.0,
        "n": 2,
        "up_rate": 0.0,
        "predicted_up_rate": 0.0,
    }
    assert out["y"]["accuracy"] == 0.0 and out["y"]["recall"] == 0.0 and out["y"]["n"] == 1


def test_grouped_metrics_equal_metrics_of_each_group():
    rng = np.random.default_rng(0)
    truth, pred = rng.integers(0, 2, 300), rng.integers(0, 2, 300)
    group = rng.integers(0, 4, 300)
    names = ["a", "b", "c", "d", "never"]
    out = grouped_metrics(truth, pred, group, names)
    assert set(out) == {"a", "b", "c", "d"}
    for g, name in enumerate(names[:4]):
        assert out[name] == pytest.approx(binary_metrics(truth[group == g], pred[group == g]))


def test_grouped_names_may_be_numbers():
    out = grouped_metrics([1], [1], [0], [600000])
    assert list(out) == ["600000"]


def test_baselines_by_hand():
    truth = np.array([1, 1, 1, 0])
    out = baselines(truth)
    # the best constant answer on these samples: their majority, 'up'
    assert out["majority"] == {
        "predicts": "up", "chosen_on": "the samples scored", **binary_metrics(truth, [1, 1, 1, 1]),
    }  # fmt: skip
    assert out["majority"]["accuracy"] == 0.75
    assert out["always_up"] == binary_metrics(truth, [1, 1, 1, 1])
    assert out["always_up"]["accuracy"] == 0.75 and out["always_up"]["recall"] == 1.0
    assert "training_majority" not in out
    down = baselines(1 - truth, training_majority="up")
    assert down["majority"]["predicts"] == "not up" and down["majority"]["accuracy"] == 0.75
    # the training days' majority is recorded, scored on these samples, but is not the baseline
    assert down["training_majority"] == {
        "class": "up", "predicts": "up", **binary_metrics(1 - truth, [1, 1, 1, 1]),
    }  # fmt: skip
    assert baselines([1, 0])["majority"]["predicts"] == "up"  # a tie: the answer with an F1
    assert baselines([])["always_up"]["n"] == 0


@pytest.mark.parametrize(
    ("pred", "expected"),
    [
        ([1, 1, 1], "up"),
        ([0, 0], "not up"),
        ([True], "up"),
        ([1, 0, 1], None),
        ([0, 1], None),
        ([0] * 99 + [1], "not up"),  # 99 % of the samples one class: constant
        ([1] * 99 + [0], "up"),
        ([0] * 98 + [1] * 2, None),
    ],
)
def test_constant_prediction(pred, expected):
    assert constant_prediction(pred) == expected
    assert constant_prediction([]) is None


def test_format_table():
    out = grouped_metrics([1, 0, 1, 1], [1, 1, 0, 1], [0, 0, 1, 1], ["AAA", "B"])
    lines = format_table(out).splitlines()
    assert lines == [
        "symbol         n  accuracy  precision  recall      F1      up  pred up",
        "AAA            2    50.00%     50.00%  100.0%   66.7%   50.0%   100.0%",
        "B              2    50.00%    100.00%   50.0%   66.7%  100.0%    50.0%",
    ]
    wide = format_table({"a-long-name": out["AAA"]}, name="sector").splitlines()
    assert wide[0].startswith("sector              n  accuracy")
    assert wide[1].startswith("a-long-name         2    50.00%")


@pytest.mark.filterwarnings("error")  # 0 / 0 is caught, not warned about
def test_zero_divisions_raise_no_warning():
    binary_metrics([0, 0], [0, 0])
    grouped_metrics([0, 1], [0, 0], [0, 1], ["a", "b"])


def test_f1_when_precision_and_recall_are_small():
    # tp 1, fp 2, fn 1: precision 1/3, recall 1/2, their sum below 1
    m = binary_metrics([1, 1, 0, 0, 0, 0], [1, 0, 1, 1, 0, 0])
    assert m["precision"] == 1 / 3 and m["recall"] == 0.5
    assert m["f1"] == pytest.approx(0.4)


@pytest.mark.parametrize(("truth", "pred", "accuracy"), [([1], [1], 1.0), ([0], [1], 0.0)])
def test_one_sample(truth, pred, accuracy):
    assert binary_metrics(truth, pred)["accuracy"] == accuracy
    assert grouped_metrics(truth, pred, [0], ["a"])["a"]["accuracy"] == accuracy


def test_group_codes_given_as_floats():
    out = grouped_metrics([1, 0], [1, 1], np.array([0.0, 1.0]), ["a", "b"])
    assert out["a"]["accuracy"] == 1.0 and out["b"]["accuracy"] == 0.0
