"""Samples: windows, labels, the split by days, scaling on training days only."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import ConfigError, DataError
from seqpgm.market.data import (
    MarketDataset,
    Scaler,
    label_warnings,
    load_bars,
    make_dataset,
    shift_warnings,
    split_days,
)
from seqpgm.market.data.samples import _labels, _runs
from tests.market import tiny_bars, write_bars


@pytest.fixture(scope="module")
def bars(tmp_path_factory):
    path = tmp_path_factory.mktemp("bars") / "bars.parquet"
    return load_bars(write_bars(tiny_bars(days=5), path))


def test_windows_stay_inside_one_day_and_target_the_next_bar(bars):
    ds = make_dataset(bars, lag=20)
    day = ds.timestamps.astype("datetime64[D]")
    first = ds.ends - ds.lag + 1
    assert (day[first] == day[ds.ends + 1]).all()
    assert (ds.symbol_code[first] == ds.symbol_code[ds.ends + 1]).all()
    # every in-day bar past the first lag − 1 is a window end except the day's last bar
    assert len(ds) == 6 * 5 * (240 - 20)
    close = bars.frame["close"].to_numpy()[ds.rows]
    up = close[ds.ends + 1] > close[ds.ends]
    np.testing.assert_array_equal(ds.binary, up)
    assert set(np.unique(ds.label3)) == {0, 1, 2}


def test_window_contents_and_memory(bars):
    ds = make_dataset(bars, lag=20)
    batch = ds.windows(np.array([0, 5, len(ds) - 1]))
    assert batch.shape == (3, 20, 6) and batch.dtype == np.float32
    np.testing.assert_array_equal(batch[1], ds.features[ds.ends[5] - 19 : ds.ends[5] + 1])
    # Windows are gathered per batch: nothing in the dataset is samples × lag large.
    largest = max(v.nbytes for v in vars(ds).values() if isinstance(v, np.ndarray))
    assert largest == ds.features.nbytes < len(ds) * ds.lag * 6 * 4 / 10


def test_daily_windows_roll_over_days(tmp_path):
    daily = load_bars(write_bars(tiny_bars(days=30, bars_per_day=1), tmp_path / "d.parquet"))
    ds = make_dataset(daily, lag=5)
    assert len(ds) == 6 * (30 - 5)
    assert (ds.symbol_code[ds.ends - 4] == ds.symbol_code[ds.ends + 1]).all()


def test_tolerance_makes_small_moves_flat(bars):
    strict = make_dataset(bars, lag=5)
    loose = make_dataset(bars, lag=5, tolerance=1e-3)
    assert (loose.label3 == 1).sum() > (strict.label3 == 1).sum()
    moved = strict.label3 != 1
    assert (loose.label3[~moved] == 1).all()


def test_split_by_days():
    days = np.arange("2015-01-05", "2015-01-25", dtype="datetime64[D]")
    np.testing.assert_array_equal(np.bincount(split_days(days)), [16, 0, 4])
    np.testing.assert_array_equal(np.bincount(split_days(days, 0.2, 0.1)), [14, 2, 4])
    assert (np.diff(split_days(days, 0.2, 0.1)) >= 0).all()  # train, then val, then test
    with pytest.raises(DataError, match="too few"):
        split_days(days[:1])
    with pytest.raises(ConfigError, match="test_fraction"):
        split_days(days, 1.5)


def test_samples_take_the_split_of_their_day(bars):
    ds = make_dataset(bars, lag=20, val_fraction=0.2)
    assert ds.counts() == {"train": 6 * 3 * 220, "val": 6 * 220, "test": 6 * 220}
    day = ds.target_times().astype("datetime64[D]")
    for code in range(3):
        chosen = day[ds.split == code]
        others = day[ds.split > code]
        assert others.size == 0 or chosen.max() < others.min()


def test_scaler_is_fitted_on_training_days_only(bars):
    ds = make_dataset(bars, lag=20)
    frame = bars.frame
    train_days = ds.days[ds.day_split == 0].astype("datetime64[D]")
    in_train = np.isin(frame["timestamp"].to_numpy().astype("datetime64[D]"), train_days)
    one = frame["symbol"] == ds.symbols[1]
    expected = frame.loc[one & in_train, "close"]
    assert ds.scaler.mean[1, ds.target_index] == pytest.approx(expected.mean())
    assert ds.scaler.std[1, ds.target_index] == pytest.approx(expected.std(ddof=0))
    train_rows = np.isin(ds.timestamps.astype("datetime64[D]"), train_days)
    scaled = ds.features[train_rows & (ds.symbol_code == 1)]
    np.testing.assert_allclose(scaled.mean(axis=0), 0.0, atol=1e-4)


def test_scaler_round_trip_and_unknown_symbols(bars):
    ds = make_dataset(bars, lag=20)
    again = Scaler.from_state(ds.scaler.state())
    np.testing.assert_array_equal(again.mean, ds.scaler.mean)
    with pytest.raises(DataError, match="no statistics"):
        ds.scaler.transform(np.zeros((1, 6)), np.array([0]), ["NEW"])


def test_scaler_reused_on_new_data_must_match_features(bars):
    ds = make_dataset(bars, lag=20)
    with pytest.raises(DataError, match="trained on"):
        make_dataset(bars, "indicator", lag=20, scaler=ds.scaler)


def test_late_listed_symbol_without_training_days_is_reported(tmp_path):
    frame = tiny_bars(days=5)
    late = (frame["symbol"] == "S1_02") & (frame["timestamp"] < "2015-01-09")
    bars = load_bars(write_bars(frame[~late], tmp_path / "b.parquet"))
    ds = make_dataset(bars, lag=20)
    assert any("S1_02" in note for note in ds.notes)
    assert ds.symbols.index("S1_02") not in set(ds.sample_symbols())


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"feature_set": "prices"}, ConfigError),
        ({"lag": 0}, ConfigError),
        ({"tolerance": -1.0}, ConfigError),
        ({"lag": 240}, DataError),
    ],
)
def test_bad_dataset_options(bars, kwargs, error):
    with pytest.raises(error):
        make_dataset(bars, **kwargs)


# --- exact values on hand-made data ------------------------------------------------------------


def _bars(tmp_path, closes: dict[str, list[float]], per_day: int = 1, name: str = "b.csv"):
    """Bars of the given closes: ``per_day`` minute bars a day (1: daily), from 2015-01-05."""
    frames = []
    for symbol, close in closes.items():
        n = len(close)
        day = pd.bdate_range("2015-01-05", periods=-(-n // per_day)).repeat(per_day)[:n]
        stamp = day
        if per_day > 1:
            stamp = day + pd.Timedelta(hours=9, minutes=31)
            stamp += pd.to_timedelta(np.arange(n) % per_day, unit="min")
        frames.append(pd.DataFrame({"symbol": symbol, "timestamp": stamp, "close": close}))
    return load_bars(write_bars(pd.concat(frames, ignore_index=True), tmp_path / name))


def test_labels_at_the_tolerance_boundaries():
    close = np.array([1.0, 1.25, 1.0, 1.5, 1.0, 0.75, 1.0, 0.5, 1.0, 1.0])
    ends = np.arange(0, 10, 2)
    # changes +0.25, +0.5, -0.25, -0.5, 0: exact in binary floating point
    np.testing.assert_array_equal(_labels(close, ends, 0.25), [1, 2, 1, 0, 1])
    np.testing.assert_array_equal(_labels(close, ends, 0.0), [2, 2, 0, 0, 1])
    np.testing.assert_array_equal(_labels(close, ends, 0.5), [1, 1, 1, 1, 1])
    np.testing.assert_array_equal(_labels(close, ends, 0.2499), [2, 2, 0, 0, 1])
    assert _labels(close, ends, 0.25).dtype == np.int8


def test_labels_compare_the_bar_after_the_window_with_the_last_bar_of_it():
    close = np.array([10.0, 20.0, 5.0, 5.0])
    np.testing.assert_array_equal(_labels(close, np.array([0, 1, 2]), 0.0), [2, 0, 1])


def test_runs():
    position, length = _runs(np.array([True, False, True, False, False, True]))
    np.testing.assert_array_equal(position, [0, 1, 0, 1, 2, 0])
    np.testing.assert_array_equal(length, [2, 2, 3, 3, 3, 1])
    position, length = _runs(np.array([True]))
    assert position.tolist() == [0] and length.tolist() == [1]


@pytest.mark.parametrize(
    ("n", "test", "val", "expected"),
    [
        (10, 0.2, 0.0, [8, 0, 2]),
        (7, 0.2, 0.0, [6, 0, 1]),  # 1.4 rounds to 1
        (8, 0.2, 0.0, [6, 0, 2]),  # 1.6 rounds to 2
        (5, 0.1, 0.0, [4, 0, 1]),  # 0.5 rounds up
        (25, 0.1, 0.0, [22, 0, 3]),  # 2.5 rounds up
        (10, 0.01, 0.0, [9, 0, 1]),  # at least one test day
        (10, 0.2, 0.1, [7, 1, 2]),
        (10, 0.2, 0.04, [7, 1, 2]),  # a validation share > 0 gives at least one day
        (10, 0.2, 0.25, [5, 3, 2]),  # 2.5 rounds up
        (3, 0.34, 0.34, [1, 1, 1]),
    ],
)
def test_split_days_counts(n, test, val, expected):
    days = np.datetime64("2015-01-05") + np.arange(n)
    split = split_days(days, test, val)
    assert split.dtype == np.int8 and split.shape == (n,)
    np.testing.assert_array_equal(np.bincount(split, minlength=3), expected)
    np.testing.assert_array_equal(split, np.sort(split))  # train, then val, then test


@pytest.mark.parametrize(
    ("test", "val", "message"),
    [
        (0.0, 0.0, r"test_fraction must be a number in \(0, 1\), got 0.0"),
        (1.0, 0.0, r"test_fraction must be a number in \(0, 1\), got 1.0"),
        (-0.1, 0.0, "test_fraction"),
        (True, 0.0, "test_fraction"),
        ("0.2", 0.0, "test_fraction"),
        (0.2, -0.1, r"val_fraction must be a number in \[0, 1\), got -0.1"),
        (0.2, 1.0, r"val_fraction must be a number in \[0, 1\)"),
        (0.2, False, "val_fraction"),
    ],
)
def test_split_fractions_are_checked(test, val, message):
    with pytest.raises(ConfigError, match=message):
        split_days(np.datetime64("2015-01-05") + np.arange(10), test, val)


def test_split_needs_a_training_day():
    two = np.datetime64("2015-01-05") + np.arange(2)
    np.testing.assert_array_equal(split_days(two, 0.5), [0, 2])
    with pytest.raises(DataError, match=r"2 trading day\(s\) are too few"):
        split_days(two, 0.5, 0.5)
    with pytest.raises(DataError, match="at least one training day"):
        split_days(two[:1], 0.2)


@pytest.mark.filterwarnings("error")  # no 0 / 0 for the symbol without rows
def test_scaler_fit_and_transform_by_hand():
    values = np.array([[1.0, 10.0], [3.0, 10.0], [5.0, 20.0], [100.0, 0.0]])
    codes = np.array([0, 0, 1, 1])
    scaler = Scaler.fit(
        values, codes, np.array([True, True, True, False]), ("a", "b", "c"), ("x", "y")
    )
    np.testing.assert_array_equal(scaler.mean[:2], [[2.0, 10.0], [5.0, 20.0]])
    np.testing.assert_array_equal(scaler.std[:2], [[1.0, 1.0], [1.0, 1.0]])  # constant: std 1
    assert np.isnan(scaler.mean[2]).all() and np.isnan(scaler.std[2]).all()  # no rows
    assert scaler.symbols == ("a", "b", "c") and scaler.feature_names == ("x", "y")
    out = scaler.transform(values, codes, ("a", "b"))
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [[-1, 0], [1, 0], [0, 0], [95, -20]])
    # Symbols are matched by name, whatever their order in the data.
    np.testing.assert_array_equal(
        scaler.transform(values[2:], np.array([0, 0]), ("b",)), [[0, 0], [95, -20]]
    )
    with pytest.raises(DataError, match=r"symbol\(s\) c had no bars in the training days"):
        scaler.transform(values[:1], np.array([0]), ("c",))
    assert scaler.transform(np.zeros((0, 2)), np.zeros(0, dtype=np.int64), ("a",)).shape == (0, 2)


def test_scaler_names_at_most_five_unknown_symbols():
    scaler = Scaler(("a",), ("x",), np.zeros((1, 1)), np.ones((1, 1)))
    names = ("u0", "u1", "u2", "u3", "u4", "u5", "a")
    with pytest.raises(DataError) as caught:
        scaler.transform(np.zeros((7, 1)), np.arange(7), names)
    assert str(caught.value) == (
        "symbol(s) u0, u1, u2, u3, u4 had no bars in the training days: the per-symbol scaler "
        "has no statistics for them"
    )


def test_scaler_std_is_the_population_std():
    values = np.array([[0.0], [2.0], [4.0], [6.0]])
    scaler = Scaler.fit(values, np.zeros(4, dtype=int), np.ones(4, dtype=bool), ("a",), ("x",))
    assert scaler.mean[0, 0] == 3.0 and scaler.std[0, 0] == np.sqrt(5.0)


def test_scaler_state_round_trip():
    values = np.array([[1.0, 2.0], [3.0, 5.0]])
    scaler = Scaler.fit(values, np.array([0, 1]), np.array([True, True]), ("a", "b"), ("x", "y"))
    state = scaler.state()
    assert state == {
        "symbols": ["a", "b"],
        "feature_names": ["x", "y"],
        "mean": [[1.0, 2.0], [3.0, 5.0]],
        "std": [[1.0, 1.0], [1.0, 1.0]],
    }
    again = Scaler.from_state(state)
    assert again.symbols == ("a", "b") and again.feature_names == ("x", "y")
    whole = Scaler.from_state({**state, "mean": [[1, 2], [3, 5]], "std": [[1, 1], [2, 2]]})
    assert whole.mean.dtype == whole.std.dtype == np.float64
    np.testing.assert_array_equal(again.mean, scaler.mean)
    np.testing.assert_array_equal(again.std, scaler.std)
    assert again.mean.shape == (2, 2) and again.mean.dtype == np.float64


DAILY = {
    "A": [10.0, 11.0, 11.0, 10.5, 12.0, 12.5],
    "B": [5.0, 5.0, 5.5, 5.0, 4.5, 4.6],
}


def test_daily_dataset_by_hand(tmp_path):
    ds = make_dataset(_bars(tmp_path, DAILY), lag=2)
    assert ds.frequency == "daily" and ds.lag == 2 and ds.feature_names == ("close",)
    # 6 rows a symbol; window ends at positions 1..4 (a full window, and a bar after it)
    np.testing.assert_array_equal(ds.ends, [1, 2, 3, 4, 7, 8, 9, 10])
    np.testing.assert_array_equal(ds.label3, [1, 0, 2, 2, 2, 0, 0, 2])
    np.testing.assert_array_equal(ds.binary, [0, 0, 1, 1, 1, 0, 0, 1])
    np.testing.assert_array_equal(ds.labels("three"), ds.label3)
    np.testing.assert_array_equal(ds.labels("binary"), ds.binary)
    # 6 days: the last is the test day; a sample's split is that of the bar it predicts
    np.testing.assert_array_equal(ds.day_split, [0, 0, 0, 0, 0, 2])
    np.testing.assert_array_equal(ds.split, [0, 0, 0, 2, 0, 0, 0, 2])
    assert ds.counts() == {"train": 6, "val": 0, "test": 2}
    np.testing.assert_array_equal(ds.indices("train"), [0, 1, 2, 4, 5, 6])
    np.testing.assert_array_equal(ds.indices("test"), [3, 7])
    np.testing.assert_array_equal(ds.indices("val"), [])
    np.testing.assert_array_equal(ds.indices("all"), np.arange(8))
    np.testing.assert_array_equal(ds.symbol_code, [0] * 6 + [1] * 6)
    np.testing.assert_array_equal(ds.sample_symbols(), [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(ds.sample_symbols(np.array([7, 0])), [1, 0])
    np.testing.assert_array_equal(ds.rows, np.arange(12))
    days = pd.bdate_range("2015-01-05", periods=6).to_numpy()
    np.testing.assert_array_equal(ds.days, days)
    np.testing.assert_array_equal(ds.target_times(np.array([0, 3])), days[[2, 5]])
    np.testing.assert_array_equal(ds.target_times()[:4], days[2:6])
    # the scaler saw the training days only: A's closes of days 1..5
    train_a = np.array(DAILY["A"][:5])
    assert ds.scaler.mean[0, 0] == pytest.approx(train_a.mean())
    assert ds.scaler.std[0, 0] == pytest.approx(train_a.std())
    expected = (np.array(DAILY["A"]) - train_a.mean()) / train_a.std()
    np.testing.assert_allclose(ds.features[:6, 0], expected, rtol=1e-6)
    # window k is rows ends[k] − 1, ends[k]
    np.testing.assert_array_equal(
        ds.windows(np.array([0, 7]))[:, :, 0], ds.features[[[0, 1], [9, 10]], 0]
    )
    assert ds.windows(np.array([0])).shape == (1, 2, 1)
    assert len(ds) == 8 and ds.target_index == 0
    assert ds.notes == (  # close only: the one market feature, and said so
        "features: the data have no open, high, low, volume, amount, so the market set is "
        "close (1 of 6 features)",
    )


def test_intraday_windows_restart_every_day(tmp_path):
    closes = {"A": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]}  # 2 days of 4 bars
    ds = make_dataset(_bars(tmp_path, closes, per_day=4), lag=2, test_fraction=0.5)
    assert ds.frequency == "intraday"
    np.testing.assert_array_equal(ds.ends, [1, 2, 5, 6])
    np.testing.assert_array_equal(ds.split, [0, 0, 2, 2])
    np.testing.assert_array_equal(ds.label3, [2, 2, 2, 2])
    lag3 = make_dataset(_bars(tmp_path, closes, per_day=4), lag=3, test_fraction=0.5)
    np.testing.assert_array_equal(lag3.ends, [2, 6])
    with pytest.raises(DataError, match=r"no window of 4 bars .* one trading day"):
        make_dataset(_bars(tmp_path, closes, per_day=4), lag=4, test_fraction=0.5)


def test_daily_windows_need_lag_plus_one_bars(tmp_path):
    ds = make_dataset(_bars(tmp_path, {"A": [1.0, 2.0, 3.0]}), lag=2)
    np.testing.assert_array_equal(ds.ends, [1])
    with pytest.raises(DataError, match=r"no window of 3 bars .* one symbol; use a smaller lag"):
        make_dataset(_bars(tmp_path, {"A": [1.0, 2.0, 3.0]}), lag=3)


def test_validation_days_and_their_samples(tmp_path):
    closes = {"A": [float(v) for v in range(1, 11)]}
    ds = make_dataset(_bars(tmp_path, closes), lag=1, test_fraction=0.2, val_fraction=0.2)
    np.testing.assert_array_equal(ds.day_split, [0] * 6 + [1] * 2 + [2] * 2)
    # sample k predicts row k + 1
    np.testing.assert_array_equal(ds.split, [0] * 5 + [1] * 2 + [2] * 2)


def test_tolerance_reaches_the_labels(tmp_path):
    closes = {"A": [1.0, 1.25, 1.0, 1.5, 1.0, 0.75, 1.0]}
    strict = make_dataset(_bars(tmp_path, closes), lag=1)
    loose = make_dataset(_bars(tmp_path, closes), lag=1, tolerance=0.25)
    np.testing.assert_array_equal(strict.label3, [2, 0, 2, 0, 0, 2])
    # changes +0.25, −0.2, +0.5, −1/3, −0.25, +1/3
    np.testing.assert_array_equal(loose.label3, [1, 1, 2, 0, 1, 2])
    assert strict.fingerprint() != loose.fingerprint()
    again = make_dataset(_bars(tmp_path, closes), lag=1)
    assert again.fingerprint() == strict.fingerprint()


def test_symbol_without_training_days_is_left_out_and_said(tmp_path):
    frame = pd.DataFrame(
        {
            "symbol": ["A"] * 5 + ["B"] * 2,
            "timestamp": list(pd.bdate_range("2015-01-05", periods=5))
            + list(pd.bdate_range("2015-01-05", periods=5)[3:]),
            "close": [1.0, 2.0, 3.0, 2.0, 1.0, 5.0, 6.0],
        }
    )
    bars = load_bars(write_bars(frame, tmp_path / "late.csv"))
    ds = make_dataset(bars, lag=1, test_fraction=0.4)
    assert ds.notes[-1] == (
        "1 symbol(s) have no bars in the training days, so no scaling statistics; their 2 "
        "bar(s) are left out: B"
    )
    np.testing.assert_array_equal(ds.rows, [0, 1, 2, 3, 4])
    assert set(ds.sample_symbols()) == {0}
    # The reused scaler of a run knows B's statistics or refuses.
    with pytest.raises(DataError, match="B had no bars in the training days"):
        make_dataset(bars, lag=1, test_fraction=0.4, scaler=ds.scaler)


@pytest.mark.parametrize("lag", [True, 0, -1, 1.5, "2"])
def test_lag_must_be_a_positive_integer(bars, lag):
    with pytest.raises(ConfigError, match=f"lag must be a positive integer, got {lag!r}"):
        make_dataset(bars, lag=lag)


@pytest.mark.parametrize("tolerance", [-0.001, float("nan"), float("inf"), "0"])
def test_tolerance_must_be_a_number_at_least_zero(bars, tolerance):
    with pytest.raises(ConfigError, match="tolerance must be a number ≥ 0"):
        make_dataset(bars, lag=5, tolerance=tolerance)


def test_indices_of_an_unknown_split(bars):
    with pytest.raises(ConfigError, match="split must be one of train, val, test, all; got 'dev'"):
        make_dataset(bars, lag=20).indices("dev")


def _labelled(label3: list[int], split: list[int]) -> MarketDataset:
    """A dataset of given labels and splits; the other fields are placeholders."""
    n = len(label3)
    scaler = Scaler(("a",), ("close",), np.zeros((1, 1)), np.ones((1, 1)))
    return MarketDataset(
        features=np.zeros((n + 1, 1), dtype=np.float32),
        feature_names=("close",),
        target_index=0,
        symbols=("a",),
        symbol_code=np.zeros(n + 1, dtype=np.int32),
        timestamps=np.datetime64("2015-01-05") + np.arange(n + 1),
        rows=np.arange(n + 1),
        ends=np.arange(n),
        label3=np.array(label3, dtype=np.int8),
        split=np.array(split, dtype=np.int8),
        lag=1,
        frequency="daily",
        scaler=scaler,
        days=np.datetime64("2015-01-05") + np.arange(n + 1),
        day_split=np.zeros(n + 1, dtype=np.int8),
    )


def test_rare_classes_are_warned_about():
    # 100 training samples: one flat (exactly 1 %, not warned), then none (warned).
    ds = _labelled([0] * 49 + [1] + [2] * 50 + [1, 1], [0] * 100 + [2, 2])
    assert label_warnings(ds, "three") == []
    ds = _labelled([0] * 50 + [2] * 50 + [1, 1], [0] * 100 + [2, 2])
    (line,) = label_warnings(ds, "three")
    assert line.startswith("class 'flat' holds 0.00% of the 100 training samples (0): ")
    assert "--tolerance" in line and "--labels binary" in line
    assert label_warnings(ds, "binary") == []
    ups = _labelled([0] * 199 + [2], [0] * 200)
    lines = label_warnings(ups, "binary")
    assert lines == [
        "class 'up' holds 0.50% of the 200 training samples (1): the model sees too few of "
        "them to learn the class"
    ]
    assert len(label_warnings(ups, "three")) == 2  # flat and up
    assert label_warnings(_labelled([0, 1, 2], [2, 2, 2]), "three") == []  # no training samples


def test_dtypes_and_defaults(tmp_path):
    ds = make_dataset(_bars(tmp_path, {"A": [float(v % 7) + 1 for v in range(30)]}))
    assert ds.lag == 20 and len(ds) == 30 - 20
    assert ds.features.dtype == np.float32 and ds.ends.dtype == np.int64
    assert ds.label3.dtype == np.int8 and ds.split.dtype == np.int8
    assert ds.symbol_code.dtype == np.int32 and ds.rows.dtype == np.int64
    assert ds.binary.dtype == np.int8 and ds.day_split.dtype == np.int8
    np.testing.assert_array_equal(ds.labels(), ds.label3)


def test_fingerprint_is_stable(tmp_path):
    # Runs compare it to refuse resuming on other data: it must not change between versions.
    ds = make_dataset(_bars(tmp_path, DAILY), lag=2)
    assert ds.fingerprint() == "6508bbe7f171323e3089e7888cebdd8a34787a82"  # as before the split


def test_windows_never_cross_symbols_that_end_and_start_anywhere(tmp_path):
    # B starts on the second day; A ends on the last: their rows meet in the middle.
    closes = {"A": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0], "B": [2.0, 1.0, 2.0, 1.0, 2.0]}
    frame = pd.DataFrame(
        {
            "symbol": ["A"] * 6 + ["B"] * 5,
            "timestamp": list(pd.bdate_range("2015-01-05", periods=6))
            + list(pd.bdate_range("2015-01-06", periods=5)),
            "close": closes["A"] + closes["B"],
        }
    )
    ds = make_dataset(load_bars(write_bars(frame, tmp_path / "b.csv")), lag=3)
    np.testing.assert_array_equal(ds.ends, [2, 3, 4, 8, 9])


def test_intraday_indicators_restart_every_day(bars):
    ds = make_dataset(bars, "indicator", lag=20)
    assert len(ds) == 6 * 5 * (240 - 33 - 20)
    assert ds.notes[0].startswith("indicators: dropped the first 33 bars (warm-up) of each trading")


def test_the_indicator_set_names_the_data_that_lacks_columns(tmp_path):
    bars = _bars(tmp_path, DAILY)
    with pytest.raises(DataError, match=f"{bars.source} has no high and no low and no volume"):
        make_dataset(bars, "indicator", lag=2)


def test_untrained_symbols_are_named_and_their_warm_up_stays_out(tmp_path, bars_frame):
    late = bars_frame[(bars_frame["symbol"] == "S0_00") & (bars_frame["timestamp"] >= "2015-01-07")]
    frame = pd.concat(
        [bars_frame] + [late.assign(symbol=f"L{i}") for i in range(6)], ignore_index=True
    )
    bars = load_bars(write_bars(frame, tmp_path / "late.parquet"))
    ds = make_dataset(bars, "indicator", lag=5)
    assert ds.notes[-1] == (
        "6 symbol(s) have no bars in the training days, so no scaling statistics; their 1,242 "
        "bar(s) are left out: L0, L1, L2, L3, L4"
    )  # 6 × (240 − 33) bars after the warm-up
    minute = (bars.frame["timestamp"].to_numpy()[ds.rows] - np.datetime64("2015-01-05")) % (
        np.timedelta64(1, "D")
    )
    assert (minute >= np.timedelta64(9 * 60 + 31 + 33, "m")).all()  # no warm-up row kept
    with pytest.raises(DataError) as caught:
        make_dataset(bars, "market", lag=5, scaler=ds.scaler)
    assert str(caught.value) == (
        f"{bars.source} gives features open, high, low, close, volume, amount, but the model "
        "was trained on open, high, low, close, volume, amount, ao, mfi, cmf, obv_mean, "
        "bb_high, bb_low, adx, macd"
    )


@pytest.mark.filterwarnings("error")
def test_label_warnings_exactly():
    flat_missing = _labelled([0] * 50 + [2] * 50, [0] * 100)
    assert label_warnings(flat_missing) == [
        "class 'flat' holds 0.00% of the 100 training samples (0): a move within ±tolerance is "
        "flat, and with tolerance 0 only an unchanged close is; raise --tolerance (e.g. 1e-4) "
        "or train on --labels binary"
    ]
    no_up = _labelled([0] * 50 + [1] * 50, [0] * 100)
    assert [line[:24] for line in label_warnings(no_up, "three")] == ["class 'up' holds 0.00% o"]
    no_down = _labelled([2] * 300, [0] * 300)
    assert label_warnings(no_down, "binary") == [
        "class 'not up' holds 0.00% of the 300 training samples (0): the model sees too few of "
        "them to learn the class"
    ]
    assert label_warnings(_labelled([2], [2]), "binary") == []
    assert label_warnings(_labelled([0, 2], [0, 2]), "binary") == [
        "class 'up' holds 0.00% of the 1 training samples (0): the model sees too few of "
        "them to learn the class"
    ]


def test_shift_warnings(tmp_path):
    rising = {"A": [float(v) for v in range(1, 31)], "B": [5.0, 6.0] * 15}
    ds = make_dataset(_bars(tmp_path, rising), lag=2)
    (line,) = shift_warnings(ds)
    # A's last 6 closes (25 … 30) against its training mean 12.5 and std 6.92: about +2.2 on
    # average; B alternates as in training, at 0 on average: pooled about +1.1.
    day = ds.timestamps.astype("datetime64[D]")
    test = ds.day_split[np.searchsorted(ds.days.astype("datetime64[D]"), day)] == 2
    mean = float(ds.features[test, 0].astype(np.float64).mean())
    assert line == (
        f"on the test days, 1 feature(s) lie on average more than 1 training standard "
        f"deviation(s) from their training mean (close {mean:+.2f}): the levels have moved out "
        "of the range the training days saw (trending daily prices?), so the model "
        "extrapolates there; see docs/deviations.md"
    )
    assert mean > 1.0
    assert shift_warnings(ds, limit=mean) == []
    assert shift_warnings(ds, limit=mean - 1e-6) != []
    steady = make_dataset(_bars(tmp_path, {"A": [5.0, 6.0] * 15}), lag=2)
    assert shift_warnings(steady) == []


def test_shift_warnings_name_at_most_six_features(tmp_path):
    rising = np.arange(1.0, 31.0)
    frame = pd.DataFrame(
        {
            "symbol": "A",
            "timestamp": pd.bdate_range("2015-01-05", periods=30),
            "open": rising,
            "high": rising + 1,
            "low": rising - 0.5,
            "close": rising + 0.5,
            "volume": rising * 10,
            "amount": rising * 100,
        }
    )
    ds = make_dataset(load_bars(write_bars(frame, tmp_path / "r.csv")), lag=2)
    ds = dataclasses.replace(
        ds,
        features=np.hstack([ds.features, ds.features[:, :1]]),
        feature_names=(*ds.feature_names, "extra"),
    )
    (line,) = shift_warnings(ds)
    assert "7 feature(s)" in line and " and 1 more)" in line
    shown = line.split("training mean (")[1].split(" and 1 more)")[0]
    assert [item.split()[0] for item in shown.split(", ")] == [
        "open", "high", "low", "close", "volume", "amount",
    ]  # fmt: skip
    six = dataclasses.replace(ds, features=ds.features[:, :6], feature_names=ds.feature_names[:6])
    (line,) = shift_warnings(six)
    inside = line.split("training mean (")[1].split("): ")[0]
    assert "6 feature(s)" in line and len(inside.split(", ")) == 6 and "more" not in inside
    assert shift_warnings(_labelled([0, 2], [0, 0])) == []  # no test days


def test_intraday_windows_never_cross_symbols_that_meet_on_one_day(tmp_path):
    # A trades on day 1 only, B from day 1: at the rows where they meet the day is the same.
    frame = pd.DataFrame(
        {
            "symbol": ["A"] * 4 + ["B"] * 8,
            "timestamp": list(pd.date_range("2015-01-05 09:31", periods=4, freq="min"))
            + list(pd.date_range("2015-01-05 09:31", periods=4, freq="min"))
            + list(pd.date_range("2015-01-06 09:31", periods=4, freq="min")),
            "close": [1.0, 2.0, 1.0, 2.0] * 3,
        }
    )
    ds = make_dataset(load_bars(write_bars(frame, tmp_path / "b.csv")), lag=2, test_fraction=0.5)
    assert ds.frequency == "intraday"
    np.testing.assert_array_equal(ds.ends, [1, 2, 5, 6, 9, 10])
