"""MMPL's regression targets: the next close and the rolling std of 10 closes (§5.2.1, §5.3)."""

import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import DataError
from seqpgm.market.data import TARGETS, load_bars, make_dataset, regression_targets
from seqpgm.market.data.targets import raw_targets
from tests.market import tiny_bars, write_bars


@pytest.fixture(scope="module")
def bars(tmp_path_factory):
    path = tmp_path_factory.mktemp("targets") / "bars.parquet"
    return load_bars(write_bars(tiny_bars(days=5), path))


def _expected_raw(bars, dataset, window):
    """From the raw bars with pandas: the close of the bar predicted, and the population std of
    the ``window`` closes ending there within its symbol and day, both over the symbol's
    training std of the close (the scale of the features)."""
    frame = bars.frame.iloc[dataset.rows].reset_index(drop=True)
    day = frame["timestamp"].dt.normalize()
    rolling = (
        frame.groupby([frame["symbol"], day])["close"]
        .rolling(window, min_periods=1)
        .std(ddof=0)
        .reset_index(level=[0, 1], drop=True)
        .sort_index()
        .to_numpy()
    )
    close = frame["close"].to_numpy()
    code = dataset.symbol_code
    j = dataset.target_index
    mean, std = dataset.scaler.mean[code, j], dataset.scaler.std[code, j]
    predicted = dataset.ends + 1
    trend = (close - mean) / std
    return np.stack([trend[predicted], rolling[predicted] / std[predicted]], axis=1)


@pytest.mark.parametrize("lag", [20, 4])
def test_raw_targets_are_the_next_close_and_its_rolling_std(bars, lag):
    """lag 4 < 10: the std window is cut at the start of the day, as windows are."""
    dataset = make_dataset(bars, lag=lag)
    got = raw_targets(dataset)
    np.testing.assert_allclose(got, _expected_raw(bars, dataset, 10), rtol=1e-4, atol=1e-6)
    # a window of 9 or 11 bars is another target
    for other in (9, 11):
        assert not np.allclose(got[:, 1], _expected_raw(bars, dataset, other)[:, 1], rtol=1e-3)


def test_scaled_targets_use_the_training_samples_of_each_symbol(bars):
    dataset = make_dataset(bars, lag=20)
    targets = regression_targets(dataset)
    raw = _expected_raw(bars, dataset, 10)
    table = pd.DataFrame(raw, columns=list(TARGETS))
    table["symbol"] = dataset.sample_symbols()
    train = dataset.split == 0
    stats = table[train].groupby("symbol").agg(["mean", lambda v: v.std(ddof=0)])
    for k, name in enumerate(TARGETS):
        mean = stats[(name, "mean")].to_numpy()[table["symbol"]]
        std = stats[(name, "<lambda_0>")].to_numpy()[table["symbol"]]
        np.testing.assert_allclose(targets.column(name), (raw[:, k] - mean) / std, atol=2e-4)
        scaled = targets.column(name)[train]
        for code in range(len(dataset.symbols)):
            mine = scaled[dataset.sample_symbols()[train] == code]
            assert abs(mine.mean()) < 1e-4 and abs(mine.std() - 1) < 1e-4
        # on the test days they are not standardised: nothing of them went into the statistics
        assert abs(targets.column(name)[dataset.split == 2].mean()) > 1e-3


def test_a_symbol_without_training_samples_gets_the_pooled_statistics(bars):
    dataset = make_dataset(bars, lag=20)
    raw = raw_targets(dataset)
    codes = dataset.sample_symbols()
    train = (dataset.split == 0) & (codes != 0)
    from seqpgm.market.data import TargetScaler

    scaler = TargetScaler.fit(raw, codes, train, dataset.symbols)
    np.testing.assert_allclose(scaler.mean[0], raw[train].mean(axis=0))
    np.testing.assert_allclose(scaler.std[0], raw[train].std(axis=0))
    with pytest.raises(DataError, match="no training samples"):
        TargetScaler.fit(raw, codes, np.zeros_like(train), dataset.symbols)
    with pytest.raises(DataError, match="window must be an integer ≥ 2"):
        raw_targets(dataset, window=1)
