"""Loading with policies: what each policy does and says."""

import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import ConfigError, DataError
from seqpgm.market.data import LoadPolicy, load_bars, make_dataset, validate_bars
from tests.market import corrupt, tiny_bars, write_bars


@pytest.mark.parametrize("kind", ["duplicates", "nonpositive", "ohlc", "negative_volume"])
def test_refusing_defaults_name_the_problem_and_the_policy(tmp_path, bars_frame, kind):
    path = write_bars(corrupt(bars_frame, kind), tmp_path / "b.csv")
    with pytest.raises(DataError, match=rf"{kind}: .*--policy {kind}=drop"):
        load_bars(path)
    bars = load_bars(path, LoadPolicy.parse([f"{kind}=drop"]))
    assert any(line.startswith(f"{kind}: dropped") for line in bars.actions)
    assert validate_bars(path).problems  # the file itself is left as it was


def test_default_policies_sort_and_drop_nonfinite(tmp_path, bars_frame):
    frame = corrupt(corrupt(bars_frame, "unsorted"), "nonfinite")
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
    path = write_bars(corrupt(bars_frame, "gaps"), tmp_path / "b.csv")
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
    path = write_bars(corrupt(bars_frame, "early_end"), tmp_path / "b.csv")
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


def test_rows_without_a_timestamp_are_refused_or_dropped_and_said(tmp_path):
    daily = tiny_bars(n_sectors=1, stocks_per_sector=2, days=30, bars_per_day=1)
    blank = daily.copy()
    blank["timestamp"] = blank["timestamp"].astype(str)
    blank.loc[[3, 40], "timestamp"] = ""
    path = write_bars(blank, tmp_path / "b.csv")
    with pytest.raises(DataError, match=r"missing_timestamp: 2 row\(s\) without a timestamp"):
        load_bars(path)
    bars = load_bars(path, LoadPolicy(missing_timestamp="drop"))
    assert len(bars.frame) == len(daily) - 2
    assert bars.actions[0].startswith("missing_timestamp: dropped 2 row(s) without a timestamp")
    # Those rows once became the last 'day' and moved every test sample into training.
    ds = make_dataset(bars, lag=5)
    clean = make_dataset(
        load_bars(write_bars(daily.drop(index=[3, 40]), tmp_path / "c.csv")), lag=5
    )
    np.testing.assert_array_equal(ds.days, clean.days)
    assert ds.counts() == clean.counts() and ds.counts()["test"] > 0


def test_every_refused_problem_is_reported_at_once(tmp_path, bars_frame):
    frame = corrupt(corrupt(corrupt(bars_frame, "ohlc"), "negative_volume"), "duplicates")
    path = write_bars(frame, tmp_path / "b.csv")
    with pytest.raises(DataError) as caught:
        load_bars(path)
    lines = str(caught.value).splitlines()
    assert lines[0] == f"{path}: 3 problems that the load policy refuses:"
    assert [line.split(":")[0].strip() for line in lines[1:]] == [
        "duplicates",
        "ohlc",
        "negative_volume",
    ]
    for line, kind in zip(lines[1:], ("duplicates", "ohlc", "negative_volume"), strict=True):
        assert line.endswith(f"; pass --policy {kind}=drop to drop them")
    # Accepting two of them leaves the third.
    with pytest.raises(DataError, match=r"^[^\n]*negative_volume: 1 row"):
        load_bars(path, LoadPolicy(duplicates="drop", ohlc="drop"))


def test_dropping_duplicates_says_how_many_differed(tmp_path, bars_frame):
    again = bars_frame.iloc[[10, 11]].copy()
    again.loc[again.index[0], "volume"] += 5.0
    path = write_bars(pd.concat([bars_frame, again], ignore_index=True), tmp_path / "b.csv")
    bars = load_bars(path, LoadPolicy(duplicates="drop"))
    assert len(bars.frame) == len(bars_frame)
    assert bars.frame.loc[10, "volume"] == bars_frame.loc[10, "volume"]  # the first row is kept
    (line,) = [a for a in bars.actions if a.startswith("duplicates")]
    assert line == (
        "duplicates: dropped 2 duplicated (symbol, timestamp) row(s), 1 of them with values "
        "that differ from the row they repeat; the first row of each (symbol, timestamp) is kept"
    )


def test_mixed_frequency_is_refused_or_dropped(tmp_path):
    daily = tiny_bars(n_sectors=1, stocks_per_sector=3, days=30, bars_per_day=1)
    stray = daily.iloc[[5]].assign(timestamp=daily["timestamp"].iloc[5] + pd.Timedelta("14h"))
    path = write_bars(pd.concat([daily, stray], ignore_index=True), tmp_path / "d.csv")
    with pytest.raises(DataError, match=r"mixed_frequency: 1 intraday row.*=drop to drop them"):
        load_bars(path)
    bars = load_bars(path, LoadPolicy(mixed_frequency="drop"))
    assert bars.frequency == "daily" and len(bars.frame) == len(daily)
    assert any(a.startswith("mixed_frequency: dropped 1 intraday row") for a in bars.actions)
    assert len(make_dataset(bars, lag=5)) == 3 * (30 - 5)


def test_new_policy_keys_parse():
    policy = LoadPolicy.parse(["missing_timestamp=drop", "mixed_frequency=drop"])
    assert policy.missing_timestamp == "drop" and policy.mixed_frequency == "drop"
    assert list(LoadPolicy().to_dict())[:2] == ["missing_timestamp", "unsorted"]
    with pytest.raises(ConfigError, match="mixed_frequency='keep' is not valid"):
        LoadPolicy(mixed_frequency="keep")
