"""What the market commands print says what happened, and names what it leaves out."""

import pandas as pd

from seqpgm.market.data import load_bars, make_dataset, read_sectors
from seqpgm.market.stage2 import _signed
from tests.market import tiny_bars, write_bars


def test_fewer_market_features_are_said(tmp_path):
    """Bars without high trained silently on five features instead of six."""
    frame = tiny_bars(n_sectors=1, stocks_per_sector=2, days=3).drop(columns="high")
    dataset = make_dataset(load_bars(write_bars(frame, tmp_path / "b.parquet")), "market", lag=5)
    assert dataset.feature_names == ("open", "low", "close", "volume", "amount")
    assert (
        "features: the data have no high, so the market set is open, low, close, volume, "
        "amount (5 of 6 features)"
    ) in dataset.notes
    full = make_dataset(
        load_bars(write_bars(tiny_bars(1, 2, 3), tmp_path / "c.parquet")), "market", lag=5
    )
    assert not any(note.startswith("features:") for note in full.notes)


def test_a_listed_symbol_missing_from_the_data_is_named(tmp_path):
    path = tmp_path / "sectors.csv"
    pd.DataFrame({"symbol": ["A", "B", "ZZZ"], "sector": ["x", "x", "y"]}).to_csv(path, index=False)
    sectors = read_sectors(path, ("A", "B"))
    assert "1 listed symbol(s) not in the data left out: ZZZ" in sectors.describe()


def test_an_intercept_is_printed_with_its_own_sign():
    assert (
        _signed(-0.0534) == "− 0.053" and _signed(0.25) == "+ 0.250" and _signed(0.0) == "+ 0.000"
    )
