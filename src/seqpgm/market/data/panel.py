"""The MRF's view of the samples (§5.2.2): a panel of steps × symbols, and industry sectors.

:func:`make_panel` aligns samples by the time step they predict; :func:`read_sectors` turns a
sectors file into cliques and clique weights.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.errors import DataError
from seqpgm.market.data.reading import (
    _ALIASES,
    _SUFFIXES,
    _header,
    _normalise,
    _parse_numbers,
    _read_table,
    _Source,
)
from seqpgm.market.data.samples import MarketDataset

__all__ = ["Panel", "Sectors", "make_panel", "read_sectors"]


@dataclass(frozen=True)
class Panel:
    """Samples aligned by the time step they predict: one row per step, one column per symbol.

    Attributes
    ----------
    timestamps : ndarray of datetime64[ns], shape (T,)
        The bars predicted, increasing.
    symbols : tuple of str, shape (S,)
    sample : ndarray of int64, shape (T, S)
        Index of the sample predicting symbol s at step t, −1 where there is none (a symbol
        not trading, listed later, delisted, or in warm-up).
    """

    timestamps: NDArray[np.datetime64]
    symbols: tuple[str, ...]
    sample: NDArray[np.int64]

    @property
    def mask(self) -> NDArray[np.bool_]:
        """(T, S): True where a sample exists."""
        return self.sample >= 0

    def take(self, values: NDArray, fill: Any = -1) -> NDArray:
        """Arrange per-sample ``values`` (N, …) as (T, S, …), ``fill`` where masked."""
        values = np.asarray(values)
        out = np.full(self.sample.shape + values.shape[1:], fill, dtype=values.dtype)
        out[self.mask] = values[self.sample[self.mask]]
        return out


def make_panel(dataset: MarketDataset, split: str = "test") -> Panel:
    """The samples of ``split`` as a :class:`Panel` (the MRF's view: all symbols at once)."""
    samples = dataset.indices(split)
    stamps, step = np.unique(dataset.target_times(samples), return_inverse=True)
    sample = np.full((stamps.size, len(dataset.symbols)), -1, dtype=np.int64)
    sample[step, dataset.sample_symbols(samples)] = samples
    return Panel(stamps, dataset.symbols, sample)


# ---------------------------------------------------------------------------------------------
# sectors

_SECTOR_ALIASES: dict[str, tuple[str, ...]] = {
    "symbol": _ALIASES["symbol"],
    "sector": ("sector", "industry", "sector name", "group", "clique"),
    "weight": ("weight", "index weight", "w"),
}


@dataclass(frozen=True)
class Sectors:
    """Industry sectors: the maximal cliques of the MRF and their weights (§5.2.2, §5.6.2).

    Attributes
    ----------
    names : tuple of str, shape (C,)
    members : tuple of tuple of str
        Symbols of each sector, restricted to the data's symbols when those were given.
    weights : tuple of ndarray
        Clique weights w_i^c ≥ 0, summing to 1 in each sector (uniform without a weight column).
    unassigned : tuple of str
        Symbols of the data that no sector holds.
    unknown : tuple of str
        Symbols of the sectors file that the data lacks (left out).
    source : str
    """

    names: tuple[str, ...]
    members: tuple[tuple[str, ...], ...]
    weights: tuple[NDArray[np.float64], ...]
    unassigned: tuple[str, ...]
    unknown: tuple[str, ...]
    source: str

    def cliques(
        self, symbols: Sequence[str]
    ) -> tuple[list[NDArray[np.int64]], list[NDArray[np.float64]]]:
        """Node indices (into ``symbols``) and weights of each clique, for :class:`BinaryMRF`."""
        lookup = {s: i for i, s in enumerate(symbols)}
        nodes, weights = [], []
        for members, weight in zip(self.members, self.weights, strict=True):
            present = np.array([s in lookup for s in members], dtype=bool)
            if present.any():
                nodes.append(np.array([lookup[s] for s in np.array(members)[present]], np.int64))
                w = weight[present]
                weights.append(w / w.sum())
        return nodes, weights

    def describe(self) -> str:
        """One line for the command line."""
        n = sum(len(m) for m in self.members)
        text = f"sectors: {len(self.names)} sector(s) over {n} membership(s) from {self.source}"
        if self.unassigned:
            shown = ", ".join(self.unassigned[:5]) + (" …" if len(self.unassigned) > 5 else "")
            text += f"; {len(self.unassigned)} symbol(s) without a sector: {shown}"
        if self.unknown:
            shown = ", ".join(self.unknown[:5]) + (" …" if len(self.unknown) > 5 else "")
            text += f"; {len(self.unknown)} listed symbol(s) not in the data left out: {shown}"
        return text


def _sector_frame(path: Path) -> tuple[pd.DataFrame, _Source]:
    if path.is_dir() or not path.exists():
        raise DataError(f"sectors file {path} does not exist or is a directory")
    kind = _SUFFIXES.get(path.suffix.lower())
    if kind is None:
        raise DataError(f"{path}: unsupported file type {path.suffix!r}; use .csv or .parquet")
    source = _Source(path, kind)
    header = _header(path, kind)
    by_norm = {_normalise(h): h for h in reversed(header)}
    mapping = {}
    for canonical, aliases in _SECTOR_ALIASES.items():
        found = [by_norm[a] for a in aliases if a in by_norm]
        if found:
            mapping[canonical] = found[0]
    missing = [c for c in ("symbol", "sector") if c not in mapping]
    if missing:
        raise DataError(
            f"sectors file {path} lacks column(s) {', '.join(missing)} (columns: "
            f"{', '.join(header)}); it needs symbol, sector and optionally weight"
        )
    text = {mapping["symbol"], mapping["sector"]}
    raw = _read_table(path, kind, list(mapping.values()), text)
    lines = np.arange(len(raw)) + (2 if kind == "csv" else 0)
    frame = pd.DataFrame({"symbol": raw[mapping["symbol"]], "sector": raw[mapping["sector"]]})
    blank = (frame.isna() | (frame.astype("string").apply(lambda c: c.str.strip()) == "")).any(
        axis=1
    )
    if blank.any():
        first = np.flatnonzero(blank.to_numpy())
        raise DataError(
            f"sectors file {path}: {first.size} row(s) lack a symbol or sector (first: "
            f"{', '.join(source.where(int(lines[i])) for i in first[:3])})"
        )
    frame = frame.astype(str)
    if "weight" in mapping:
        weight = _parse_numbers(raw[mapping["weight"]], "weight", source, lines)
        bad = ~np.isfinite(weight.to_numpy()) | (weight.to_numpy() < 0)
        if bad.any():
            first = np.flatnonzero(bad)
            raise DataError(
                f"sectors file {path}: {first.size} weight(s) are missing, negative or not "
                f"finite (first: {', '.join(source.where(int(lines[i])) for i in first[:3])}); "
                "weights must be numbers ≥ 0"
            )
        frame["weight"] = weight.to_numpy()
    else:
        frame["weight"] = 1.0
    frame["_line"] = lines
    return frame, source


def read_sectors(path: str | os.PathLike[str], symbols: Sequence[str] | None = None) -> Sectors:
    """Read a sectors file: ``symbol, sector[, weight]`` (CSV or Parquet).

    A symbol may belong to several sectors (cliques may overlap); weights are normalised to
    sum 1 within each sector, over the members the data has when ``symbols`` is given.

    Parameters
    ----------
    path : path-like
    symbols : sequence of str, optional
        The data's symbols: members outside it are left out (and reported), and data symbols
        in no sector are reported.

    Raises
    ------
    DataError
        For an unreadable file, missing columns, blank cells, bad weights, a (symbol, sector)
        pair listed twice, or a sector whose weights are all 0.
    """
    file = Path(path)
    frame, source = _sector_frame(file)
    twice = frame.duplicated(["symbol", "sector"], keep="first").to_numpy()
    if twice.any():
        first = np.flatnonzero(twice)
        raise DataError(
            f"sectors file {file}: {first.size} (symbol, sector) pair(s) listed twice (first: "
            f"{', '.join(source.where(int(frame['_line'].iloc[i])) for i in first[:3])})"
        )
    unknown: tuple[str, ...] = ()
    unassigned: tuple[str, ...] = ()
    if symbols is not None:
        known = set(symbols)
        listed = frame["symbol"].isin(known).to_numpy()
        unknown = tuple(dict.fromkeys(frame["symbol"].to_numpy()[~listed]))
        frame = frame.loc[listed]
        unassigned = tuple(s for s in symbols if s not in set(frame["symbol"]))
    names, members, weights = [], [], []
    for name, group in frame.groupby("sector", sort=False):
        total = group["weight"].sum()
        if total <= 0:
            raise DataError(f"sectors file {file}: every weight of sector {name!r} is 0")
        names.append(str(name))
        members.append(tuple(group["symbol"]))
        weights.append((group["weight"] / total).to_numpy(dtype=np.float64))
    if not names:
        raise DataError(f"sectors file {file} lists none of the data's symbols")
    return Sectors(tuple(names), tuple(members), tuple(weights), unassigned, unknown, str(file))
