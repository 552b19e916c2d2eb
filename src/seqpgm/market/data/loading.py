"""Validated bars: a :class:`LoadPolicy` says what to do with each kind of problem.

:func:`load_bars` reads (:mod:`.reading`: time zones, adjusted prices, files skipped),
validates (:mod:`.validation`), refuses the problems whose policy is ``error`` (all of them
in one message), and applies the other policies, saying what each one changed.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd

from seqpgm._util.keys import check_known_keys
from seqpgm.errors import ConfigError, DataError
from seqpgm.market.data.reading import NUMERIC, PRICES, _read, _Source
from seqpgm.market.data.validation import (
    _ROW_CHECKS,
    Problem,
    ValidationReport,
    _expected_range,
    _find_gaps,
    _find_mixed_frequency,
    _find_span,
    _frequency,
    _numeric,
    _spans,
    _validate,
)

__all__ = ["Bars", "LoadPolicy", "load_bars"]


_CHOICES: dict[str, tuple[str, ...]] = {
    "missing_timestamp": ("error", "drop"),
    "unsorted": ("sort", "error"),
    "duplicates": ("error", "drop"),
    "nonfinite": ("drop", "ffill", "error"),
    "nonpositive": ("error", "drop"),
    "ohlc": ("error", "drop"),
    "negative_volume": ("error", "drop"),
    "mixed_frequency": ("error", "drop"),
    "late_start": ("keep", "drop", "error"),
    "early_end": ("keep", "drop", "error"),
    "gaps": ("keep", "ffill", "error"),
}


@dataclass(frozen=True)
class LoadPolicy:
    """What :func:`load_bars` does with each kind of problem (defaults first).

    Attributes
    ----------
    missing_timestamp : {'error', 'drop'}
        A row without a timestamp belongs to no day, so to no split.
    unsorted : {'sort', 'error'}
        Sorting loses nothing.
    duplicates : {'error', 'drop'}
        ``drop`` keeps the first row of each (symbol, timestamp) in file order.
    nonfinite : {'drop', 'ffill', 'error'}
        ``drop`` removes the row; ``ffill`` takes each missing price from the symbol's previous
        bar (past data only) and sets a missing volume / amount to 0; a row with nothing
        before it is dropped.
    nonpositive, ohlc, negative_volume : {'error', 'drop'}
        Such rows are usually corrupt, so the default refuses them.
    mixed_frequency : {'error', 'drop'}
        ``drop`` removes the rows that do not fit the data's frequency: in daily data, the
        rows of intraday symbols and extra bars away from the daily bars' time of day; in
        intraday data, the rows of symbols with one bar a day.
    late_start, early_end : {'keep', 'drop', 'error'}
        ``keep`` leaves the symbol in (masked in the panel where it has no bars). ``drop``
        removes the symbol, which uses knowledge of the future (survivorship bias).
    gaps : {'keep', 'ffill', 'error'}
        ``keep`` lets windows run over the bars that exist; ``ffill`` inserts each missing bar
        as a flat bar at the previous close with zero volume.
    """

    missing_timestamp: str = "error"
    unsorted: str = "sort"
    duplicates: str = "error"
    nonfinite: str = "drop"
    nonpositive: str = "error"
    ohlc: str = "error"
    negative_volume: str = "error"
    mixed_frequency: str = "error"
    late_start: str = "keep"
    early_end: str = "keep"
    gaps: str = "keep"

    def __post_init__(self) -> None:
        for key, choices in _CHOICES.items():
            value = getattr(self, key)
            if value not in choices:
                raise ConfigError(
                    f"policy {key}={value!r} is not valid; choose one of {', '.join(choices)}"
                )

    @classmethod
    def parse(cls, items: Sequence[str] | dict[str, str] | None) -> LoadPolicy:
        """From ``['duplicates=drop', …]`` or a mapping; unknown keys are a ConfigError."""
        if not items:
            return cls()
        pairs = dict(items) if isinstance(items, dict) else {}
        if not isinstance(items, dict):
            for item in items:
                key, sep, value = item.partition("=")
                if not sep:
                    raise ConfigError(f"policy {item!r} must look like KEY=VALUE, e.g. gaps=ffill")
                pairs[key.strip()] = value.strip()
        check_known_keys(pairs, _CHOICES, "load policy", what="policy key")
        return cls(**pairs)

    @staticmethod
    def choices() -> dict[str, tuple[str, ...]]:
        """Every key and its choices, the default first."""
        return dict(_CHOICES)

    def to_dict(self) -> dict[str, str]:
        """Plain mapping, for JSON."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Bars:
    """Bars ready for features: valid, sorted by (symbol, timestamp), one row per bar.

    Attributes
    ----------
    frame : DataFrame
        ``symbol`` (str), ``timestamp`` (datetime64[ns]) and the numeric columns present, with a
        fresh RangeIndex.
    frequency : {'intraday', 'daily'}
        Intraday when some symbol has more than one bar on a calendar day.
    source : str
        The path read.
    actions : tuple of str
        What loading changed, one line per policy applied.
    validation : ValidationReport
        The problems found before any policy was applied.
    """

    frame: pd.DataFrame
    frequency: str
    source: str
    actions: tuple[str, ...]
    validation: ValidationReport

    @functools.cached_property
    def symbols(self) -> tuple[str, ...]:
        """Symbols in sorted order."""
        return tuple(self.frame["symbol"].unique())

    @property
    def columns(self) -> tuple[str, ...]:
        """Numeric columns present."""
        return tuple(c for c in NUMERIC if c in self.frame.columns)


def _hint(problem: Problem) -> str:
    choices = [c for c in _CHOICES[problem.kind] if c != "error"]
    return f"; pass --policy {problem.kind}={choices[0]} to {choices[0]} them" if choices else ""


def _refuse(problems: Sequence[Problem], source: str) -> DataError:
    """One error naming every problem refused, each with the policy that would accept it."""
    if len(problems) == 1:
        return DataError(f"{source}: {problems[0].describe()}{_hint(problems[0])}")
    lines = [f"  {p.describe()}{_hint(p)}" for p in problems]
    return DataError(
        f"{source}: {len(problems)} problems that the load policy refuses:\n" + "\n".join(lines)
    )


def _ffill(frame: pd.DataFrame) -> tuple[pd.DataFrame, int, int]:
    cols = _numeric(frame, NUMERIC)
    values = frame[cols].replace([np.inf, -np.inf], np.nan)
    flows = [c for c in ("volume", "amount") if c in cols]
    filled_count = int(values.isna().any(axis=1).sum())
    values[flows] = values[flows].fillna(0.0)
    prices = [c for c in cols if c in PRICES]
    values[prices] = values[prices].groupby(frame["symbol"].to_numpy(), sort=False).ffill()
    lead = values[prices].isna().any(axis=1).to_numpy()
    out = frame.copy()
    out[cols] = values
    return out.loc[~lead], filled_count - int(lead.sum()), int(lead.sum())


def _apply_row_policies(
    frame: pd.DataFrame, sources: Sequence[_Source], policy: LoadPolicy, source: str
) -> tuple[pd.DataFrame, list[str]]:
    actions: list[str] = []
    for kind, check in _ROW_CHECKS.items():
        problem = check(frame, sources)
        if problem is None:
            continue
        choice = getattr(policy, kind)
        if choice == "error":
            raise _refuse([problem], source)
        if kind == "unsorted":
            frame = frame.sort_values(["symbol", "timestamp"], kind="stable")
            frame = frame.reset_index(drop=True)
            actions.append(f"sorted by symbol and time ({problem.message})")
        elif choice == "ffill":
            frame, filled, dropped = _ffill(frame)
            frame = frame.reset_index(drop=True)
            actions.append(
                f"nonfinite: forward-filled {filled:,} row(s) with NaN / inf from the symbol's "
                f"previous bar (volume / amount set to 0); dropped {dropped:,} with no earlier bar"
            )
        else:
            frame = frame.drop(index=frame.index[problem.rows]).reset_index(drop=True)
            kept = "; the first row of each (symbol, timestamp) is kept" * (kind == "duplicates")
            actions.append(f"{kind}: dropped {problem.message}{kept}")
    return frame, actions


def _apply_frequency_policy(
    frame: pd.DataFrame, sources: Sequence[_Source], policy: LoadPolicy, source: str
) -> tuple[pd.DataFrame, list[str]]:
    """``frame`` sorted by (symbol, timestamp), without duplicates."""
    problem = _find_mixed_frequency(frame, sources)
    if problem is None:
        return frame, []
    if policy.mixed_frequency == "error":
        raise _refuse([problem], source)
    frame = frame.drop(index=frame.index[problem.rows]).reset_index(drop=True)
    return frame, [f"mixed_frequency: dropped {problem.message}"]


def _fill_gaps(frame: pd.DataFrame) -> pd.DataFrame:
    """Insert each missing calendar bar as a flat bar at the previous close, volume 0."""
    spans, calendar = _spans(frame)
    start, stop = _expected_range(spans, calendar)
    counts = stop - start
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    full = pd.DataFrame(
        {
            "symbol": np.repeat(spans.index.to_numpy(), counts),
            "timestamp": calendar[np.repeat(start, counts) + offsets],
        }
    )
    merged = full.merge(frame, on=["symbol", "timestamp"], how="left", sort=False)
    inserted = merged["close"].isna().to_numpy()
    merged["close"] = merged.groupby("symbol", sort=False)["close"].ffill()
    for column in ("open", "high", "low"):
        if column in merged.columns:
            merged[column] = merged[column].where(~inserted, merged["close"])
    for column in ("volume", "amount"):
        if column in merged.columns:
            merged[column] = merged[column].where(~inserted, 0.0)
    # A symbol's first day can start with missing bars: nothing earlier to fill them from.
    return merged.loc[merged["close"].notna()].reset_index(drop=True)


def _apply_symbol_policies(
    frame: pd.DataFrame, policy: LoadPolicy, source: str
) -> tuple[pd.DataFrame, list[str]]:
    actions: list[str] = []
    for kind in ("late_start", "early_end"):
        problem = _find_span(frame, kind)
        if problem is None:
            continue
        choice = getattr(policy, kind)
        if choice == "error":
            raise _refuse([problem], source)
        if choice == "drop":
            frame = frame.loc[~frame["symbol"].isin(problem.symbols)].reset_index(drop=True)
            actions.append(f"{kind}: dropped {problem.message}: {', '.join(problem.symbols)}")
        else:
            actions.append(f"{kind}: {problem.message}; kept (masked where they have no bars)")
    if frame.empty:
        raise DataError(f"{source}: no bars left after applying the load policies")
    problem = _find_gaps(frame)
    if problem is not None:
        if policy.gaps == "error":
            raise _refuse([problem], source)
        if policy.gaps == "ffill":
            before = len(frame)
            frame = _fill_gaps(frame)
            actions.append(
                f"gaps: inserted {len(frame) - before:,} flat bar(s) ({problem.message})"
            )
        else:
            actions.append(f"gaps: {problem.message}; kept, windows run over the bars present")
    return frame, actions


def load_bars(
    path: str | os.PathLike[str],
    policy: LoadPolicy | None = None,
    tz: str | None = None,
    adjust: bool = False,
) -> Bars:
    """Read, validate and clean bar data, applying ``policy`` to each problem found.

    Parameters
    ----------
    path : path-like
        See :func:`read_bars`.
    policy : LoadPolicy, optional
        What to do with each problem; the (safe) defaults of :class:`LoadPolicy` if omitted.
    tz : str, optional
        The exchange's time zone, for tz-aware timestamps (see :func:`read_bars`).
    adjust : bool
        Back-adjust the prices by an adjusted close (see :func:`read_bars`).

    Returns
    -------
    Bars
        ``actions`` lists, one line each, everything reading and loading changed (files
        skipped, time zones converted, prices adjusted, rows dropped or filled); nothing
        else changes.

    Raises
    ------
    ConfigError
        For an unknown time zone.
    DataError
        When the data cannot be read, lack a required column, or have problems whose policy
        is ``error``: one message names every such problem, with its count, the first rows,
        and the policy that would accept it.
    """
    policy = policy or LoadPolicy()
    source = str(path)
    reading = _read(path, tz, adjust)
    frame, sources = reading.frame, reading.sources
    report = _validate(source, frame, sources, reading.notes)
    if report.problems and report.problems[0].kind in ("missing_columns", "empty"):
        raise DataError(f"{source}: {report.problems[0].message}")
    refused = [p for p in report.problems if getattr(policy, p.kind) == "error"]
    if refused:
        raise _refuse(refused, source)
    actions = list(reading.notes)
    frame, more = _apply_row_policies(frame, sources, policy, source)
    actions.extend(more)
    frame = frame.sort_values(["symbol", "timestamp"], kind="stable").reset_index(drop=True)
    frame, more = _apply_frequency_policy(frame, sources, policy, source)
    actions.extend(more)
    frame = frame.drop(columns=["_file", "_line"])
    frame, more = _apply_symbol_policies(frame, policy, source)
    actions.extend(more)
    return Bars(frame, _frequency(frame), source, tuple(actions), report)
