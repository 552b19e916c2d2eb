import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import ConfigError, DataError, SeqpgmError
from seqpgm.market.data import (
    LoadPolicy,
    Scaler,
    load_bars,
    make_dataset,
    make_panel,
    read_bars,
    read_sectors,
    split_days,
    validate_bars,
)
from tests.market import tiny_bars, write_bars


@pytest.fixture(scope="module")
def bars_frame():
    return tiny_bars(n_sectors=1, stocks_per_sector=3, days=3)


@pytest.fixture
def clean_csv(tmp_path, bars_frame):
    return write_bars(bars_frame, tmp_path / "bars.csv")


# --- reading ---------------------------------------------------------------------------------


def test_aliases_are_mapped_and_reported(tmp_path, bars_frame):
    frame = bars_frame.rename(
        columns={"symbol": "Ticker", "timestamp": "Date", "close": "Adj Close", "volume": "VOL"}
    )
    frame["Comment"] = "x"
    report = validate_bars(write_bars(frame, tmp_path / "b.csv"))
    assert report.ok, report.format()
    assert "Ticker -> symbol" in report.renamed and "Adj Close -> close" in report.renamed
    assert "VOL -> volume" in report.renamed
    assert report.ignored == ("Comment",)
    assert report.columns == (
        "symbol",
        "timestamp",
        "open",
        "high",
        "low",
        "close",
        "volume",
        "amount",
    )


def test_exact_close_wins_over_adjusted_close(tmp_path, bars_frame):
    frame = bars_frame.assign(**{"Adj Close": bars_frame["close"] * 0.5})
    loaded, sources = read_bars(write_bars(frame, tmp_path / "b.csv"))
    np.testing.assert_allclose(loaded["close"], bars_frame["close"])
    assert "Adj Close" in sources[0].ignored


def test_date_and_time_columns_are_combined(tmp_path, bars_frame):
    frame = bars_frame.assign(
        date=bars_frame["timestamp"].dt.strftime("%Y-%m-%d"),
        time=bars_frame["timestamp"].dt.strftime("%H:%M:%S"),
    ).drop(columns="timestamp")
    loaded, _ = read_bars(write_bars(frame, tmp_path / "b.csv"))
    pd.testing.assert_series_equal(
        loaded["timestamp"], bars_frame["timestamp"].astype("datetime64[ns]"), check_names=False
    )


def test_one_file_per_symbol_named_after_it(tmp_path, bars_frame):
    folder = tmp_path / "per-symbol"
    folder.mkdir()
    for symbol, part in bars_frame.groupby("symbol"):
        write_bars(part.drop(columns="symbol"), folder / f"{symbol}.parquet")
    bars = load_bars(folder)
    assert bars.symbols == tuple(sorted(bars_frame["symbol"].unique()))
    assert len(bars.frame) == len(bars_frame) and bars.frequency == "intraday"
    assert any("file name" in line for line in bars.validation.renamed)


def test_symbols_keep_leading_zeros(tmp_path, bars_frame):
    frame = bars_frame.assign(symbol=bars_frame["symbol"].map({"S0_00": "000001"}).fillna("600000"))
    frame = frame[frame["symbol"] == "000001"]
    bars = load_bars(write_bars(frame, tmp_path / "b.csv"))
    assert bars.symbols == ("000001",)


def test_daily_bars_are_recognised(tmp_path):
    frame = tiny_bars(n_sectors=1, stocks_per_sector=2, days=40, bars_per_day=1)
    bars = load_bars(write_bars(frame, tmp_path / "daily.csv"))
    assert bars.frequency == "daily"


def test_only_symbol_timestamp_close_are_required(tmp_path, bars_frame):
    frame = bars_frame[["symbol", "timestamp", "close"]]
    bars = load_bars(write_bars(frame, tmp_path / "b.csv"))
    assert bars.columns == ("close",)
    assert make_dataset(bars, lag=5).feature_names == ("close",)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "does not exist"),
        (b"symbol,timestamp,close\nA,2015-01-05,oops\n", "not numbers"),
        (b"symbol,timestamp,close\nA,not a date,1\n", "cannot be read as dates"),
        (b"symbol,timestamp,close\n,2015-01-05,1\n", "have no symbol"),
        (b"", "not a readable CSV"),
        (b"symbol,timestamp,close\n", "hold no rows"),
        (b"symbol,timestamp,close\nA,2015-01-05,1,7\n", "more fields than the header"),
        (b"symbol,timestamp,close\nA,2015-01-05,1\nB,2015-01-05,3,4\n", "not a readable CSV"),
        (
            b"symbol,timestamp,close\nA,2015-01-05T09:31+08:00,1\nA,2015-01-05T09:32+00:00,1\n",
            "one time zone",
        ),
        (b"\xff\xfe\x00garbage\x00", "not a readable"),
    ],
)
def test_unreadable_files_are_data_errors(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(DataError, match=message):
        load_bars(path)


def test_corrupt_parquet_and_unknown_suffix(tmp_path):
    corrupt = tmp_path / "bad.parquet"
    corrupt.write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(DataError, match=r"bad\.parquet"):
        validate_bars(corrupt)
    other = tmp_path / "bars.xlsx"
    other.write_bytes(b"x")
    with pytest.raises(DataError, match="unsupported file type"):
        load_bars(other)
    empty = tmp_path / "empty-dir"
    empty.mkdir()
    with pytest.raises(DataError, match=r"holds no \.csv or \.parquet"):
        load_bars(empty)


def test_missing_required_column(tmp_path, bars_frame):
    path = write_bars(bars_frame.drop(columns="close"), tmp_path / "b.csv")
    report = validate_bars(path)
    assert not report.ok and report.problems[0].kind == "missing_columns"
    assert "close" in report.problems[0].message
    with pytest.raises(DataError, match="required column"):
        load_bars(path)


# --- validation and policies -----------------------------------------------------------------


def _corrupt(frame: pd.DataFrame, kind: str) -> pd.DataFrame:
    frame = frame.copy()
    if kind == "duplicates":
        return pd.concat([frame, frame.iloc[[10, 11]]], ignore_index=True)
    if kind == "unsorted":
        frame.iloc[[30, 31]] = frame.iloc[[31, 30]].to_numpy()
        return frame
    if kind == "nonfinite":
        frame.loc[[7, 8], "volume"] = [np.nan, np.inf]
    elif kind == "nonpositive":
        frame.loc[12, ["open", "low", "close"]] = [0.0, 0.0, 0.0]
    elif kind == "ohlc":
        frame.loc[5, "high"] = frame.loc[5, "low"] - 0.01
    elif kind == "negative_volume":
        frame.loc[20, "volume"] = -100.0
    elif kind == "gaps":
        frame = frame.drop(index=range(300, 310))
    elif kind == "late_start":
        frame = frame[~((frame["symbol"] == "S0_01") & (frame["timestamp"].dt.day == 5))]
    elif kind == "early_end":
        frame = frame[~((frame["symbol"] == "S0_02") & (frame["timestamp"].dt.day == 7))]
    return frame


EXPECTED = {
    "duplicates": 2,
    "unsorted": 1,
    "nonfinite": 2,
    "nonpositive": 1,
    "ohlc": 1,
    "negative_volume": 1,
    "gaps": 10,
    "late_start": 1,
    "early_end": 1,
}


@pytest.mark.parametrize("kind", sorted(EXPECTED))
def test_each_problem_is_found_with_count_and_first_rows(tmp_path, bars_frame, kind):
    path = write_bars(_corrupt(bars_frame, kind), tmp_path / "b.csv")
    report = validate_bars(path)
    found = {p.kind: p for p in report.problems}
    assert kind in found, report.format()
    assert found[kind].count == EXPECTED[kind]
    assert found[kind].examples, found[kind]
    assert not report.ok and "cannot be used as is" in report.format()
    if kind in {"duplicates", "nonfinite", "ohlc", "negative_volume", "nonpositive"}:
        assert "b.csv line" in found[kind].describe()


def test_clean_data_has_no_problems(clean_csv):
    report = validate_bars(clean_csv)
    assert report.ok and report.n_rows == 3 * 3 * 240 and report.frequency == "intraday"


@pytest.mark.parametrize("kind", ["duplicates", "nonpositive", "ohlc", "negative_volume"])
def test_refusing_defaults_name_the_problem_and_the_policy(tmp_path, bars_frame, kind):
    path = write_bars(_corrupt(bars_frame, kind), tmp_path / "b.csv")
    with pytest.raises(DataError, match=rf"{kind}: .*--policy {kind}=drop"):
        load_bars(path)
    bars = load_bars(path, LoadPolicy.parse([f"{kind}=drop"]))
    assert any(line.startswith(f"{kind}: dropped") for line in bars.actions)
    assert validate_bars(path).problems  # the file itself is left as it was


def test_default_policies_sort_and_drop_nonfinite(tmp_path, bars_frame):
    frame = _corrupt(_corrupt(bars_frame, "unsorted"), "nonfinite")
    bars = load_bars(write_bars(frame, tmp_path / "b.csv"))
    assert len(bars.frame) == len(bars_frame) - 2
    assert bars.frame.groupby("symbol")["timestamp"].is_monotonic_increasing.all()
    assert any("sorted" in a for a in bars.actions) and any("dropped 2" in a for a in bars.actions)


def test_ffill_uses_past_bars_only(tmp_path, bars_frame):
    frame = bars_frame.copy()
    numbers = ["open", "high", "low", "close", "volume", "amount"]
    frame.loc[[7, 8], numbers] = np.nan  # two bars lost
    frame.loc[0, "close"] = np.nan  # the first bar: nothing before it
    bars = load_bars(write_bars(frame, tmp_path / "b.csv"), LoadPolicy(nonfinite="ffill"))
    out = bars.frame.set_index(["symbol", "timestamp"])
    key = tuple(bars_frame.loc[8, ["symbol", "timestamp"]])
    assert out.loc[key, "close"] == bars_frame.loc[6, "close"]
    assert out.loc[key, "volume"] == 0.0
    assert len(bars.frame) == len(bars_frame) - 1
    assert any("dropped 1 with no earlier bar" in a for a in bars.actions)


def test_gap_policies(tmp_path, bars_frame):
    path = write_bars(_corrupt(bars_frame, "gaps"), tmp_path / "b.csv")
    kept = load_bars(path)
    assert len(kept.frame) == len(bars_frame) - 10 and any("gaps:" in a for a in kept.actions)
    filled = load_bars(path, LoadPolicy(gaps="ffill"))
    assert len(filled.frame) == len(bars_frame)
    inserted = filled.frame.iloc[300:310]
    assert (inserted["volume"] == 0).all()
    assert (inserted[["open", "high", "low"]].to_numpy() == inserted[["close"]].to_numpy()).all()
    assert (inserted["close"] == bars_frame.loc[299, "close"]).all()
    with pytest.raises(DataError, match="gaps"):
        load_bars(path, LoadPolicy(gaps="error"))


def test_delisted_symbols_kept_or_dropped(tmp_path, bars_frame):
    path = write_bars(_corrupt(bars_frame, "early_end"), tmp_path / "b.csv")
    assert "S0_02" in load_bars(path).symbols
    assert "S0_02" not in load_bars(path, LoadPolicy(early_end="drop")).symbols
    with pytest.raises(DataError, match="early_end"):
        load_bars(path, LoadPolicy(early_end="error"))


@pytest.mark.parametrize(
    ("items", "message"),
    [(["gaps=maybe"], "not valid"), (["colour=red"], "unknown policy"), (["gaps"], "KEY=VALUE")],
)
def test_bad_policies_are_config_errors(items, message):
    with pytest.raises(ConfigError, match=message):
        LoadPolicy.parse(items)


# --- samples ---------------------------------------------------------------------------------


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


def test_panel_aligns_symbols_by_the_step_predicted(tmp_path):
    frame = tiny_bars(days=5)
    frame = frame.drop(index=frame.index[(frame["symbol"] == "S0_01")][1000:1010])
    bars = load_bars(write_bars(frame, tmp_path / "b.parquet"))
    ds = make_dataset(bars, lag=10)
    panel = make_panel(ds, "test")
    assert panel.sample.shape == (panel.timestamps.size, 6)
    assert (np.diff(panel.timestamps) > np.timedelta64(0)).all()
    rows, cols = np.nonzero(panel.mask)
    samples = panel.sample[rows, cols]
    np.testing.assert_array_equal(ds.target_times(samples), panel.timestamps[rows])
    np.testing.assert_array_equal(ds.sample_symbols(samples), cols)
    assert panel.mask.sum() == ds.counts()["test"]
    labels = panel.take(ds.binary)
    assert labels.shape == panel.sample.shape and (labels[~panel.mask] == -1).all()


# --- sectors ---------------------------------------------------------------------------------


def test_sectors_become_cliques_with_normalised_weights(tmp_path):
    path = tmp_path / "sectors.csv"
    path.write_text("Symbol,Industry,Weight\nA,tech,3\nB,tech,1\nC,bank,2\nD,bank,2\nZ,bank,5\n")
    sectors = read_sectors(path, symbols=["A", "B", "C", "D", "E"])
    assert sectors.names == ("tech", "bank")
    np.testing.assert_allclose(sectors.weights[0], [0.75, 0.25])
    np.testing.assert_allclose(sectors.weights[1], [0.5, 0.5])  # Z is not in the data
    assert sectors.unassigned == ("E",) and sectors.unknown == ("Z",)
    nodes, _ = sectors.cliques(["D", "C", "B", "A"])
    np.testing.assert_array_equal(nodes[0], [3, 2])
    assert "1 symbol(s) without a sector: E" in sectors.describe()


def test_sectors_without_weights_are_uniform(tmp_path):
    path = tmp_path / "sectors.csv"
    path.write_text("symbol,sector\nA,x\nB,x\nC,x\nA,y\n")
    sectors = read_sectors(path)
    np.testing.assert_allclose(sectors.weights[0], [1 / 3] * 3)
    assert sectors.members[1] == ("A",)  # cliques may overlap


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("symbol,weight\nA,1\n", "lacks column"),
        ("symbol,sector,weight\nA,x,-1\n", "negative"),
        ("symbol,sector,weight\nA,x,\n", "missing"),
        ("symbol,sector,weight\nA,x,heavy\n", "not numbers"),
        ("symbol,sector\nA,x\nA,x\n", "listed twice"),
        ("symbol,sector,weight\nA,x,0\nB,x,0\n", "is 0"),
        ("symbol,sector\nA,\n", "lack a symbol or sector"),
    ],
)
def test_bad_sectors_files(tmp_path, text, message):
    path = tmp_path / "sectors.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=message):
        read_sectors(path)


def test_missing_sectors_file_is_an_error(tmp_path):
    with pytest.raises(SeqpgmError, match="does not exist"):
        read_sectors(tmp_path / "nope.csv")
