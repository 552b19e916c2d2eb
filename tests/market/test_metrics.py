import numpy as np
import pytest

from seqpgm.errors import InputError
from seqpgm.market.metrics import binary_metrics, grouped_metrics


def test_binary_metrics_by_hand():
    truth = np.array([1, 1, 1, 0, 0, 0, 0, 1])
    pred = np.array([1, 1, 0, 1, 0, 0, 0, 0])
    m = binary_metrics(truth, pred)
    # tp 2, fp 1, fn 2, tn 3
    assert m["accuracy"] == pytest.approx(5 / 8)
    assert m["precision"] == pytest.approx(2 / 3)
    assert m["recall"] == pytest.approx(2 / 4)
    assert m["f1"] == pytest.approx(2 * (2 / 3) * 0.5 / (2 / 3 + 0.5))
    assert m["n"] == 8 and m["up_rate"] == 0.5 and m["predicted_up_rate"] == 3 / 8


def test_nothing_predicted_up_gives_zero_not_nan():
    m = binary_metrics([1, 0, 0], [0, 0, 0])
    assert m["precision"] == 0.0 and m["recall"] == 0.0 and m["f1"] == 0.0
    assert m["accuracy"] == pytest.approx(2 / 3)


def test_grouped_metrics_equal_metrics_of_each_group():
    rng = np.random.default_rng(0)
    truth, pred = rng.integers(0, 2, 300), rng.integers(0, 2, 300)
    group = rng.integers(0, 4, 300)
    names = ["a", "b", "c", "d", "never"]
    out = grouped_metrics(truth, pred, group, names)
    assert set(out) == {"a", "b", "c", "d"}
    for g, name in enumerate(names[:4]):
        assert out[name] == pytest.approx(binary_metrics(truth[group == g], pred[group == g]))


def test_shapes_are_checked():
    with pytest.raises(InputError, match="same length"):
        binary_metrics([1, 0], [1])
