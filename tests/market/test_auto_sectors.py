"""--sectors auto: clusters of the training days' return correlations."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import ConfigError
from seqpgm.market.auto_sectors import (
    auto_sectors,
    cluster_correlations,
    pairwise_correlation,
    sectors_frame,
)
from seqpgm.market.data import LoadPolicy, load_bars
from seqpgm.market.synthetic import synthesize
from tests.market import write_bars


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    market = synthesize(n_sectors=3, stocks_per_sector=5, days=6, seed=4)
    path = write_bars(market.bars, tmp_path_factory.mktemp("auto") / "bars.parquet")
    bars = load_bars(path)
    days = np.unique(bars.frame["timestamp"].to_numpy().astype("datetime64[D]"))
    return bars, days, market.structure


def _partition(groups):
    return {frozenset(g) for g in groups}


@pytest.mark.parametrize("n_clusters", [None, 3])
def test_auto_sectors_recover_the_planted_sectors(planted, n_clusters):
    bars, days, structure = planted
    found = auto_sectors(bars, days[:4], n_clusters)
    truth = {}
    for symbol, sector in zip(structure.symbols, structure.sector, strict=True):
        truth.setdefault(sector, []).append(symbol)
    assert _partition(found.sectors.members) == _partition(truth.values())
    assert found.chosen_by == ("largest gap" if n_clusters is None else "requested")
    assert found.sectors.names == ("auto-01", "auto-02", "auto-03")
    assert "S0_00" in found.sectors.members[0]  # numbered by their first symbol
    assert "3 cluster(s)" in found.describe()


def test_auto_sectors_read_the_training_days_only(planted):
    bars, days, _ = planted
    frame = bars.frame.copy()
    later = np.isin(frame["timestamp"].to_numpy().astype("datetime64[D]"), days[4:])
    rng = np.random.default_rng(0)
    frame.loc[later, "close"] = frame.loc[later, "close"].to_numpy() * rng.uniform(
        0.9, 1.1, later.sum()
    )
    other = dataclasses.replace(bars, frame=frame)
    first, second = auto_sectors(bars, days[:4]), auto_sectors(other, days[:4])
    assert first.sectors.members == second.sectors.members
    np.testing.assert_array_equal(first.heights, second.heights)


def test_cluster_correlations_on_a_hand_made_matrix():
    corr = np.full((5, 5), 0.05)
    corr[np.ix_([0, 2, 4], [0, 2, 4])] = 0.8
    corr[np.ix_([1, 3], [1, 3])] = 0.6
    np.fill_diagonal(corr, 1.0)
    labels, heights, chosen_by = cluster_correlations(corr)
    assert labels.tolist() == [0, 1, 0, 1, 0] and chosen_by == "largest gap"
    assert heights[-1] == pytest.approx(0.95)  # average linkage: 1 − 0.05
    assert cluster_correlations(corr, 5)[0].tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(ConfigError, match="n_sectors must lie in 1 … 5"):
        cluster_correlations(corr, 6)


def test_the_clusters_are_a_sectors_file(planted, tmp_path):
    from seqpgm.market.data import read_sectors

    bars, days, _ = planted
    found = auto_sectors(bars, days[:4])
    sectors_frame(found.sectors).to_csv(tmp_path / "s.csv", index=False)
    again = read_sectors(tmp_path / "s.csv", bars.symbols)
    assert again.names == found.sectors.names and again.members == found.sectors.members


def test_pairwise_correlation_is_pandas_pairwise_complete():
    rng = np.random.default_rng(3)
    table = rng.normal(size=(200, 5))
    table[:, 1] = table[:, 0] * 2 + rng.normal(scale=0.1, size=200)
    table[rng.random((200, 5)) < 0.2] = np.nan
    table[:150, 4] = np.nan  # a late start: 50 rows, fewer common rows with the others
    corr, short = pairwise_correlation(table, min_overlap=45)
    reference = pd.DataFrame(table).corr(min_periods=45).to_numpy()
    off_diagonal = ~np.eye(5, dtype=bool)
    assert short == int(np.isnan(reference[off_diagonal]).sum()) // 2 == 4  # column 4's pairs
    expected = np.nan_to_num(reference, nan=0.0)
    np.fill_diagonal(expected, 1.0)  # a symbol is itself, however few its blocks
    np.testing.assert_allclose(corr, expected, atol=1e-12)


def test_a_late_starting_symbol_is_correlated_over_the_days_it_has(tmp_path):
    """GOOG and GOOGL (ρ = 1.00 over the days both had) came out at 0.44, in two clusters:
    the days before GOOGL started counted as zero returns."""
    market = synthesize(n_sectors=3, stocks_per_sector=4, days=8, seed=2)
    frame = market.bars
    twin = frame[frame["symbol"] == "S1_01"].assign(symbol="S1_01B")
    # the twin starts on the 6th of the 8 days: 2 of its days are training days here
    days = np.unique(frame["timestamp"].to_numpy().astype("datetime64[D]"))
    twin = twin[twin["timestamp"].to_numpy().astype("datetime64[D]") >= days[5]]
    path = write_bars(pd.concat([frame, twin], ignore_index=True), tmp_path / "bars.parquet")
    bars = load_bars(path, LoadPolicy())  # late starts are kept by default
    found = auto_sectors(bars, days[:7], n_clusters=3)
    index = {s: i for i, s in enumerate(bars.symbols)}
    assert found.correlations[index["S1_01"], index["S1_01B"]] == pytest.approx(1.0)
    together = [m for m in found.sectors.members if "S1_01" in m]
    assert "S1_01B" in together[0]
