"""No look-ahead: what a sample sees and what training learns never depend on later data."""

import dataclasses

import numpy as np
import pandas as pd
import pytest
import torch
from torch import nn

from seqpgm.market import FEATURE_SETS
from seqpgm.market.data import Bars, MarketDataset, load_bars, make_dataset, regression_targets
from seqpgm.market.training import TrainConfig, train
from seqpgm.market.windows import _Windows, predict_logits
from tests.market import tiny_bars, write_bars


class _Recorder(nn.Module):
    """A network that keeps every batch it is given and answers zeros."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[torch.Tensor] = []

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.seen.append(x.detach().clone())
        return torch.zeros(x.shape[0], 3)


def _fed(dataset: MarketDataset, samples: np.ndarray) -> np.ndarray:
    """What the networks are fed of ``samples``, through the code that feeds them.

    Training (every model, MMPL's task steps included) takes its batches from
    :meth:`_Windows.batch`; evaluation, stage 2 and the end-to-end stage from
    :func:`predict_logits`. Both are asked, in batches of an odd size, and must agree.
    """
    order = torch.from_numpy(np.asarray(samples, dtype=np.int64))
    trained, _ = _Windows(dataset, dataset.label3).batch(order)
    recorder = _Recorder()
    predict_logits(recorder, dataset, samples, batch_size=97)
    predicted = torch.cat(recorder.seen) if recorder.seen else trained[:0]
    np.testing.assert_array_equal(predicted.numpy(), trained.numpy())
    return trained.numpy()


@pytest.fixture(scope="module")
def intraday(tmp_path_factory):
    path = tmp_path_factory.mktemp("look") / "bars.parquet"
    return load_bars(write_bars(tiny_bars(days=5), path))


@pytest.fixture(scope="module")
def daily(tmp_path_factory):
    path = tmp_path_factory.mktemp("look") / "daily.parquet"
    return load_bars(write_bars(tiny_bars(days=80, bars_per_day=1), path))


def _perturbed(bars: Bars, changed: np.ndarray, seed: int = 1) -> Bars:
    """The same bars with every row in ``changed`` given other (still valid) values."""
    rng = np.random.default_rng(seed)
    frame = bars.frame.copy()
    n = int(changed.sum())
    factor = rng.uniform(0.8, 1.25, n)
    for column in ("open", "high", "low", "close"):
        frame.loc[changed, column] = frame.loc[changed, column].to_numpy() * factor
    for column in ("volume", "amount"):
        frame.loc[changed, column] = frame.loc[changed, column].to_numpy() * rng.uniform(0.5, 2, n)
    return dataclasses.replace(bars, frame=frame)


def _cuts(bars: Bars) -> list[pd.Timestamp]:
    stamps = np.unique(bars.frame["timestamp"].to_numpy())
    return [pd.Timestamp(stamps[int(q * (stamps.size - 1))]) for q in (0.1, 0.45, 0.5, 0.77, 0.9)]


@pytest.mark.parametrize("features", FEATURE_SETS)
@pytest.mark.parametrize("which", ["intraday", "daily"])
def test_later_data_change_neither_features_nor_labels(request, which, features):
    """Changing every bar after a cut leaves the windows that end by the cut as they were.

    Windows are compared by the time of their *last* bar, not of the bar they predict: a
    feature that read one bar ahead would see, from the last window end before the cut, a
    changed bar, and fail here. They are compared as the networks get them, through the
    gather of the training batches and of prediction (:func:`_fed`): a gather one bar ahead
    fails here too. Labels are compared by the bar they predict.
    """
    bars = request.getfixturevalue(which)
    lag = 20 if which == "intraday" else 5
    base = make_dataset(bars, features, lag=lag)
    base_targets = regression_targets(base)
    window_end = base.timestamps[base.ends]
    checked = 0
    for cut in _cuts(bars):
        at = cut.to_datetime64()
        later = bars.frame["timestamp"].to_numpy() > at
        # The base scaler is kept: refitting it is the training-period question of the next test.
        other = make_dataset(_perturbed(bars, later), features, lag=lag, scaler=base.scaler)
        np.testing.assert_array_equal(other.ends, base.ends)
        seen = np.flatnonzero(window_end <= at)
        if seen.size == 0:
            continue  # the cut falls in the warm-up
        checked += 1
        # The window that ends at the cut itself is among them (its next bar did change).
        assert window_end[seen].max() == at
        np.testing.assert_array_equal(_fed(other, seen), _fed(base, seen))
        known = np.flatnonzero(base.target_times() <= at)
        np.testing.assert_array_equal(other.label3[known], base.label3[known])
        # MMPL's regression targets read no later bar than the label does: the sample that
        # predicts the cut bar itself is among these, so a target one bar too far fails here.
        assert base.target_times()[known].max() == at
        other_targets = regression_targets(other, scaler=base_targets.scaler)
        np.testing.assert_array_equal(other_targets.values[known], base_targets.values[known])
        # ... while the data after the cut did change what later samples see
        unseen = np.flatnonzero(window_end > at)
        assert not np.array_equal(_fed(other, unseen), _fed(base, unseen))
        assert not np.array_equal(other.label3[unseen], base.label3[unseen])
        later = np.flatnonzero(base.target_times() > at)
        for k in range(2):
            assert not np.array_equal(other_targets.values[later, k], base_targets.values[later, k])
    assert checked >= 3


@pytest.mark.parametrize("features", FEATURE_SETS)
def test_test_period_data_change_nothing_learned(intraday, tmp_path, features):
    base = make_dataset(intraday, features, lag=20)
    test_days = base.days[base.day_split == 2].astype("datetime64[D]")
    in_test = np.isin(intraday.frame["timestamp"].to_numpy().astype("datetime64[D]"), test_days)
    changed = _perturbed(intraday, in_test)
    other = make_dataset(changed, features, lag=20)
    np.testing.assert_array_equal(other.scaler.mean, base.scaler.mean)
    np.testing.assert_array_equal(other.scaler.std, base.scaler.std)
    train_idx = base.indices("train")
    np.testing.assert_array_equal(other.indices("train"), train_idx)
    np.testing.assert_array_equal(_fed(other, train_idx), _fed(base, train_idx))
    np.testing.assert_array_equal(other.label3[train_idx], base.label3[train_idx])
    assert not np.array_equal(_fed(other, base.indices("test")), _fed(base, base.indices("test")))
    # MMPL's targets: their z-scores come from the training samples only
    base_targets, other_targets = regression_targets(base), regression_targets(other)
    np.testing.assert_array_equal(other_targets.scaler.mean, base_targets.scaler.mean)
    np.testing.assert_array_equal(other_targets.scaler.std, base_targets.scaler.std)
    np.testing.assert_array_equal(other_targets.values[train_idx], base_targets.values[train_idx])
    test_idx = base.indices("test")
    assert not np.array_equal(other_targets.values[test_idx], base_targets.values[test_idx])

    # Training on either gives bit-identical weights.
    paths = []
    for name, bars in (("base", intraday), ("changed", changed)):
        data = write_bars(bars.frame, tmp_path / f"{name}.parquet")
        config = TrainConfig(
            data=str(data), model="lstm", features=features, epochs=1, lag=20, hidden=8
        )
        train(config, tmp_path / f"run-{name}", echo=lambda line: None, progress=False)
        paths.append(tmp_path / f"run-{name}" / "checkpoint.pt")
    first, second = (torch.load(p, weights_only=True)["model"] for p in paths)
    for key in first:
        assert torch.equal(first[key], second[key]), key


def test_test_period_data_change_nothing_mmpl_learns(intraday, tmp_path):
    """MMPL trains on the regression targets too: changing the test days changes no weight."""
    base = make_dataset(intraday, "market", lag=20)
    test_days = base.days[base.day_split == 2].astype("datetime64[D]")
    in_test = np.isin(intraday.frame["timestamp"].to_numpy().astype("datetime64[D]"), test_days)
    paths = []
    for name, bars in (("base", intraday), ("changed", _perturbed(intraday, in_test))):
        data = write_bars(bars.frame, tmp_path / f"{name}.parquet")
        config = TrainConfig(
            data=str(data), model="mmpl", epochs=1, lag=20, hidden=4, hidden_low=4,
            batch_size=1024,
        )  # fmt: skip
        train(config, tmp_path / f"run-{name}", echo=lambda line: None, progress=False)
        paths.append(tmp_path / f"run-{name}" / "checkpoint.pt")
    first, second = (torch.load(p, weights_only=True)["model"] for p in paths)
    for key in first:
        assert torch.equal(first[key], second[key]), key
