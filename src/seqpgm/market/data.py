"""Bar files → validated bars → samples (windows, labels, splits, scaling) and panels (§5.3).

Reading and validation
    :func:`read_bars` reads CSV / Parquet files (one long file, a directory of them, or one
    file per symbol named after it), maps common column aliases, and parses types strictly.
    :func:`validate_bars` lists every problem that keeps the data from being used as is;
    :func:`load_bars` applies a :class:`LoadPolicy` to each problem and says what it changed.

Samples
    :func:`make_dataset` turns bars into a :class:`MarketDataset`: windows of ``lag`` bars
    that never cross a trading day (intraday bars), the movement of the next bar as the label,
    a split by days, and per-symbol z-scores fitted on the training days only. Windows are
    gathered per batch from one (rows × features) array, never stored.

Panels and sectors
    :func:`make_panel` aligns samples by the time step they predict, for the MRF;
    :func:`read_sectors` turns a sectors file into cliques and clique weights.

No look-ahead: features at a row use that row and earlier rows of the same symbol only (and,
for intraday bars, of the same day); labels use the row after the window; scaling statistics
and everything learned use training-day rows only. ``tests/market/test_lookahead.py`` checks it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm._util.keys import check_known_keys
from seqpgm.errors import ConfigError, DataError

__all__ = [
    "DRIVING",
    "LABELS",
    "SPLITS",
    "Bars",
    "LoadPolicy",
    "MarketDataset",
    "Panel",
    "Problem",
    "Scaler",
    "Sectors",
    "ValidationReport",
    "load_bars",
    "make_dataset",
    "make_panel",
    "read_bars",
    "read_sectors",
    "split_days",
    "validate_bars",
]

COLUMNS = ("symbol", "timestamp", "open", "high", "low", "close", "volume", "amount")
REQUIRED = ("symbol", "timestamp", "close")
PRICES = ("open", "high", "low", "close")
NUMERIC = ("open", "high", "low", "close", "volume", "amount")
DRIVING = ("open", "high", "low", "volume", "amount")
"""The thesis' driving series (§5.2.1); the close is the target series."""
LABELS = ("down", "flat", "up")
"""Class codes 0, 1, 2 of the three-class label; the binary label is ``code == 2``."""
SPLITS = ("train", "val", "test")
_SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}
_MAX_EXAMPLES = 3

# Header aliases after normalisation (lower case, '_' and '-' as spaces); the first that is
# present wins, so an exact 'close' beats 'adj close' (a split-adjusted close with unadjusted
# high and low would put the close outside [low, high]).
_ALIASES: dict[str, tuple[str, ...]] = {
    "symbol": ("symbol", "ticker", "code", "stock", "ts code", "sec code", "secid", "instrument"),
    "timestamp": ("timestamp", "datetime", "date time", "trade time", "time", "date", "dt"),
    "open": ("open", "open price"),
    "high": ("high", "high price"),
    "low": ("low", "low price"),
    "close": ("close", "close price", "adj close", "adjclose", "last", "price"),
    "volume": ("volume", "vol"),
    "amount": ("amount", "turnover", "value", "money"),
}
_NAN_TEXT = {"nan", "inf", "+inf", "-inf", "infinity", "-infinity", "+infinity"}


def _normalise(name: str) -> str:
    return re.sub(r"[\s_\-]+", " ", str(name).strip().lower())


# ---------------------------------------------------------------------------------------------
# reading


@dataclass
class _Source:
    """One input file and how its columns were mapped."""

    path: Path
    kind: str
    renamed: dict[str, str] = field(default_factory=dict)
    ignored: list[str] = field(default_factory=list)

    def where(self, line: int) -> str:
        # CSV positions are editor line numbers (header = line 1); Parquet ones are row numbers.
        return f"{self.path.name} {'line' if self.kind == 'csv' else 'row'} {line}"


def _files(path: Path) -> list[Path]:
    if path.is_dir():
        found = sorted(p for p in path.iterdir() if p.suffix.lower() in _SUFFIXES and p.is_file())
        if not found:
            raise DataError(f"{path} holds no .csv or .parquet files")
        return found
    if not path.exists():
        raise DataError(f"{path} does not exist")
    if path.suffix.lower() not in _SUFFIXES:
        raise DataError(f"{path}: unsupported file type {path.suffix!r}; use .csv or .parquet")
    return [path]


def _header(path: Path, kind: str) -> list[str]:
    try:
        if kind == "csv":
            return [str(c) for c in pd.read_csv(path, nrows=0).columns]
        import pyarrow.parquet as pq

        return list(pq.read_schema(path).names)
    except OSError as exc:
        raise DataError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not a readable CSV file: {exc}") from None
    except Exception as exc:  # pyarrow raises its own ArrowInvalid for a corrupt file
        raise DataError(f"{path} is not a readable {kind} file: {exc}") from None


def _map_columns(header: list[str], source: _Source) -> dict[str, list[str]]:
    """Canonical name → the original column(s) it comes from (two for date + time)."""
    by_norm: dict[str, str] = {}
    for name in header:
        by_norm.setdefault(_normalise(name), name)
    mapping: dict[str, list[str]] = {}
    used: set[str] = set()
    combined = [a for a in _ALIASES["timestamp"] if a not in ("date", "time")]
    if "date" in by_norm and "time" in by_norm and not any(a in by_norm for a in combined):
        # Separate date and time columns (common in Chinese minute data) make one timestamp.
        mapping["timestamp"] = [by_norm["date"], by_norm["time"]]
        used.update(mapping["timestamp"])
        source.renamed[f"{by_norm['date']} + {by_norm['time']}"] = "timestamp"
    for canonical, aliases in _ALIASES.items():
        present = [by_norm[a] for a in aliases if a in by_norm and by_norm[a] not in used]
        if canonical in mapping or not present:
            continue
        mapping[canonical] = [present[0]]
        used.add(present[0])
        if present[0] != canonical:
            source.renamed[present[0]] = canonical
    source.ignored = [name for name in header if name not in used]
    return mapping


def _read_table(path: Path, kind: str, columns: list[str], text: set[str]) -> pd.DataFrame:
    try:
        if kind == "csv":
            # All columns, no implicit index: a row with more fields than the header is an
            # error here, where `usecols` would drop the extra fields without a word.
            with warnings.catch_warnings():
                warnings.simplefilter("error", pd.errors.ParserWarning)
                table = pd.read_csv(
                    path, dtype={c: str for c in text}, index_col=False, low_memory=False
                )
            return table[columns]
        return pd.read_parquet(path, columns=columns)
    except pd.errors.ParserWarning:
        raise DataError(
            f"{path} is not a readable CSV file: a row has more fields than the header"
        ) from None
    except OSError as exc:
        raise DataError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not a readable CSV file: {exc}") from None
    except Exception as exc:  # pyarrow errors for corrupt Parquet
        raise DataError(f"{path} is not a readable {kind} file: {exc}") from None


def _parse_numbers(raw: pd.Series, column: str, source: _Source, lines: NDArray) -> pd.Series:
    if pd.api.types.is_bool_dtype(raw) or not (
        pd.api.types.is_numeric_dtype(raw)
        or pd.api.types.is_string_dtype(raw)
        or raw.dtype == object
    ):
        raise DataError(f"{source.path}: column {column!r} holds {raw.dtype}, not numbers")
    if pd.api.types.is_numeric_dtype(raw):
        return raw.astype(np.float64)
    values = pd.to_numeric(raw, errors="coerce")
    text = raw.astype("string").str.strip().str.lower()
    bad = values.isna() & raw.notna() & ~text.isin(_NAN_TEXT).fillna(False)
    if bad.any():
        first = np.flatnonzero(bad.to_numpy())
        shown = ", ".join(f"{source.where(int(lines[i]))}: {raw.iloc[i]!r}" for i in first[:3])
        raise DataError(
            f"{source.path}: column {column!r} has {first.size} value(s) that are not numbers "
            f"({shown}); write numbers, or leave the cell empty for a missing value"
        )
    return values.astype(np.float64)


def _parse_times(raw: pd.Series, source: _Source, lines: NDArray) -> pd.Series:
    if pd.api.types.is_datetime64_any_dtype(raw):
        stamps = raw
    elif pd.api.types.is_numeric_dtype(raw):
        raise DataError(
            f"{source.path}: the timestamp column holds numbers; give dates / times as text "
            "(e.g. 2015-01-05 09:31) or as Parquet timestamps"
        )
    else:
        text = raw.astype("string").str.strip()
        try:
            stamps = pd.to_datetime(text, errors="coerce", format="ISO8601")
            if (stamps.isna() & text.notna()).any():
                with warnings.catch_warnings():
                    # pandas warns that it parses element by element: slower, but wanted here
                    warnings.simplefilter("ignore", UserWarning)
                    stamps = pd.to_datetime(text, errors="coerce")
        except (ValueError, TypeError, OverflowError) as exc:
            raise DataError(
                f"{source.path}: the timestamps cannot be read ({exc}); give them in one "
                "format and one time zone"
            ) from None
        bad = (stamps.isna() & text.notna()).to_numpy()
        if bad.any():
            first = np.flatnonzero(bad)
            shown = ", ".join(f"{source.where(int(lines[i]))}: {raw.iloc[i]!r}" for i in first[:3])
            raise DataError(
                f"{source.path}: {first.size} timestamp(s) cannot be read as dates / times "
                f"({shown}); use one format, e.g. 2015-01-05 09:31:00"
            )
    if getattr(stamps.dt, "tz", None) is not None:
        # Trading days are calendar days where the exchange is: keep the local wall clock.
        stamps = stamps.dt.tz_localize(None)
    return stamps.astype("datetime64[ns]")


def _read_one(path: Path) -> tuple[pd.DataFrame, _Source]:
    kind = _SUFFIXES[path.suffix.lower()]
    source = _Source(path, kind)
    mapping = _map_columns(_header(path, kind), source)
    originals = [c for cols in mapping.values() for c in cols]
    text = {c for key in ("symbol", "timestamp") for c in mapping.get(key, [])}
    raw = _read_table(path, kind, originals, text)
    lines = np.arange(len(raw)) + (2 if kind == "csv" else 0)
    frame = pd.DataFrame(index=pd.RangeIndex(len(raw)))
    if "symbol" in mapping:
        symbols = raw[mapping["symbol"][0]]
        missing = (
            symbols.isna().to_numpy() | (symbols.astype("string").str.strip() == "").to_numpy()
        )
        if missing.any():
            first = np.flatnonzero(missing)
            raise DataError(
                f"{path}: {first.size} row(s) have no symbol (first: "
                f"{', '.join(source.where(int(lines[i])) for i in first[:3])})"
            )
        frame["symbol"] = symbols.astype(str).to_numpy()
    else:
        # A file without a symbol column holds one symbol, named after the file.
        frame["symbol"] = path.stem
        source.renamed[f"(file name {path.name})"] = "symbol"
    if "timestamp" in mapping:
        cols = mapping["timestamp"]
        stamp = raw[cols[0]] if len(cols) == 1 else raw[cols[0]].astype(str) + " " + raw[cols[1]]
        if len(cols) == 2 and pd.api.types.is_datetime64_any_dtype(raw[cols[0]]):
            stamp = raw[cols[0]].dt.strftime("%Y-%m-%d") + " " + raw[cols[1]].astype(str)
        frame["timestamp"] = _parse_times(stamp, source, lines).to_numpy()
    for column in NUMERIC:
        if column in mapping:
            parsed = _parse_numbers(raw[mapping[column][0]], column, source, lines)
            frame[column] = parsed.to_numpy()
    frame["_line"] = lines
    return frame, source


def read_bars(path: str | os.PathLike[str]) -> tuple[pd.DataFrame, list[_Source]]:
    """Read bar files as they are: columns mapped and typed, rows untouched.

    Parameters
    ----------
    path : path-like
        A ``.csv`` / ``.parquet`` file, or a directory of them (read in name order). A file
        with a symbol column may hold any number of symbols; one without holds one symbol,
        named after the file (``SH600000.csv`` → ``SH600000``).

    Returns
    -------
    frame : DataFrame
        ``symbol`` (str), ``timestamp`` (datetime64[ns], local wall clock), the numeric columns
        found among open, high, low, close, volume, amount (float64), and ``_file`` / ``_line``
        locating each row in its file. Column headers are matched case-insensitively, with the
        aliases in ``_ALIASES`` (``Date``, ``Ticker``, ``Adj Close``, ``date`` + ``time``, …).
    sources : list
        Per file: its path and the columns renamed and ignored.

    Raises
    ------
    DataError
        For a missing, unreadable or corrupt file, an unsupported file type, a cell that is
        not a number or a time, or a row without a symbol.
    """
    files = _files(Path(path))
    frames, sources = [], []
    for number, file in enumerate(files):
        frame, source = _read_one(file)
        frame["_file"] = number
        frames.append(frame)
        sources.append(source)
    frame = pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]
    present = [c for c in COLUMNS if c in frame.columns]
    return frame[[*present, "_file", "_line"]], sources


# ---------------------------------------------------------------------------------------------
# validation


@dataclass(frozen=True)
class Problem:
    """One kind of problem found in bar data.

    Attributes
    ----------
    kind : str
        A key of :class:`LoadPolicy` (or ``missing_columns``).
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

    @property
    def ok(self) -> bool:
        """True when the data can be used as is."""
        return not self.problems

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
        missing = [c for c in NUMERIC if c not in self.columns]
        if missing:
            lines.append(f"absent optional columns: {', '.join(missing)}")
        if self.ok:
            lines.append("no problems: the data can be used as is")
        else:
            lines.append(f"{len(self.problems)} problem(s); the data cannot be used as is:")
            lines.extend(f"  {p.describe()}" for p in self.problems)
        return "\n".join(lines)


def _locate(frame: pd.DataFrame, sources: Sequence[_Source], rows: NDArray) -> list[str]:
    out = []
    for row in rows[:_MAX_EXAMPLES]:
        record = frame.iloc[int(row)]
        where = sources[int(record["_file"])].where(int(record["_line"]))
        out.append(f"{where} ({record['symbol']} {record['timestamp']})")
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
    problem = _row_problem(
        frame, sources, "duplicates", mask, "duplicated (symbol, timestamp) row(s)"
    )
    if problem is None:
        return None
    # Name the row each duplicate repeats, so the user can compare the two.
    keys = [frame["symbol"].to_numpy(), frame["timestamp"].to_numpy()]
    origin = pd.Series(np.arange(len(frame))).groupby(keys, sort=False).transform("first")
    examples = []
    for row in problem.rows[:_MAX_EXAMPLES]:
        original = frame.iloc[int(origin.iloc[row])]
        again = _locate(frame, sources, np.array([row]))[0]
        where = sources[int(original["_file"])].where(int(original["_line"]))
        examples.append(f"{again} repeats {where}")
    return dataclasses.replace(problem, examples=tuple(examples))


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
    return _row_problem(frame, sources, "ohlc", mask, f"row(s) with inconsistent OHLC ({detail})")


def _find_negative_volume(frame: pd.DataFrame, sources: Sequence[_Source]) -> Problem | None:
    cols = _numeric(frame, ("volume", "amount"))
    if not cols:
        return None
    mask = (frame[cols].to_numpy() < 0).any(axis=1)
    return _row_problem(
        frame, sources, "negative_volume", mask, f"row(s) with a negative {' or '.join(cols)}"
    )


_ROW_CHECKS = {
    "unsorted": _find_unsorted,
    "duplicates": _find_duplicates,
    "nonfinite": _find_nonfinite,
    "nonpositive": _find_nonpositive,
    "ohlc": _find_ohlc,
    "negative_volume": _find_negative_volume,
}


def _sorted_unique(frame: pd.DataFrame) -> pd.DataFrame:
    out = frame.sort_values(["symbol", "timestamp"], kind="stable")
    return out.drop_duplicates(["symbol", "timestamp"]).reset_index(drop=True)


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


def _frequency(frame: pd.DataFrame) -> str:
    if frame.empty:
        return "unknown"
    per_day = frame.groupby(["symbol", frame["timestamp"].dt.normalize()], sort=False).size()
    return "intraday" if (per_day > 1).any() else "daily"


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
    path: str, frame: pd.DataFrame, sources: Sequence[_Source], problems: list[Problem]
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
        first=str(stamps.min()) if len(stamps) else "-",
        last=str(stamps.max()) if len(stamps) else "-",
        problems=tuple(problems),
    )


def _validate(path: str, frame: pd.DataFrame, sources: Sequence[_Source]) -> ValidationReport:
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
        return _report(path, frame, sources, [problem])
    if frame.empty:
        return _report(path, frame, sources, [Problem("empty", 0, "the data hold no rows")])
    problems = [p for check in _ROW_CHECKS.values() if (p := check(frame, sources)) is not None]
    if len(frame):
        clean = _sorted_unique(frame)
        for found in (
            _find_gaps(clean),
            _find_span(clean, "late_start"),
            _find_span(clean, "early_end"),
        ):
            if found is not None:
                problems.append(found)
    return _report(path, frame, sources, problems)


def validate_bars(path: str | os.PathLike[str]) -> ValidationReport:
    """Check bar data without changing it.

    Problems looked for: missing required columns (``symbol``, ``timestamp``, ``close``),
    unsorted rows, duplicated (symbol, timestamp) rows, NaN / inf, prices ≤ 0, high < low or
    open / close outside [low, high], negative volume or amount, gaps (bars that other symbols
    have and a symbol lacks between its first and last day), and symbols that start after the
    first day or end before the last.

    Raises
    ------
    DataError
        When the files cannot be read at all (see :func:`read_bars`).
    """
    frame, sources = read_bars(path)
    return _validate(str(path), frame, sources)


# ---------------------------------------------------------------------------------------------
# loading with policies


_CHOICES: dict[str, tuple[str, ...]] = {
    "unsorted": ("sort", "error"),
    "duplicates": ("error", "drop"),
    "nonfinite": ("drop", "ffill", "error"),
    "nonpositive": ("error", "drop"),
    "ohlc": ("error", "drop"),
    "negative_volume": ("error", "drop"),
    "late_start": ("keep", "drop", "error"),
    "early_end": ("keep", "drop", "error"),
    "gaps": ("keep", "ffill", "error"),
}


@dataclass(frozen=True)
class LoadPolicy:
    """What :func:`load_bars` does with each kind of problem (defaults first).

    Attributes
    ----------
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
    late_start, early_end : {'keep', 'drop', 'error'}
        ``keep`` leaves the symbol in (masked in the panel where it has no bars). ``drop``
        removes the symbol, which uses knowledge of the future (survivorship bias).
    gaps : {'keep', 'ffill', 'error'}
        ``keep`` lets windows run over the bars that exist; ``ffill`` inserts each missing bar
        as a flat bar at the previous close with zero volume.
    """

    unsorted: str = "sort"
    duplicates: str = "error"
    nonfinite: str = "drop"
    nonpositive: str = "error"
    ohlc: str = "error"
    negative_volume: str = "error"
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


def _refuse(problem: Problem, source: str) -> DataError:
    choices = [c for c in _CHOICES[problem.kind] if c != "error"]
    hint = f"; pass --policy {problem.kind}={choices[0]} to {choices[0]} them" if choices else ""
    return DataError(f"{source}: {problem.describe()}{hint}")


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
            raise _refuse(problem, source)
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
            actions.append(f"{kind}: dropped {problem.message}")
    return frame, actions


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
            raise _refuse(problem, source)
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
            raise _refuse(problem, source)
        if policy.gaps == "ffill":
            before = len(frame)
            frame = _fill_gaps(frame)
            actions.append(
                f"gaps: inserted {len(frame) - before:,} flat bar(s) ({problem.message})"
            )
        else:
            actions.append(f"gaps: {problem.message}; kept, windows run over the bars present")
    return frame, actions


def load_bars(path: str | os.PathLike[str], policy: LoadPolicy | None = None) -> Bars:
    """Read, validate and clean bar data, applying ``policy`` to each problem found.

    Parameters
    ----------
    path : path-like
        See :func:`read_bars`.
    policy : LoadPolicy, optional
        What to do with each problem; the (safe) defaults of :class:`LoadPolicy` if omitted.

    Returns
    -------
    Bars
        ``actions`` lists, one line each, everything loading changed; nothing else changes.

    Raises
    ------
    DataError
        When the data cannot be read, lacks a required column, or has a problem whose policy
        is ``error`` (the message names the problem, its count, the first rows, and the
        policy that would accept it).
    """
    policy = policy or LoadPolicy()
    source = str(path)
    frame, sources = read_bars(path)
    report = _validate(source, frame, sources)
    if report.problems and report.problems[0].kind in ("missing_columns", "empty"):
        raise DataError(f"{source}: {report.problems[0].message}")
    frame, actions = _apply_row_policies(frame, sources, policy, source)
    frame = frame.drop(columns=["_file", "_line"])
    frame = frame.sort_values(["symbol", "timestamp"], kind="stable").reset_index(drop=True)
    frame, more = _apply_symbol_policies(frame, policy, source)
    actions.extend(more)
    frequency = _frequency(frame)
    return Bars(frame, frequency, source, tuple(actions), report)


# ---------------------------------------------------------------------------------------------
# samples


def _check_fraction(value: float, name: str, allow_zero: bool) -> float:
    low_ok = value >= 0.0 if allow_zero else value > 0.0
    if isinstance(value, bool) or not isinstance(value, int | float) or not low_ok or value >= 1:
        bound = "[0, 1)" if allow_zero else "(0, 1)"
        raise ConfigError(f"{name} must be a number in {bound}, got {value!r}")
    return float(value)


def split_days(
    days: NDArray[np.datetime64], test_fraction: float = 0.2, val_fraction: float = 0.0
) -> NDArray[np.int8]:
    """Split sorted trading days by time: train first, then validation, then test.

    Parameters
    ----------
    days : ndarray of datetime64, shape (D,)
        Distinct trading days, increasing.
    test_fraction : float
        Share of the days, the last ones, kept for testing (thesis: 0.2). At least one day.
    val_fraction : float
        Share of the days just before the test days kept for validation (0: none; else ≥ 1).

    Returns
    -------
    ndarray of int8, shape (D,)
        0 train, 1 validation, 2 test (indices into :data:`SPLITS`).
    """
    test_fraction = _check_fraction(test_fraction, "test_fraction", allow_zero=False)
    val_fraction = _check_fraction(val_fraction, "val_fraction", allow_zero=True)
    n = len(days)
    n_test = max(1, int(np.floor(n * test_fraction + 0.5)))
    n_val = max(1, int(np.floor(n * val_fraction + 0.5))) if val_fraction > 0 else 0
    n_train = n - n_test - n_val
    if n_train < 1:
        raise DataError(
            f"{n} trading day(s) are too few for a test share of {test_fraction} and a "
            f"validation share of {val_fraction}: at least one training day must remain"
        )
    return np.repeat(np.array([0, 1, 2], dtype=np.int8), [n_train, n_val, n_test])


@dataclass(frozen=True)
class Scaler:
    """Per-symbol z-scores (§5.3), fitted on training rows only.

    Attributes
    ----------
    symbols : tuple of str, shape (S,)
    feature_names : tuple of str, shape (F,)
    mean, std : ndarray, shape (S, F)
        Training mean and standard deviation (ddof 0) of each feature of each symbol; a
        constant feature gets std 1. NaN for a symbol without training rows.
    """

    symbols: tuple[str, ...]
    feature_names: tuple[str, ...]
    mean: NDArray[np.float64]
    std: NDArray[np.float64]

    @classmethod
    def fit(
        cls,
        values: NDArray[np.float64],
        symbol_code: NDArray[np.integer],
        use: NDArray[np.bool_],
        symbols: Sequence[str],
        feature_names: Sequence[str],
    ) -> Scaler:
        """Fit on the rows where ``use`` is true.

        Parameters
        ----------
        values : ndarray, shape (n, F)
        symbol_code : ndarray of int, shape (n,)
            Index into ``symbols`` of each row.
        use : ndarray of bool, shape (n,)
            The training rows.
        """
        n_sym, n_feat = len(symbols), values.shape[1]
        code = symbol_code[use]
        rows = values[use]
        count = np.bincount(code, minlength=n_sym).astype(np.float64)
        mean = np.full((n_sym, n_feat), np.nan)
        var = np.full((n_sym, n_feat), np.nan)
        seen = count > 0
        for j in range(n_feat):  # F is small; bincount is the vectorised grouped sum
            total = np.bincount(code, rows[:, j], minlength=n_sym)
            mean[seen, j] = total[seen] / count[seen]
            deviation = rows[:, j] - mean[code, j]
            var[seen, j] = np.bincount(code, deviation**2, minlength=n_sym)[seen] / count[seen]
        std = np.sqrt(var)
        std[std == 0] = 1.0
        return cls(tuple(symbols), tuple(feature_names), mean, std)

    def transform(
        self,
        values: NDArray[np.float64],
        symbol_code: NDArray[np.integer],
        symbols: Sequence[str],
    ) -> NDArray[np.float32]:
        """Scale ``values`` (n, F); row i belongs to ``symbols[symbol_code[i]]``.

        Returns
        -------
        ndarray of float32, shape (n, F)

        Raises
        ------
        DataError
            For a symbol the scaler has no statistics for.
        """
        fitted = np.isfinite(self.mean).all(axis=1)
        lookup = {s: i for i, s in enumerate(self.symbols) if fitted[i]}
        used = np.unique(symbol_code)
        unknown = [symbols[i] for i in used if symbols[i] not in lookup]
        if unknown:
            raise DataError(
                f"symbol(s) {', '.join(map(str, unknown[:5]))} had no bars in the training days: "
                "the per-symbol scaler has no statistics for them"
            )
        to_scaler = np.array([lookup.get(s, -1) for s in symbols], dtype=np.int64)
        code = to_scaler[symbol_code]
        return ((values - self.mean[code]) / self.std[code]).astype(np.float32)

    def state(self) -> dict[str, Any]:
        """Plain lists and arrays (checkpoint-safe with ``torch.load(weights_only=True)``)."""
        return {
            "symbols": list(self.symbols),
            "feature_names": list(self.feature_names),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Scaler:
        """Inverse of :meth:`state`."""
        return cls(
            tuple(state["symbols"]),
            tuple(state["feature_names"]),
            np.asarray(state["mean"], dtype=np.float64).reshape(len(state["symbols"]), -1),
            np.asarray(state["std"], dtype=np.float64).reshape(len(state["symbols"]), -1),
        )


def _runs(keys: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Position of each row inside its run of equal keys, and the length of that run."""
    n = keys.size
    change = np.ones(n, dtype=bool)
    change[1:] = keys[1:] != keys[:-1]
    starts = np.flatnonzero(change)
    run = np.cumsum(change) - 1
    lengths = np.diff(np.append(starts, n))
    return np.arange(n) - starts[run], lengths[run]


@dataclass(frozen=True)
class MarketDataset:
    """Samples of one feature set: windows of ``lag`` bars and the movement of the next bar.

    Sample k uses rows ``ends[k] − lag + 1 … ends[k]`` of :attr:`features` (one symbol, and
    one trading day for intraday bars) and is labelled by the close of row ``ends[k] + 1``
    against that of row ``ends[k]``. Nothing of size samples × lag is stored: :meth:`windows`
    gathers a batch when it is asked for.

    Attributes
    ----------
    features : ndarray of float32, shape (n, F)
        Scaled features of the rows kept (indicator warm-up rows removed).
    feature_names : tuple of str, shape (F,)
    target_index : int
        Column of the close (DARNN's target series).
    symbols : tuple of str, shape (S,)
    symbol_code : ndarray of int32, shape (n,)
        Index into ``symbols`` of each row.
    timestamps : ndarray of datetime64[ns], shape (n,)
    rows : ndarray of int64, shape (n,)
        Each row's index in the :class:`Bars` frame it came from.
    ends : ndarray of int64, shape (N,)
        Last row of each sample's window.
    label3 : ndarray of int8, shape (N,)
        0 down, 1 flat, 2 up (:data:`LABELS`); ``|r| ≤ tolerance`` is flat, r the return.
    split : ndarray of int8, shape (N,)
        0 train, 1 val, 2 test (:data:`SPLITS`), by the day of the bar predicted.
    lag : int
    frequency : str
    scaler : Scaler
    days : ndarray of datetime64[ns], shape (D,)
        Trading days; ``day_split`` gives their split.
    day_split : ndarray of int8, shape (D,)
    notes : tuple of str
        What building the samples left out or filled, one line each.
    """

    features: NDArray[np.float32]
    feature_names: tuple[str, ...]
    target_index: int
    symbols: tuple[str, ...]
    symbol_code: NDArray[np.int32]
    timestamps: NDArray[np.datetime64]
    rows: NDArray[np.int64]
    ends: NDArray[np.int64]
    label3: NDArray[np.int8]
    split: NDArray[np.int8]
    lag: int
    frequency: str
    scaler: Scaler
    days: NDArray[np.datetime64]
    day_split: NDArray[np.int8]
    notes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.ends.size)

    @property
    def binary(self) -> NDArray[np.int8]:
        """Binary label (N,): 1 up, 0 otherwise (§5.3)."""
        return (self.label3 == 2).astype(np.int8)

    def labels(self, kind: str = "three") -> NDArray[np.int8]:
        """``label3`` for ``kind='three'``, :attr:`binary` for ``'binary'``."""
        return self.label3 if kind == "three" else self.binary

    def indices(self, split: str) -> NDArray[np.int64]:
        """Indices of the samples of ``split`` ∈ {'train', 'val', 'test', 'all'}."""
        if split == "all":
            return np.arange(len(self))
        if split not in SPLITS:
            raise ConfigError(f"split must be one of train, val, test, all; got {split!r}")
        return np.flatnonzero(self.split == SPLITS.index(split))

    def windows(self, samples: NDArray[np.integer]) -> NDArray[np.float32]:
        """Gather the windows of ``samples`` (B,): float32 (B, lag, F), a new array."""
        offsets = np.arange(1 - self.lag, 1)
        return self.features[self.ends[np.asarray(samples)][:, None] + offsets]

    def target_times(self, samples: NDArray[np.integer] | None = None) -> NDArray[np.datetime64]:
        """Timestamps of the bars predicted (the row after each window)."""
        ends = self.ends if samples is None else self.ends[np.asarray(samples)]
        return self.timestamps[ends + 1]

    def sample_symbols(self, samples: NDArray[np.integer] | None = None) -> NDArray[np.int32]:
        """Symbol code of each sample."""
        ends = self.ends if samples is None else self.ends[np.asarray(samples)]
        return self.symbol_code[ends]

    def counts(self) -> dict[str, int]:
        """Samples per split."""
        return {name: int((self.split == i).sum()) for i, name in enumerate(SPLITS)}

    def fingerprint(self) -> str:
        """SHA-1 of the features, windows, labels and splits: equal data, equal fingerprint."""
        digest = hashlib.sha1(usedforsecurity=False)
        for array in (self.features, self.ends, self.label3, self.split, self.symbol_code):
            digest.update(np.ascontiguousarray(array).tobytes())
        digest.update("|".join((*self.feature_names, *self.symbols)).encode())
        return digest.hexdigest()


def _labels(close: NDArray[np.float64], ends: NDArray[np.int64], tolerance: float) -> NDArray:
    change = close[ends + 1] / close[ends] - 1.0
    return np.where(change > tolerance, 2, np.where(change < -tolerance, 0, 1)).astype(np.int8)


def make_dataset(
    bars: Bars,
    feature_set: str = "market",
    lag: int = 20,
    tolerance: float = 0.0,
    test_fraction: float = 0.2,
    val_fraction: float = 0.0,
    scaler: Scaler | None = None,
) -> MarketDataset:
    """Features, windows, labels, splits and scaling of bar data (§5.3).

    Parameters
    ----------
    bars : Bars
        From :func:`load_bars`.
    feature_set : {'market', 'indicator'}
        ``market``: the driving series the data has (open, high, low, volume, amount) and
        the close; ``indicator``: those and the eight indicators of table 5.1.
    lag : int
        Window length in bars (thesis: 20).
    tolerance : float
        A relative change of the close within ±tolerance is 'flat' (0: only an unchanged close).
    test_fraction, val_fraction : float
        See :func:`split_days`; the split of a sample is that of the day of the bar it predicts.
    scaler : Scaler, optional
        Statistics to reuse (evaluating a trained model on new data); fitted on the training
        days' rows when omitted.

    Returns
    -------
    MarketDataset

    Raises
    ------
    ConfigError
        For an unknown feature set, a lag < 1, a negative tolerance, or bad fractions.
    DataError
        When the data lacks a column the feature set needs, when no sample can be formed, or
        (with ``scaler``) for features or symbols the scaler was not fitted on.
    """
    from seqpgm.market.indicators import feature_frame

    if isinstance(lag, bool) or not isinstance(lag, int | np.integer) or lag < 1:
        raise ConfigError(f"lag must be a positive integer, got {lag!r}")
    if not isinstance(tolerance, int | float) or not np.isfinite(tolerance) or tolerance < 0:
        raise ConfigError(f"tolerance must be a number ≥ 0, got {tolerance!r}")
    frame = bars.frame
    stamps = frame["timestamp"].to_numpy()
    day_of_row = stamps.astype("datetime64[D]")
    days = np.unique(day_of_row)
    day_split = split_days(days, test_fraction, val_fraction)
    computed = feature_frame(frame, feature_set, bars.frequency, bars.source)
    notes = list(computed.notes)
    codes = pd.Categorical(frame["symbol"].to_numpy(), categories=list(bars.symbols)).codes
    codes = codes.astype(np.int32)
    row_split = day_split[np.searchsorted(days, day_of_row)]
    keep = computed.keep.copy()
    if scaler is None:
        scaler = Scaler.fit(
            computed.values[keep], codes[keep], row_split[keep] == 0, bars.symbols, computed.names
        )
        untrained = np.flatnonzero(~np.isfinite(scaler.mean).all(axis=1))
        if untrained.size:
            # Without training rows there is nothing to scale them by (and nothing was learned).
            lost = keep & np.isin(codes, untrained)
            keep &= ~lost
            notes.append(
                f"{untrained.size} symbol(s) have no bars in the training days, so no scaling "
                f"statistics; their {int(lost.sum()):,} bar(s) are left out: "
                f"{', '.join(bars.symbols[i] for i in untrained[:5])}"
            )
    elif scaler.feature_names != computed.names:
        raise DataError(
            f"{bars.source} gives features {', '.join(computed.names)}, but the model was "
            f"trained on {', '.join(scaler.feature_names)}"
        )
    rows = np.flatnonzero(keep)
    symbol_code, row_split = codes[rows], row_split[rows]
    values = computed.values[rows]
    day = day_of_row[rows].astype(np.int64)
    # Windows never cross a trading day for intraday bars, nor a symbol for daily ones.
    key = symbol_code.astype(np.int64)
    if bars.frequency == "intraday" and rows.size:
        key = key * (day.max() - day.min() + 1) + (day - day.min())
    position, length = _runs(key)
    ends = np.flatnonzero((position >= lag - 1) & (position <= length - 2)).astype(np.int64)
    if ends.size == 0:
        raise DataError(
            f"{bars.source}: no window of {lag} bars (plus the bar predicted) fits inside one "
            f"{'trading day' if bars.frequency == 'intraday' else 'symbol'}; use a smaller lag"
        )
    scaled = scaler.transform(values, symbol_code, bars.symbols)
    close = frame["close"].to_numpy()[rows]
    return MarketDataset(
        features=np.ascontiguousarray(scaled),
        feature_names=computed.names,
        target_index=computed.names.index("close"),
        symbols=bars.symbols,
        symbol_code=symbol_code,
        timestamps=stamps[rows],
        rows=rows.astype(np.int64),
        ends=ends,
        label3=_labels(close, ends, float(tolerance)),
        split=row_split[ends + 1].astype(np.int8),
        lag=int(lag),
        frequency=bars.frequency,
        scaler=scaler,
        days=days.astype("datetime64[ns]"),
        day_split=day_split,
        notes=tuple(notes),
    )


# ---------------------------------------------------------------------------------------------
# panel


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
            text += f"; {len(self.unknown)} listed symbol(s) not in the data left out"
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
