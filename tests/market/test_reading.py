"""Reading bar files: aliases, types, files per symbol, unreadable input."""

import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import ConfigError, DataError
from seqpgm.market.data import load_bars, make_dataset, read_bars, validate_bars
from tests.market import tiny_bars, write_bars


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
            "--tz",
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


# --- blank timestamps --------------------------------------------------------------------------


def test_blank_timestamps_are_read_as_missing_not_as_errors(tmp_path):
    path = tmp_path / "b.csv"
    path.write_text("symbol,timestamp,close\nA,2015-01-05,1\nA,,2\nA,  ,3\nA,2015-01-06,4\n")
    frame, _ = read_bars(path)
    assert frame["timestamp"].isna().tolist() == [False, True, True, False]


def test_blank_date_or_time_of_a_date_time_pair_is_missing(tmp_path):
    path = tmp_path / "b.csv"
    path.write_text("symbol,date,time,close\nA,2015-01-05,09:31,1\nA,,09:32,2\nA,2015-01-05,,3\n")
    frame, _ = read_bars(path)
    assert frame["timestamp"].isna().tolist() == [False, True, True]


# --- time zones --------------------------------------------------------------------------------


def _sessions(days: str, zone: str, start: str, minutes: int) -> pd.DatetimeIndex:
    """UTC instants of ``minutes`` one-minute bars from ``start`` local time on each weekday."""
    local = [
        pd.date_range(f"{day:%Y-%m-%d} {start}", periods=minutes, freq="min", tz=zone)
        for day in pd.bdate_range(*days.split(".."))
    ]
    return local[0].append(local[1:]).tz_convert("UTC")


def _frame(stamps) -> pd.DataFrame:
    close = 100.0 + np.arange(len(stamps)) % 7
    return pd.DataFrame({"symbol": "A", "timestamp": stamps, "close": close})


# New York moved to daylight-saving time on Sunday 2015-03-08: 09:30 is 14:30 UTC before, 13:30
# after.
NY = _sessions("2015-03-05..2015-03-10", "America/New_York", "09:30", 30)


def _first_bars(frame: pd.DataFrame) -> list[str]:
    stamps = frame["timestamp"]
    return sorted(set(stamps.groupby(stamps.dt.normalize()).min().dt.strftime("%H:%M")))


@pytest.mark.parametrize(
    "text",
    [
        NY.strftime("%Y-%m-%dT%H:%M:%SZ"),
        NY.strftime("%Y-%m-%d %H:%M:%S UTC"),
        NY.tz_convert("America/New_York").strftime("%Y-%m-%dT%H:%M:%S%z"),  # -0500, -0400
        NY.tz_convert("America/New_York").strftime("%Y-%m-%dT%H:%M:%S")
        + np.where(np.less(NY, pd.Timestamp("2015-03-08 07:00", tz="UTC")), "-05:00", "-04:00"),
    ],
)
def test_a_file_across_a_dst_change_works_with_the_zone(tmp_path, text):
    path = write_bars(_frame(text), tmp_path / "ny.csv")
    bars = load_bars(path, tz="America/New_York")
    assert _first_bars(bars.frame) == ["09:30"] and bars.frequency == "intraday"
    assert len(bars.frame) == len(NY)
    assert any("converted to America/New_York" in line for line in bars.actions)
    report = validate_bars(path, tz="America/New_York")
    assert report.ok and any("converted to America/New_York" in n for n in report.notes)


def test_several_offsets_without_the_zone_are_refused_naming_tz(tmp_path):
    text = NY.tz_convert("America/New_York").strftime("%Y-%m-%dT%H:%M:%S%z")
    path = write_bars(_frame(text), tmp_path / "ny.csv")
    for call in (load_bars, validate_bars, read_bars):
        with pytest.raises(DataError, match=r"2 different UTC offsets .* --tz"):
            call(path)


def test_one_zone_without_tz_keeps_its_wall_clock_and_says_so(tmp_path):
    path = write_bars(_frame(NY.strftime("%Y-%m-%dT%H:%M:%SZ")), tmp_path / "utc.csv")
    bars = load_bars(path)
    # The UTC wall clock: the session moves by an hour at the change, no day is split.
    assert _first_bars(bars.frame) == ["13:30", "14:30"]
    assert any("given in UTC" in line and "--tz" in line for line in bars.actions)


def test_a_session_over_midnight_without_the_zone_is_refused(tmp_path):
    # Sydney opens at 10:00 AEDT = 23:00 UTC the day before: UTC days split every session.
    sydney = _sessions("2015-03-02..2015-03-04", "Australia/Sydney", "10:00", 120)
    path = write_bars(_frame(sydney.strftime("%Y-%m-%dT%H:%M:%SZ")), tmp_path / "syd.csv")
    with pytest.raises(DataError, match=r"runs over midnight \(A 2015-03-01 23:59:00 → .*--tz"):
        validate_bars(path)
    bars = load_bars(path, tz="Australia/Sydney")
    assert _first_bars(bars.frame) == ["10:00"]
    assert bars.frame["timestamp"].dt.normalize().nunique() == 3


def test_tz_aware_parquet(tmp_path):
    path = write_bars(_frame(NY.tz_convert("America/New_York")), tmp_path / "ny.parquet")
    own = load_bars(path)  # its own zone's wall clock
    assert _first_bars(own.frame) == ["09:30"]
    assert any("given in America/New_York" in line for line in own.actions)
    utc = load_bars(path, tz="UTC")
    assert _first_bars(utc.frame) == ["13:30", "14:30"]
    assert utc.frame["timestamp"].dtype == "datetime64[ns]"


def test_naive_times_stay_as_they_are(tmp_path, bars_frame):
    path = write_bars(bars_frame, tmp_path / "b.csv")
    bars = load_bars(path, tz="Asia/Shanghai")
    np.testing.assert_array_equal(
        bars.frame["timestamp"].to_numpy(), bars_frame["timestamp"].to_numpy()
    )
    assert any("carry no time zone" in line for line in bars.actions)
    assert load_bars(path).actions == ()


@pytest.mark.parametrize("tz", ["America/NewYork", "Mars/Olympus", "", "+08:00"])
def test_unknown_zones_are_config_errors(tmp_path, bars_frame, tz):
    path = write_bars(bars_frame, tmp_path / "b.csv")
    with pytest.raises(ConfigError, match="time zone"):
        load_bars(path, tz=tz)
    with pytest.raises(ConfigError, match="did you mean America/New_York"):
        validate_bars(path, tz="America/NewYork")


def test_aware_and_naive_timestamps_in_one_file_are_refused(tmp_path):
    path = tmp_path / "b.csv"
    path.write_text("symbol,timestamp,close\nA,2015-01-05 09:31+08:00,1\nA,2015-01-05 09:32,1\n")
    with pytest.raises(DataError, match=r"1 timestamp\(s\) carry a time zone .* and 1 do not"):
        read_bars(path)


def test_aware_and_naive_files_in_one_directory_are_refused(tmp_path):
    folder = tmp_path / "bars"
    folder.mkdir()
    (folder / "A.csv").write_text("timestamp,close\n2015-01-05 09:31Z,1\n")
    (folder / "B.csv").write_text("timestamp,close\n2015-01-05 09:31,1\n")
    with pytest.raises(DataError, match=r"A.csv give.* with a time zone, B.csv without"):
        read_bars(folder)


# --- directories -------------------------------------------------------------------------------


def test_files_that_are_not_bar_files_are_skipped_and_listed(tmp_path, bars_frame):
    folder = tmp_path / "market"
    folder.mkdir()
    write_bars(bars_frame, folder / "bars.parquet")
    (folder / "sectors.csv").write_text("symbol,sector,weight\nS0_00,x,1\n")
    (folder / "notes.csv").write_text("date,comment\n2015-01-05,holiday\n")
    bars = load_bars(folder)
    assert len(bars.frame) == len(bars_frame)  # nothing merged
    (skipped,) = [line for line in bars.actions if line.startswith("skipped")]
    assert skipped.startswith("skipped 2 file(s) that are not bar files: notes.csv")
    assert "sectors.csv (columns symbol, sector, weight: no timestamp or close)" in skipped
    assert "notes.csv (columns date, comment: no close)" in skipped
    report = validate_bars(folder)
    assert report.ok and report.n_files == 1 and skipped in report.notes
    assert f"note: {skipped}" in report.format()


def test_a_directory_without_bar_files_is_an_error(tmp_path):
    (tmp_path / "sectors.csv").write_text("symbol,sector\nA,x\n")
    with pytest.raises(DataError, match=r"holds no bar files .* skipped: sectors.csv"):
        load_bars(tmp_path)


def test_a_single_file_without_a_close_is_a_problem_not_skipped(tmp_path, bars_frame):
    path = write_bars(bars_frame.drop(columns="close"), tmp_path / "b.csv")
    assert validate_bars(path).problems[0].kind == "missing_columns"


# --- adjusted prices ---------------------------------------------------------------------------


def _split_stock(n: int = 12, split_at: int = 6) -> pd.DataFrame:
    """Daily bars with a 2:1 split: raw prices halve at ``split_at``; the adjusted close not."""
    adjusted = 50.0 + np.arange(n, dtype=float)
    raw = adjusted * np.where(np.arange(n) < split_at, 2.0, 1.0)
    return pd.DataFrame(
        {
            "Date": pd.bdate_range("2015-01-05", periods=n),
            "Open": raw * 0.995,
            "High": raw * 1.01,
            "Low": raw * 0.99,
            "Close": raw,
            "Adj Close": adjusted,
            "Volume": 1000.0,
        }
    )


@pytest.mark.parametrize("header", ["Adj Close", "adj_close", "adj close", "AdjClose"])
def test_adjust_scales_prices_by_adj_over_close(tmp_path, header):
    frame = _split_stock().rename(columns={"Adj Close": header})
    path = write_bars(frame, tmp_path / "SPLIT.csv")
    bars = load_bars(path, adjust=True)
    factor = frame[header] / frame["Close"]
    for raw, name in (("Open", "open"), ("High", "high"), ("Low", "low"), ("Close", "close")):
        np.testing.assert_allclose(bars.frame[name], frame[raw] * factor, rtol=1e-12)
    np.testing.assert_array_equal(bars.frame["volume"], frame["Volume"])
    np.testing.assert_allclose(bars.frame["close"], frame[header])
    assert bars.frame["close"].pct_change().min() > -0.1  # the split is no crash
    (note,) = [line for line in bars.actions if "back-adjusted" in line]
    assert f"by {header} / close (factors 0.5 .. 1;" in note
    assert header not in bars.validation.ignored


def test_without_adjust_the_adjusted_close_is_not_used_and_said(tmp_path):
    frame = _split_stock()
    bars = load_bars(write_bars(frame, tmp_path / "SPLIT.csv"))
    np.testing.assert_array_equal(bars.frame["close"], frame["Close"])
    assert "Adj Close" in bars.validation.ignored
    assert any("'Adj Close' (an adjusted close) is not used" in a for a in bars.actions)


def test_adjust_with_unusable_factors_says_how_many(tmp_path):
    frame = _split_stock()
    frame.loc[3, "Adj Close"] = np.nan
    path = write_bars(frame, tmp_path / "SPLIT.csv")
    bars = load_bars(path, adjust=True)
    assert len(bars.frame) == len(frame) - 1  # the NaN row: the nonfinite default drops it
    assert any("1 row(s) lack a usable factor" in line for line in bars.actions)


def test_only_an_adjusted_close_explains_the_ohlc_problem(tmp_path):
    frame = _split_stock().drop(columns="Close")
    path = write_bars(frame, tmp_path / "SPLIT.csv")
    (problem,) = validate_bars(path).problems
    assert problem.kind == "ohlc" and problem.count == 6
    assert "the close is the adjusted close 'Adj Close' (the file has no raw close)" in (
        problem.message
    )
    assert "pass --adjust" in problem.message
    with pytest.raises(
        DataError, match=r"needs a raw close and an adjusted close.*only 'Adj Close'"
    ):
        load_bars(path, adjust=True)


def test_adjust_without_an_adjusted_close_is_an_error(tmp_path, bars_frame):
    path = write_bars(bars_frame, tmp_path / "b.csv")
    with pytest.raises(DataError, match="no adjusted close; leave --adjust out"):
        validate_bars(path, adjust=True)
