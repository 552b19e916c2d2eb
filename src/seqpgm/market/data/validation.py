"""What is wrong with bar data: every problem, with a count and the first rows.

:func:`validate_bars` lists every problem that keeps the data from being used as is; the
checks here are the same ones :mod:`.loading` applies its policies to.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.market.data.reading import (
    _MAX_EXAMPLES,
    COLUMNS,
    NUMERIC,
    PRICES,
    REQUIRED,
    _read,
    _Source,
)

__all__ = ["Problem", "ValidationReport", "validate_bars"]


@dataclass(frozen=True)
class Problem:
    """One kind of problem found in bar data.

    Attributes
    ----------
    kind : str
        A key of :class:`~seqpgm.market.data.LoadPolicy` (or ``missing_columns``, ``empty``).
    count : int
        Rows (or symbols, for ``late_start`` / ``early_end``; missing bars, for ``gaps``).
    message : str
        What is wrong, in words.
    examples : tuple of str
        The first few occurrences, with file and line.
    """

    kind: str
    count: int
    message: str
    examples: tuple[str, ...] = ()
    rows: NDArray[np.int64] | None = field(default=None, repr=False, compare=False)
    symbols: tuple[str, ...] = field(default=(), repr=False, compare=False)

    def describe(self) -> str:
        """One line: kind, count, message and the first examples."""
        text = f"{self.kind}: {self.message}"
        if self.examples:
            text += "; first: " + "; ".join(self.examples)
        return text


@dataclass(frozen=True)
class ValidationReport:
    """What :func:`validate_bars` found.

    Attributes
    ----------
    source : str
    n_files, n_rows, n_symbols : int
    frequency : {'intraday', 'daily', 'unknown'}
    columns : tuple of str
        Canonical columns present.
    renamed, ignored : tuple of str
        Column mappings applied (``'Date -> timestamp'``) and columns not used.
    first, last : str
        First and last timestamps.
    problems : tuple of Problem
    notes : tuple of str
        What reading did besides mapping columns: files skipped, time zones converted,
        prices adjusted (or an adjusted close left unused).
    policy : dict or None
        The load policy judged by (``LoadPolicy.to_dict()``): a problem whose policy is not
        ``error`` is one ``train`` handles, and does not make the data unusable. None: every
        problem does.
    """

    source: str
    n_files: int
    n_rows: int
    n_symbols: int
    frequency: str
    columns: tuple[str, ...]
    renamed: tuple[str, ...]
    ignored: tuple[str, ...]
    first: str
    last: str
    problems: tuple[Problem, ...]
    notes: tuple[str, ...] = ()
    policy: dict[str, str] | None = None

    def _action(self, problem: Problem) -> str:
        """What the policy does with ``problem`` (``error`` for what no policy handles)."""
        return "error" if self.policy is None else self.policy.get(problem.kind, "error")

    @property
    def refused(self) -> tuple[Problem, ...]:
        """The problems the policy refuses (``train`` stops on them)."""
        return tuple(p for p in self.problems if self._action(p) == "error")

    @property
    def ok(self) -> bool:
        """True when ``train`` accepts the data under the policy (same verdict as loading)."""
        return not self.refused

    def format(self) -> str:
        """The report as printed by ``seqpgm market validate``."""
        lines = [
            f"data: {self.source} ({self.n_files} file(s), {self.n_rows:,} rows, "
            f"{self.n_symbols} symbol(s), {self.frequency} bars, {self.first} .. {self.last})",
            f"columns: {', '.join(self.columns)}",
        ]
        if self.renamed:
            lines.append(f"renamed: {', '.join(self.renamed)}")
        if self.ignored:
            lines.append(f"ignored columns: {', '.join(self.ignored)}")
        # A required column that is absent is a problem below, not an optional column.
        missing = [c for c in NUMERIC if c not in self.columns and c not in REQUIRED]
        if missing:
            lines.append(f"absent optional columns: {', '.join(missing)}")
        lines.extend(f"note: {note}" for note in self.notes)
        refused = self.refused
        handled = [p for p in self.problems if p not in refused]
        if not self.problems:
            lines.append("no problems: the data can be used as is")
        elif not refused:
            lines.append(
                f"{len(handled)} problem(s), each handled by the load policy as `train` will: "
                "the data can be used"
            )
        else:
            lines.append(
                f"{len(refused)} problem(s) that the load policy refuses; the data cannot be "
                "used as is:"
            )
            lines.extend(f"  {p.describe()}{_accept_hint(p)}" for p in refused)
            if handled:
                lines.append(f"{len(handled)} more that the load policy handles:")
        lines.extend(f"  {p.describe()} -> policy {p.kind}={self._action(p)}" for p in handled)
        return "\n".join(lines)


def _accept_hint(problem: Problem) -> str:
    """``; --policy KIND=CHOICE accepts them`` where a policy choice other than error exists."""
    from seqpgm.market.data.loading import LoadPolicy  # loading imports this module

    choices = LoadPolicy.choices().get(problem.kind, ())
    accepting = [c for c in choices if c != "error"]
    return f"; --policy {problem.kind}={accepting[0]} accepts them" if accepting else ""


def _locate(frame: pd.DataFrame, sources: Sequence[_Source], rows: NDArray) -> list[str]:
    out = []
    for row in rows[:_MAX_EXAMPLES]:
        record = frame.iloc[int(row)]
        where = sources[int(record["_file"])].where(int(record["_line"]))
        stamp = "no timestamp" if pd.isna(record["timestamp"]) else record["timestamp"]
        out.append(f"{where} ({record['symbol']} {stamp})")
    return out


def _row_problem(
    frame: pd.DataFrame, sources: Sequence[_Source], kind: str, mask: NDArray, message: str
) -> Problem | None:
    rows = np.flatnonzero(mask)
    if rows.size == 0:
        return None
    return Problem(
        kind, int(rows.size), f"{rows.size:,} {message}", tuple(_locate(frame, sources, rows)), rows
    )


def _find_missing_timestamp(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    return _row_problem(
        frame,
        sources,
        "missing_timestamp",
        frame["timestamp"].isna().to_numpy(),
        "row(s) without a timestamp (a blank cell): their day, and so their split, is unknown",
    )


def _find_unsorted(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    # Order within a file only: files of one symbol may come in any order.
    step = frame.groupby(["_file", "symbol"], sort=False)["timestamp"].diff()
    return _row_problem(
        frame,
        sources,
        "unsorted",
        (step < pd.Timedelta(0)).to_numpy(),
        "row(s) earlier than the row before them of the same symbol",
    )


def _find_duplicates(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    mask = frame.duplicated(["symbol", "timestamp"], keep="first").to_numpy()
    if not mask.any():
        return None
    # Name the row each duplicate repeats, so the user can compare the two.
    keys = [frame["symbol"].to_numpy(), frame["timestamp"].to_numpy()]
    origin = pd.Series(np.arange(len(frame))).groupby(keys, sort=False).transform("first")
    origin = origin.to_numpy()
    rows = np.flatnonzero(mask)
    values = frame[_numeric(frame, NUMERIC)].to_numpy()
    again, first = values[rows], values[origin[rows]]
    same = (again == first) | (np.isnan(again) & np.isnan(first))
    differ = int((~same.all(axis=1)).sum())
    detail = (
        f"{differ:,} of them with values that differ from the row they repeat"
        if differ
        else "all with the same values as the row they repeat"
    )
    examples = []
    for row in rows[:_MAX_EXAMPLES]:
        original = frame.iloc[int(origin[row])]
        where = sources[int(original["_file"])].where(int(original["_line"]))
        examples.append(f"{_locate(frame, sources, np.array([row]))[0]} repeats {where}")
    return Problem(
        "duplicates",
        int(rows.size),
        f"{rows.size:,} duplicated (symbol, timestamp) row(s), {detail}",
        tuple(examples),
        rows,
    )


def _numeric(frame: pd.DataFrame, names: Sequence[str]) -> list[str]:
    return [c for c in names if c in frame.columns]


def _find_nonfinite(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    cols = _numeric(frame, NUMERIC)
    bad = ~np.isfinite(frame[cols].to_numpy())
    mask = bad.any(axis=1)
    counts = ", ".join(f"{c} {n:,}" for c, n in zip(cols, bad.sum(axis=0), strict=True) if n)
    return _row_problem(frame, sources, "nonfinite", mask, f"row(s) with NaN / inf ({counts})")


def _find_nonpositive(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    cols = _numeric(frame, PRICES)
    mask = (frame[cols].to_numpy() <= 0).any(axis=1)
    return _row_problem(frame, sources, "nonpositive", mask, "row(s) with a price ≤ 0")


def _find_ohlc(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    if "high" not in frame.columns or "low" not in frame.columns:
        return None
    high, low = frame["high"].to_numpy(), frame["low"].to_numpy()
    checks = {"high < low": high < low}
    for column in ("close", "open"):
        if column in frame.columns:
            value = frame[column].to_numpy()
            checks[f"{column} outside [low, high]"] = (value < low) | (value > high)
    mask = np.logical_or.reduce(list(checks.values()))
    detail = ", ".join(f"{name} {m.sum():,}" for name, m in checks.items() if m.any())
    problem = _row_problem(
        frame, sources, "ohlc", mask, f"row(s) with inconsistent OHLC ({detail})"
    )
    adjusted = sorted({s.close_is_adjusted for s in sources if s.close_is_adjusted})
    if problem is None or not adjusted or not checks["close outside [low, high]"].any():
        return problem
    why = (
        f"; the close is the adjusted close {', '.join(map(repr, adjusted))} (the file has no "
        "raw close), while open, high and low are as traded, so dividends and splits put it "
        "outside [low, high]: add the raw close column and pass --adjust, or leave out open, "
        "high and low"
    )
    return dataclasses.replace(problem, message=problem.message + why)


def _find_negative_volume(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    cols = _numeric(frame, ("volume", "amount"))
    if not cols:
        return None
    mask = (frame[cols].to_numpy() < 0).any(axis=1)
    return _row_problem(
        frame, sources, "negative_volume", mask, f"row(s) with a negative {' or '.join(cols)}"
    )


_ROW_CHECKS = {
    "missing_timestamp": _find_missing_timestamp,
    "unsorted": _find_unsorted,
    "duplicates": _find_duplicates,
    "nonfinite": _find_nonfinite,
    "nonpositive": _find_nonpositive,
    "ohlc": _find_ohlc,
    "negative_volume": _find_negative_volume,
}


def _sorted_unique(frame: pd.DataFrame) -> pd.DataFrame:
    out = frame.loc[frame["timestamp"].notna()].sort_values(["symbol", "timestamp"], kind="stable")
    return out.drop_duplicates(["symbol", "timestamp"]).reset_index(drop=True)


# --- frequency -------------------------------------------------------------------------------


def _bars_per_day(frame: pd.DataFrame) -> tuple[NDArray[np.int64], pd.Series]:
    """Per row: the bars its symbol has on its day; per symbol: True when mostly one a day."""
    day = frame["timestamp"].dt.normalize()
    groups = frame.groupby([frame["symbol"], day], sort=False)["timestamp"]
    size = groups.transform("size").to_numpy()
    per_day = groups.size()
    daily = (per_day == 1).groupby(level=0, sort=False).mean() > 0.5
    return size, daily


def _frequency(frame: pd.DataFrame) -> str:
    """``daily`` when most symbols have one bar on most of their days, else ``intraday``.

    A vote, so that one stray intraday row does not turn daily bars into intraday ones;
    :func:`_find_mixed_frequency` reports the rows that do not fit.
    """
    if frame.empty:
        return "unknown"
    _, daily = _bars_per_day(frame)
    return "daily" if daily.sum() > (~daily).sum() else "intraday"


def _find_mixed_frequency(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    """Rows that do not fit the data's frequency (``frame`` sorted, without duplicates).

    In daily data: every row of a symbol with several bars on most days, and the extra bars of
    a day (those not at the time of day of the daily bars). In intraday data: every row of a
    symbol with one bar on most days.
    """
    if frame.empty:
        return None
    size, daily = _bars_per_day(frame)
    of_daily = frame["symbol"].map(daily).to_numpy(dtype=bool)
    if daily.sum() <= (~daily).sum():
        return _row_problem(
            frame,
            sources,
            "mixed_frequency",
            of_daily,
            f"row(s) of {int(daily.sum())} symbol(s) with one bar a day, in intraday data",
        )
    time_of_day = (frame["timestamp"] - frame["timestamp"].dt.normalize()).to_numpy()
    usual = pd.Series(time_of_day[of_daily & (size == 1)]).mode()
    at = usual.iloc[0] if len(usual) else pd.Timedelta(0)
    extra = of_daily & (size > 1) & (time_of_day != at.to_timedelta64())
    parts = []
    if (~of_daily).any():
        parts.append(
            f"{int((~of_daily).sum()):,} row(s) of {int((~daily).sum())} symbol(s) with "
            "several bars a day"
        )
    if extra.any():
        parts.append(
            f"{int(extra.sum()):,} extra bar(s) of daily symbols away from the daily bars' "
            f"time of day {pd.Timestamp(0) + at:%H:%M:%S}"
        )
    return _row_problem(
        frame,
        sources,
        "mixed_frequency",
        ~of_daily | extra,
        f"intraday row(s) in daily data ({'; '.join(parts)})",
    )


# --- spans and gaps --------------------------------------------------------------------------


def _spans(frame: pd.DataFrame) -> tuple[pd.DataFrame, NDArray[np.datetime64]]:
    """Per symbol: first / last timestamp and date, bar count; and the calendar.

    ``frame`` must be sorted by (symbol, timestamp) without duplicates. The calendar is the
    union of all symbols' timestamps: a bar another symbol has and this one lacks is a gap.
    """
    calendar = np.unique(frame["timestamp"].to_numpy())
    spans = frame.groupby("symbol", sort=False)["timestamp"].agg(["first", "last", "size"])
    spans["first_date"] = spans["first"].dt.normalize()
    spans["last_date"] = spans["last"].dt.normalize()
    return spans, calendar


def _expected_range(spans: pd.DataFrame, calendar: NDArray) -> tuple[NDArray, NDArray]:
    """Calendar positions [start, stop) each symbol should cover: whole days, first to last."""
    start = np.searchsorted(calendar, spans["first_date"].to_numpy(), side="left")
    next_day = (spans["last_date"] + pd.Timedelta(days=1)).to_numpy()
    stop = np.searchsorted(calendar, next_day, side="left")
    return start, stop


def _find_gaps(frame: pd.DataFrame) -> Problem | None:
    spans, calendar = _spans(frame)
    start, stop = _expected_range(spans, calendar)
    missing = (stop - start) - spans["size"].to_numpy()
    if missing.sum() == 0:
        return None
    # Row k of a symbol should sit at calendar position start + k; the first row where it does
    # not is preceded by that symbol's first missing bar, calendar[start + k].
    sizes = spans["size"].to_numpy()
    code = np.repeat(np.arange(len(spans)), sizes)
    offset = np.arange(len(frame)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    expected = start[code] + offset
    position = np.searchsorted(calendar, frame["timestamp"].to_numpy())
    skipped = np.flatnonzero(position != expected)
    first_skip = pd.Series(expected[skipped]).groupby(code[skipped]).first()
    examples = [
        f"{spans.index[c]} lacks {pd.Timestamp(calendar[at])}" for c, at in first_skip.items()
    ]
    examples += [
        f"{spans.index[c]} lacks bars at the end of {spans['last_date'].iloc[c].date()}"
        for c in np.flatnonzero(missing)
        if c not in first_skip.index
    ]
    examples = examples[:_MAX_EXAMPLES]
    gappy = spans.index[missing > 0]
    return Problem(
        "gaps",
        int(missing.sum()),
        f"{missing.sum():,} missing bar(s) in {gappy.size} symbol(s): timestamps other symbols "
        "have, inside the symbol's own first to last day",
        tuple(examples),
        symbols=tuple(gappy),
    )


def _find_span(frame: pd.DataFrame, kind: str) -> Problem | None:
    spans, _ = _spans(frame)
    if kind == "late_start":
        bound = spans["first_date"].min()
        late = spans[spans["first_date"] > bound]
        text = f"symbol(s) start after the first day {bound.date()}"
        shown = [f"{s} from {d.date()}" for s, d in late["first_date"].items()]
    else:
        bound = spans["last_date"].max()
        late = spans[spans["last_date"] < bound]
        text = f"symbol(s) end before the last day {bound.date()} (delisted or suspended?)"
        shown = [f"{s} until {d.date()}" for s, d in late["last_date"].items()]
    if late.empty:
        return None
    return Problem(
        kind,
        len(late),
        f"{len(late)} {text}",
        tuple(shown[:_MAX_EXAMPLES]),
        symbols=tuple(late.index),
    )


# --- the report ------------------------------------------------------------------------------


def _renamed(sources: Sequence[_Source]) -> tuple[str, ...]:
    many = len(sources) > 1
    out: list[str] = []
    for source in sources:
        for old, new in source.renamed.items():
            if old.startswith("(file name"):
                continue
            out.append(f"{old} -> {new}" + (f" ({source.path.name})" if many else ""))
    if any("(file name" in old for source in sources for old in source.renamed):
        out.append("symbol <- file name (files without a symbol column)")
    return tuple(out)


def _report(
    path: str,
    frame: pd.DataFrame,
    sources: Sequence[_Source],
    problems: list[Problem],
    notes: Sequence[str] = (),
) -> ValidationReport:
    has_time = "timestamp" in frame.columns
    stamps = frame["timestamp"] if has_time else pd.Series([], dtype="datetime64[ns]")
    return ValidationReport(
        source=path,
        n_files=len(sources),
        n_rows=len(frame),
        n_symbols=int(frame["symbol"].nunique()),
        frequency=_frequency(_sorted_unique(frame)) if has_time else "unknown",
        columns=tuple(c for c in COLUMNS if c in frame.columns),
        renamed=_renamed(sources),
        ignored=tuple(sorted({c for s in sources for c in s.ignored})),
        first=str(stamps.min()) if stamps.notna().any() else "-",
        last=str(stamps.max()) if stamps.notna().any() else "-",
        problems=tuple(problems),
        notes=tuple(notes),
    )


def _validate(
    path: str, frame: pd.DataFrame, sources: Sequence[_Source], notes: Sequence[str] = ()
) -> ValidationReport:
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        found = ", ".join(c for c in frame.columns if not c.startswith("_")) or "none"
        seen = ", ".join(sorted({h for s in sources for h in s.ignored})) or "none"
        problem = Problem(
            "missing_columns",
            len(missing),
            f"required column(s) {', '.join(missing)} not found (recognised: {found}; other "
            f"headers: {seen})",
        )
        return _report(path, frame, sources, [problem], notes)
    if frame.empty:
        return _report(path, frame, sources, [Problem("empty", 0, "the data hold no rows")], notes)
    blank = _find_missing_timestamp(frame, sources)
    problems = [] if blank is None else [blank]
    # The other checks look at the rows that have a timestamp.
    timed = frame if blank is None else frame.loc[frame["timestamp"].notna()]
    timed = timed.reset_index(drop=True)
    checks = [check for kind, check in _ROW_CHECKS.items() if kind != "missing_timestamp"]
    problems += [p for check in checks if (p := check(timed, sources)) is not None]
    clean = _sorted_unique(timed)
    mixed = _find_mixed_frequency(clean, sources)
    if mixed is not None:
        # Gaps and spans as they are once the rows that do not fit are gone.
        problems.append(mixed)
        clean = clean.drop(index=clean.index[mixed.rows]).reset_index(drop=True)
    if len(clean):
        for found in (
            _find_gaps(clean),
            _find_span(clean, "late_start"),
            _find_span(clean, "early_end"),
        ):
            if found is not None:
                problems.append(found)
    return _report(path, frame, sources, problems, notes)


def validate_bars(
    path: str | os.PathLike[str],
    tz: str | None = None,
    adjust: bool = False,
    policy: Any = None,
) -> ValidationReport:
    """Check bar data without changing it.

    Problems looked for: missing required columns (``symbol``, ``timestamp``, ``close``),
    rows without a timestamp, unsorted rows, duplicated (symbol, timestamp) rows (and how
    many of them differ from the row they repeat), NaN / inf, prices ≤ 0, high < low or
    open / close outside [low, high], negative volume or amount, rows that do not fit the
    data's frequency (intraday rows in daily data, daily symbols in intraday data), gaps
    (bars that other symbols have and a symbol lacks between its first and last day), and
    symbols that start after the first day or end before the last.

    Parameters
    ----------
    path : path-like
    tz : str, optional
        The exchange's time zone, for tz-aware timestamps (see :func:`read_bars`).
    adjust : bool
        Back-adjust the prices by an adjusted close (see :func:`read_bars`).
    policy : LoadPolicy or sequence of str or dict, optional
        The load policy to judge by, as ``train --policy`` takes it (default: its
        defaults). The verdict (:attr:`ValidationReport.ok`) is the one loading gives:
        problems the policy handles are listed with what it does, and only those it refuses
        make the data unusable.

    Raises
    ------
    ConfigError
        For an unknown time zone or policy.
    DataError
        When the files cannot be read at all (see :func:`read_bars`).
    """
    from seqpgm.market.data.loading import LoadPolicy  # loading imports this module

    chosen = policy if isinstance(policy, LoadPolicy) else LoadPolicy.parse(policy)
    reading = _read(path, tz, adjust)
    report = _validate(str(path), reading.frame, reading.sources, reading.notes)
    return dataclasses.replace(report, policy=chosen.to_dict())
