import numpy as np
import pandas as pd
import pytest
import ta

from seqpgm.errors import ConfigError, DataError
from seqpgm.market.data import load_bars, make_dataset
from seqpgm.market.indicators import (
    INDICATORS,
    WARMUP,
    compute_indicators,
    feature_frame,
    obv_mean,
)
from tests.market import tiny_bars, write_bars


@pytest.fixture(scope="module")
def bars(tmp_path_factory):
    path = tmp_path_factory.mktemp("ind") / "bars.parquet"
    return load_bars(write_bars(tiny_bars(n_sectors=1, stocks_per_sector=2, days=3), path))


def _ta_alone(day: pd.DataFrame) -> dict[str, np.ndarray]:
    """The indicators of one day computed by ta on that day alone, as the thesis did."""
    h, lo, c, v = (day[k].reset_index(drop=True) for k in ("high", "low", "close", "volume"))
    bands = ta.volatility.BollingerBands(c)
    adx = ta.trend.ADXIndicator(h, lo, c).adx().to_numpy().copy()
    adx[: 2 * 14 - 1] = np.nan
    return {
        "ao": ta.momentum.AwesomeOscillatorIndicator(h, lo).awesome_oscillator().to_numpy(),
        "mfi": ta.volume.MFIIndicator(h, lo, c, v).money_flow_index().to_numpy(),
        "cmf": ta.volume.ChaikinMoneyFlowIndicator(h, lo, c, v).chaikin_money_flow().to_numpy(),
        "obv_mean": obv_mean(c.to_numpy(), v.to_numpy()),
        "bb_high": bands.bollinger_hband().to_numpy(),
        "bb_low": bands.bollinger_lband().to_numpy(),
        "adx": adx,
        "macd": ta.trend.MACD(c).macd().to_numpy(),
    }


def test_each_day_is_computed_as_if_alone(bars):
    """The batched computation equals ta run on every (symbol, day) separately."""
    table = compute_indicators(bars.frame, "intraday")
    frame = bars.frame
    for (_, _), day in frame.groupby(["symbol", frame["timestamp"].dt.date]):
        expected = _ta_alone(day)
        for name in INDICATORS:
            got = table.loc[day.index, name].to_numpy()
            np.testing.assert_array_equal(np.isnan(got), np.isnan(expected[name]), err_msg=name)
            np.testing.assert_allclose(got, expected[name], rtol=1e-9, atol=1e-9, err_msg=name)


def test_warm_up_lengths(bars):
    table = compute_indicators(bars.frame, "intraday")
    first_day = table.iloc[:240]
    leading_nans = {name: int(np.argmax(first_day[name].notna())) for name in INDICATORS}
    assert leading_nans == {
        "ao": 33, "mfi": 13, "cmf": 19, "obv_mean": 9, "bb_high": 19, "bb_low": 19,
        "adx": 27, "macd": 25,
    }  # fmt: skip
    assert max(leading_nans.values()) == WARMUP


def test_adx_warm_up_zeros_are_missing(bars):
    table = compute_indicators(bars.frame, "intraday")
    assert table["adx"].iloc[: 2 * 14 - 1].isna().all()
    raw = ta.trend.ADXIndicator(
        *(bars.frame[k].iloc[:240].reset_index(drop=True) for k in ("high", "low", "close"))
    ).adx()
    assert (raw.iloc[: 2 * 14 - 1] == 0).all()  # what ta gives, and why it is masked


def test_obv_mean_by_hand():
    close = np.array([10.0, 11.0, 11.0, 10.5, 12.0])
    volume = np.array([100.0, 200.0, 300.0, 400.0, 500.0])
    got = obv_mean(close, volume, window=2)
    # signed volume: 0 (first), +200, 0 (unchanged), −400, +500
    np.testing.assert_allclose(got, [np.nan, 100.0, 100.0, -200.0, 50.0])


def test_daily_bars_use_the_whole_series(tmp_path):
    daily = load_bars(write_bars(tiny_bars(days=60, bars_per_day=1), tmp_path / "d.parquet"))
    table = compute_indicators(daily.frame, "daily")
    one = daily.frame[daily.frame["symbol"] == daily.symbols[0]]
    np.testing.assert_allclose(
        table.loc[one.index, "macd"], ta.trend.MACD(one["close"].reset_index(drop=True)).macd()
    )
    features = feature_frame(daily.frame, "indicator", "daily")
    assert (~features.keep).sum() == WARMUP * 6


def test_feature_sets(bars):
    market = feature_frame(bars.frame, "market", "intraday")
    assert market.names == ("open", "high", "low", "close", "volume", "amount")
    assert market.keep.all()
    indicator = feature_frame(bars.frame, "indicator", "intraday")
    assert indicator.names == (*market.names, *INDICATORS)
    assert (~indicator.keep).sum() == WARMUP * 2 * 3
    assert np.isfinite(indicator.values[indicator.keep]).all()
    ds = make_dataset(bars, "indicator", lag=20)
    assert len(ds.feature_names) == 14 and len(ds) == 2 * 3 * (240 - WARMUP - 20)


def test_indicator_set_names_the_missing_column(tmp_path):
    frame = tiny_bars(n_sectors=1, stocks_per_sector=1, days=2).drop(columns=["volume", "amount"])
    bars = load_bars(write_bars(frame, tmp_path / "novol.csv"))
    with pytest.raises(DataError, match="has no volume"):
        make_dataset(bars, "indicator")
    assert make_dataset(bars, "market").feature_names == ("open", "high", "low", "close")
    with pytest.raises(ConfigError, match="features must be one of"):
        feature_frame(bars.frame, "fundamentals", "intraday")


def test_undefined_money_flow_gets_neutral_values(tmp_path):
    frame = tiny_bars(n_sectors=1, stocks_per_sector=1, days=2)
    quiet = frame.index[100:140]  # 40 bars without trade: no volume, no price change
    frame.loc[quiet, ["open", "high", "low", "close"]] = frame.loc[99, "close"]
    frame.loc[quiet, ["volume", "amount"]] = 0.0
    bars = load_bars(write_bars(frame, tmp_path / "quiet.parquet"))
    features = feature_frame(bars.frame, "indicator", "intraday")
    table = dict(zip(features.names, features.values[139], strict=True))
    assert table["mfi"] == 50.0 and table["cmf"] == 0.0
    assert any("neutral value" in note for note in features.notes)
