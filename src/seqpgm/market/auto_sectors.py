"""Sectors without a sector list: cliques clustered from the training days' return correlations.

The thesis takes its cliques from an industry classification (§5.2.2) and names reducing that
domain knowledge as a future direction (§5.5). ``--sectors auto`` replaces the list by
agglomerative clustering (average linkage) of the symbols on the distance 1 − ρ_ij, ρ_ij the
correlation of their log returns over the training days only (nothing of the validation or
test days is read).

Returns are summed over blocks of ``horizon`` bars of one day before correlating: at the bar
scale the planted (and real) lead-lag delays and non-synchronous trading hide much of the
co-movement of a sector (the Epps effect), and a block of 9 minutes spans the ≈ 4-minute
information diffusion that §5.4.3 cites when it chooses P = 9. Each pair of symbols is
correlated over the blocks both have returns in (pairwise-complete), so a symbol that starts
late or has holes is compared on the periods it traded, not on zeros; a pair with fewer than
:data:`MIN_OVERLAP` common blocks counts as uncorrelated (no evidence either way). Without a
requested number of clusters, the dendrogram is cut where its merge heights jump most.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.errors import ConfigError, DataError
from seqpgm.market.data import Bars, Sectors

__all__ = [
    "DEFAULT_HORIZON",
    "MIN_OVERLAP",
    "AutoSectors",
    "auto_sectors",
    "cluster_correlations",
    "pairwise_correlation",
    "sectors_frame",
]

DEFAULT_HORIZON = 9
"""Bars per block of summed returns for intraday data (P = 9 of §5.4.3); daily data use 1."""

MIN_OVERLAP = 20
"""Common blocks a pair of symbols needs for its correlation to count (else ρ = 0)."""


@dataclass(frozen=True)
class AutoSectors:
    """Clusters found, as sectors, and how they were found.

    Attributes
    ----------
    sectors : Sectors
        One sector per cluster (``auto-01`` …, numbered by their first symbol), members
        weighted uniformly (no index weights without an index).
    n_blocks : int
        Blocks of returns the correlations were computed over.
    heights : ndarray, shape (S − 1,)
        Merge heights (distance 1 − ρ) of the dendrogram, increasing.
    chosen_by : str
        ``'requested'`` or ``'largest gap'``.
    correlations : ndarray, shape (S, S)
        The pairwise-complete ρ clustered on, symbols in the order of ``bars.symbols``.
    n_short_pairs : int
        Pairs of symbols with fewer than :data:`MIN_OVERLAP` common blocks (taken as ρ = 0).
    """

    sectors: Sectors
    n_blocks: int
    heights: NDArray[np.float64]
    chosen_by: str
    correlations: NDArray[np.float64]
    n_short_pairs: int = 0

    def describe(self) -> str:
        """One line for the command line."""
        sizes = ", ".join(str(len(m)) for m in self.sectors.members)
        short = (
            f"; {self.n_short_pairs} pair(s) of symbols share fewer than {MIN_OVERLAP} blocks "
            "and count as uncorrelated"
            if self.n_short_pairs
            else ""
        )
        return (
            f"auto sectors: {len(self.sectors.names)} cluster(s) ({self.chosen_by}) of sizes "
            f"{sizes}, from the return correlations of {self.n_blocks:,} blocks of the "
            f"training days (each pair over the blocks both symbols have){short}"
        )


def _block_returns(
    bars: Bars, days: NDArray[np.datetime64], horizon: int
) -> tuple[NDArray[np.float64], int]:
    """Log returns summed per (block of ``horizon`` bars of a day, symbol) on ``days``.

    NaN where a symbol has no return in a block (it had not started, had ended, or had no
    bar there): a missing bar is no observation, not a zero return.
    """
    frame = bars.frame
    stamps = frame["timestamp"].to_numpy()
    day = stamps.astype("datetime64[D]")
    # Bars are sorted by symbol: codes in order of appearance index bars.symbols.
    codes = pd.factorize(frame["symbol"].to_numpy())[0]
    log_close = np.log(frame["close"].to_numpy(dtype=np.float64))
    returns = np.diff(log_close, prepend=np.nan)
    # A return across symbols, or across days for intraday bars (the overnight gap), is none.
    first = np.ones(len(frame), dtype=bool)
    first[1:] = codes[1:] != codes[:-1]
    if bars.frequency == "intraday":
        first[1:] |= day[1:] != day[:-1]
    keep = ~first & np.isin(day, days)
    if not keep.any():
        raise DataError(
            f"{bars.source}: the training days hold no return to cluster the symbols by "
            "(--sectors auto needs at least two bars of a symbol on a training day)"
        )
    steps, step = np.unique(stamps[keep], return_inverse=True)
    step_day = steps.astype("datetime64[D]")
    new_day = np.ones(steps.size, dtype=bool)
    new_day[1:] = step_day[1:] != step_day[:-1]
    starts = np.flatnonzero(new_day)
    position = np.arange(steps.size) - starts[np.cumsum(new_day) - 1]
    block_of_step = np.cumsum(new_day | (position % horizon == 0)) - 1
    n_blocks = int(block_of_step[-1]) + 1
    where = (block_of_step[step], codes[keep])
    table = np.zeros((n_blocks, len(bars.symbols)))
    np.add.at(table, where, returns[keep])
    seen = np.zeros(table.shape, dtype=np.int64)
    np.add.at(seen, where, 1)
    table[seen == 0] = np.nan
    return table, n_blocks


def pairwise_correlation(
    table: NDArray[np.float64], min_overlap: int = MIN_OVERLAP
) -> tuple[NDArray[np.float64], int]:
    """Pairwise-complete ρ of the columns of ``table`` (NaN: not observed).

    Each pair is correlated over the rows where both are observed, with that overlap's own
    means (as ``pandas.DataFrame.corr`` does), in a few matrix products. A pair with fewer
    than ``min_overlap`` common rows, or a column constant over the overlap, gets ρ = 0.

    Returns
    -------
    corr : ndarray, shape (S, S)
        1 on the diagonal.
    n_short : int
        Pairs (i < j) with too small an overlap.
    """
    present = ~np.isnan(table)
    x = np.where(present, table, 0.0)
    m = present.astype(np.float64)
    n = m.T @ m  # common rows of each pair
    sx = x.T @ m  # Σ x_i over the rows where j is observed too
    sxx = (x * x).T @ m
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_i = sx / n
        cov = x.T @ x - sx * mean_i.T
        var_i = sxx - sx * mean_i
        denominator = np.sqrt(var_i * var_i.T)
        corr = np.where(denominator > 1e-300, cov / denominator, 0.0)
    short = n < max(int(min_overlap), 2)
    corr[short] = 0.0
    np.fill_diagonal(corr, 1.0)
    n_short = int(np.triu(short, k=1).sum())
    return np.clip(corr, -1.0, 1.0), n_short


def cluster_correlations(
    corr: NDArray[np.float64], n_clusters: int | None = None
) -> tuple[NDArray[np.int64], NDArray[np.float64], str]:
    """Average-linkage clusters of symbols on the distance 1 − ρ.

    Parameters
    ----------
    corr : ndarray, shape (S, S)
        Correlations, symmetric, 1 on the diagonal.
    n_clusters : int, optional
        Clusters wanted (1 … S); by default the cut above the merge that is followed by the
        largest jump of the merge heights.

    Returns
    -------
    labels : ndarray of int64, shape (S,)
        Cluster 0 … G − 1 of every symbol, numbered by their first symbol.
    heights : ndarray, shape (S − 1,)
        Merge heights of the dendrogram.
    chosen_by : str
        ``'requested'`` or ``'largest gap'``.
    """
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    n = corr.shape[0]
    if n_clusters is not None and not 1 <= n_clusters <= n:
        raise ConfigError(f"n_sectors must lie in 1 … {n} (the symbols), got {n_clusters}")
    if n == 1:
        return np.zeros(1, dtype=np.int64), np.zeros(0), "requested" if n_clusters else "one"
    distance = 1.0 - corr
    np.fill_diagonal(distance, 0.0)
    tree = linkage(squareform((distance + distance.T) / 2, checks=False), method="average")
    heights = tree[:, 2]
    chosen_by = "requested"
    if n_clusters is None:
        chosen_by = "largest gap"
        # Cutting between merge k and k + 1 leaves n − k − 1 clusters; one cluster when the
        # last merge is no higher than the others (n = 2, or no structure at all).
        gaps = np.diff(heights)
        n_clusters = n - int(np.argmax(gaps)) - 1 if gaps.size and gaps.max() > 0 else 1
    raw = fcluster(tree, t=n_clusters, criterion="maxclust")
    _, first, inverse = np.unique(raw, return_index=True, return_inverse=True)
    labels = np.argsort(np.argsort(first))[inverse].astype(np.int64)  # by first symbol
    return labels, heights, chosen_by


def auto_sectors(
    bars: Bars,
    training_days: NDArray[np.datetime64],
    n_clusters: int | None = None,
    horizon: int | None = None,
) -> AutoSectors:
    """Cluster the symbols of ``bars`` by their return correlations on ``training_days``.

    Parameters
    ----------
    bars : Bars
        The loaded data (:func:`~seqpgm.market.load_bars`).
    training_days : ndarray of datetime64, shape (D,)
        The days whose returns are used (the training split; nothing else is read).
    n_clusters : int, optional
        See :func:`cluster_correlations`.
    horizon : int, optional
        Bars per block of summed returns: :data:`DEFAULT_HORIZON` for intraday data, 1 for
        daily data.

    Returns
    -------
    AutoSectors

    Raises
    ------
    DataError
        When the training days hold no returns.
    ConfigError
        For ``n_clusters`` outside 1 … S or a ``horizon`` < 1.
    """
    if horizon is None:
        horizon = DEFAULT_HORIZON if bars.frequency == "intraday" else 1
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ConfigError(f"horizon must be a positive integer, got {horizon!r}")
    days = np.unique(np.asarray(training_days).astype("datetime64[D]"))
    table, n_blocks = _block_returns(bars, days, horizon)
    corr, n_short = pairwise_correlation(table)
    labels, heights, chosen_by = cluster_correlations(corr, n_clusters)
    symbols = np.asarray(bars.symbols, dtype=object)
    members = tuple(tuple(str(s) for s in symbols[labels == g]) for g in range(labels.max() + 1))
    sectors = Sectors(
        names=tuple(f"auto-{g + 1:02d}" for g in range(len(members))),
        members=members,
        weights=tuple(np.full(len(m), 1.0 / len(m)) for m in members),
        unassigned=(),
        unknown=(),
        source=f"--sectors auto ({len(members)} clusters of return correlations)",
    )
    return AutoSectors(sectors, n_blocks, heights, chosen_by, corr, n_short)


def sectors_frame(sectors: Sectors) -> pd.DataFrame:
    """``symbol, sector, weight`` rows of ``sectors``: what :func:`read_sectors` reads back."""
    groups = zip(sectors.names, sectors.members, sectors.weights, strict=True)
    rows = [
        (symbol, name, float(weight))
        for name, members, weights in groups
        for symbol, weight in zip(members, weights, strict=True)
    ]
    return pd.DataFrame(rows, columns=["symbol", "sector", "weight"])
