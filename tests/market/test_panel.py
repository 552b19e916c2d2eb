"""Panels (steps × symbols) and sectors files."""

import numpy as np
import pytest

from seqpgm.errors import DataError, SeqpgmError
from seqpgm.market.data import load_bars, make_dataset, make_panel, read_sectors
from tests.market import tiny_bars, write_bars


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
