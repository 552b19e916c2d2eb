"""Bar files → one typed frame: columns mapped by their aliases, cells parsed strictly.

:func:`read_bars` reads one long file, a directory of them, or one file per symbol named
after it. Rows are left as they are (validation says what is wrong with them); timestamps
come out as the exchange's wall clock (:mod:`.timezones`), and with ``adjust`` the prices are
back-adjusted by the adjusted close.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from datetime import tzinfo
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.errors import DataError
from seqpgm.market.data.timezones import check_zone, to_exchange_time

__all__ = ["COLUMNS", "DRIVING", "NUMERIC", "PRICES", "REQUIRED", "read_bars"]

COLUMNS = ("symbol", "timestamp", "open", "high", "low", "close", "volume", "amount")
REQUIRED = ("symbol", "timestamp", "close")
PRICES = ("open", "high", "low", "close")
NUMERIC = ("open", "high", "low", "close", "volume", "amount")
DRIVING = ("open", "high", "low", "volume", "amount")
"""The thesis' driving series (§5.2.1); the close is the target series."""
_SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}
_MAX_EXAMPLES = 3

# Header aliases after normalisation (lower case, '_' and '-' as spaces); the first that is
# present wins. An adjusted close is only the close when the file has no raw close: with both,
# the raw close is the close and `adjust` scales the prices by adj / close.
_ALIASES: dict[str, tuple[str, ...]] = {
    "symbol": ("symbol", "ticker", "code", "stock", "ts code", "sec code", "secid", "instrument"),
    "timestamp": ("timestamp", "datetime", "date time", "trade time", "time", "date", "dt"),
    "open": ("open", "open price"),
    "high": ("high", "high price"),
    "low": ("low", "low price"),
    "close": ("close", "close price", "last", "price"),
    "volume": ("volume", "vol"),
    "amount": ("amount", "turnover", "value", "money"),
}
_ADJUSTED = ("adj close", "adjclose", "adjusted close")
_NAN_TEXT = {"nan", "inf", "+inf", "-inf", "infinity", "-infinity", "+infinity"}
# A zone or UTC offset right after a clock time: 09:31Z, 09:31:00+08:00, 09:31:00.5-0500, … UTC
_ZONE_SUFFIX = r"(?i)\d{2}:\d{2}(?::\d{2}(?:\.\d+)?)?\s*(z|[+-]\d{2}(?::?\d{2})?|utc|gmt)$"


def _normalise(name: str) -> str:
    return re.sub(r"[\s_\-]+", " ", str(name).strip().lower())


@dataclass
class _Source:
    """One input file: how its columns were mapped and what its timestamps carried."""

    path: Path
    kind: str
    renamed: dict[str, str] = field(default_factory=dict)
    ignored: list[str] = field(default_factory=list)
    zones: list[tzinfo] = field(default_factory=list)
    adjusted: str | None = None  # header of an adjusted close beside the raw close
    close_is_adjusted: str | None = None  # header of the adjusted close used as the close

    def where(self, line: int) -> str:
        # CSV positions are editor line numbers (header = line 1); Parquet ones are row numbers.
        return f"{self.path.name} {'line' if self.kind == 'csv' else 'row'} {line}"


@dataclass
class _Reading:
    """What :func:`_read` gives validation and loading."""

    frame: pd.DataFrame
    sources: list[_Source]
    notes: list[str]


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


def _map_adjusted(by_norm: dict[str, str], mapping: dict[str, list[str]], source: _Source) -> None:
    adjusted = next((by_norm[a] for a in _ADJUSTED if a in by_norm), None)
    if adjusted is None:
        return
    if "close" in mapping:
        mapping["adj_close"] = [adjusted]
        source.adjusted = adjusted
    else:
        mapping["close"] = [adjusted]
        source.renamed[adjusted] = "close"
        source.close_is_adjusted = adjusted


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
    _map_adjusted(by_norm, mapping, source)
    used.update(mapping.get("close", []))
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


def _shown(raw: pd.Series, rows: NDArray, source: _Source, lines: NDArray) -> str:
    return ", ".join(f"{source.where(int(lines[i]))}: {raw.iloc[i]!r}" for i in rows[:3])


def _text_times(text: pd.Series, aware: bool) -> pd.Series:
    try:
        stamps = pd.to_datetime(text, errors="coerce", format="ISO8601", utc=aware)
        if (stamps.isna() & text.notna()).any():
            with warnings.catch_warnings():
                # pandas warns that it parses element by element: slower, but wanted here
                warnings.simplefilter("ignore", UserWarning)
                stamps = pd.to_datetime(text, errors="coerce", utc=aware)
    except (ValueError, TypeError, OverflowError) as exc:
        raise DataError(f"the timestamps cannot be read ({exc}); give them in one format") from None
    return stamps


def _parse_text_times(raw: pd.Series, source: _Source, lines: NDArray) -> pd.Series:
    text = raw.astype("string").str.strip()
    text = text.mask(text == "")  # a blank cell is a missing timestamp, for validation to report
    suffix = text.str.extract(_ZONE_SUFFIX, expand=False)
    aware = suffix.notna().to_numpy()
    given = text.notna().to_numpy()
    if aware.any() and not aware[given].all():
        naive = np.flatnonzero(given & ~aware)
        raise DataError(
            f"{source.path}: {int(aware.sum()):,} timestamp(s) carry a time zone or UTC offset "
            f"and {naive.size:,} do not ({_shown(raw, naive, source, lines)}); give all of "
            "them in one form"
        )
    try:
        stamps = _text_times(text, bool(aware.any()))
    except DataError as exc:
        raise DataError(f"{source.path}: {exc}") from None
    bad = (stamps.isna() & text.notna()).to_numpy()
    if bad.any():
        first = np.flatnonzero(bad)
        raise DataError(
            f"{source.path}: {first.size} timestamp(s) cannot be read as dates / times "
            f"({_shown(raw, first, source, lines)}); use one format, e.g. 2015-01-05 09:31:00"
        )
    if aware.any():
        # One row per distinct suffix tells the zone / offset it stands for.
        firsts = pd.Series(np.arange(len(text)))[aware].groupby(suffix[aware].str.upper()).first()
        source.zones = list(
            {str(z): z for z in (pd.Timestamp(text.iloc[i]).tz for i in firsts)}.values()
        )
    return stamps


def _parse_times(raw: pd.Series, source: _Source, lines: NDArray) -> pd.Series:
    """Naive datetime64[ns]: the wall clock as given, or UTC instants for tz-aware input
    (whose zones go to ``source.zones``); NaT where the cell is blank."""
    if pd.api.types.is_datetime64_any_dtype(raw):
        stamps = raw
        if getattr(raw.dt, "tz", None) is not None:
            source.zones = [raw.dt.tz]
    elif pd.api.types.is_numeric_dtype(raw) and raw.notna().any():
        raise DataError(
            f"{source.path}: the timestamp column holds numbers; give dates / times as text "
            "(e.g. 2015-01-05 09:31) or as Parquet timestamps"
        )
    else:
        stamps = _parse_text_times(raw, source, lines)
    if getattr(stamps.dt, "tz", None) is not None:
        stamps = stamps.dt.tz_convert("UTC").dt.tz_localize(None)
    return stamps.astype("datetime64[ns]")


def _timestamps(raw: pd.DataFrame, cols: list[str]) -> pd.Series:
    """The timestamp column, or date + time joined (NA where either is blank)."""
    if len(cols) == 1:
        return raw[cols[0]]
    date, time = raw[cols[0]], raw[cols[1]].astype("string")
    if pd.api.types.is_datetime64_any_dtype(date):
        date = date.dt.strftime("%Y-%m-%d")
    return date.astype("string") + " " + time


def _symbols(raw: pd.DataFrame, mapping: dict, source: _Source, lines: NDArray) -> NDArray:
    if "symbol" not in mapping:
        # A file without a symbol column holds one symbol, named after the file.
        source.renamed[f"(file name {source.path.name})"] = "symbol"
        return np.full(len(raw), source.path.stem, dtype=object)
    symbols = raw[mapping["symbol"][0]]
    missing = symbols.isna().to_numpy() | (symbols.astype("string").str.strip() == "").to_numpy()
    if missing.any():
        first = np.flatnonzero(missing)
        raise DataError(
            f"{source.path}: {first.size} row(s) have no symbol (first: "
            f"{', '.join(source.where(int(lines[i])) for i in first[:3])})"
        )
    return symbols.astype(str).to_numpy()


def _back_adjust(frame: pd.DataFrame, adj_close: pd.Series, source: _Source) -> str:
    """Scale open / high / low / close by adj close / close (the standard back-adjustment)."""
    close = frame["close"].to_numpy()
    adj = adj_close.to_numpy()
    usable = np.isfinite(close) & np.isfinite(adj) & (close > 0) & (adj > 0)
    factor = np.full(close.shape, np.nan)
    np.divide(adj, close, out=factor, where=usable)
    prices = [c for c in PRICES if c in frame.columns]
    frame[prices] = frame[prices].to_numpy() * factor[:, None]
    note = (
        f"{source.path.name}: back-adjusted {', '.join(prices)} by {source.adjusted} / close "
        f"(factors {np.nanmin(factor):.4g} .. {np.nanmax(factor):.4g}; volume and amount as given)"
        if usable.any()
        else f"{source.path.name}: no row has a usable {source.adjusted} / close factor"
    )
    if not usable.all():
        note += (
            f"; {int((~usable).sum()):,} row(s) lack a usable factor (a close or "
            f"{source.adjusted} missing or ≤ 0): their prices are NaN"
        )
    return note


def _read_one(
    path: Path, source: _Source, mapping: dict, adjust: bool
) -> tuple[pd.DataFrame, list[str]]:
    originals = [c for cols in mapping.values() for c in cols]
    text = {c for key in ("symbol", "timestamp") for c in mapping.get(key, [])}
    raw = _read_table(path, source.kind, originals, text)
    lines = np.arange(len(raw)) + (2 if source.kind == "csv" else 0)
    frame = pd.DataFrame(index=pd.RangeIndex(len(raw)))
    frame["symbol"] = _symbols(raw, mapping, source, lines)
    if "timestamp" in mapping:
        stamps = _timestamps(raw, mapping["timestamp"])
        frame["timestamp"] = _parse_times(stamps, source, lines).to_numpy()
    for column in NUMERIC:
        if column in mapping:
            parsed = _parse_numbers(raw[mapping[column][0]], column, source, lines)
            frame[column] = parsed.to_numpy()
    frame["_line"] = lines
    notes = []
    if adjust and source.adjusted is None:
        found = (
            f"only {source.close_is_adjusted!r}"
            if source.close_is_adjusted
            else "no adjusted close"
        )
        raise DataError(
            f"{path}: adjusting the prices needs a raw close and an adjusted close (adj close, "
            f"adj_close); the file has {found}; leave --adjust out"
        )
    if source.adjusted is not None:
        if adjust:
            adj = _parse_numbers(raw[source.adjusted], source.adjusted, source, lines)
            notes.append(_back_adjust(frame, adj, source))
            source.ignored.remove(source.adjusted)
        else:
            notes.append(
                f"{path.name}: {source.adjusted!r} (an adjusted close) is not used: prices are "
                "as traded; pass --adjust to back-adjust open, high, low and close by it"
            )
    return frame, notes


def _is_bar_file(mapping: dict, header: list[str], path: Path) -> str | None:
    """None for a bar file; else why it is not one."""
    missing = [c for c in ("timestamp", "close") if c not in mapping]
    if not missing:
        return None
    return f"{path.name} (columns {', '.join(header) or 'none'}: no {' or '.join(missing)})"


def _read(path: str | os.PathLike[str], tz: str | None = None, adjust: bool = False) -> _Reading:
    """Read the files, skipping non-bar files of a directory, and convert time zones."""
    tz = check_zone(tz)
    root = Path(path)
    files = _files(root)
    frames, sources, notes, skipped = [], [], [], []
    for file in files:
        source = _Source(file, _SUFFIXES[file.suffix.lower()])
        header = _header(file, source.kind)
        mapping = _map_columns(header, source)
        why = _is_bar_file(mapping, header, file) if root.is_dir() else None
        if why is not None:
            skipped.append(why)
            continue
        frame, more = _read_one(file, source, mapping, adjust)
        frame["_file"] = len(sources)
        frames.append(frame)
        sources.append(source)
        notes.extend(more)
    if not frames:
        raise DataError(
            f"{root} holds no bar files (files with a timestamp and a close column); "
            f"skipped: {'; '.join(skipped)}"
        )
    if skipped:
        notes.insert(
            0, f"skipped {len(skipped)} file(s) that are not bar files: {'; '.join(skipped)}"
        )
    frame = pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]
    present = [c for c in COLUMNS if c in frame.columns]
    frame = frame[[*present, "_file", "_line"]]
    notes.extend(_zone_notes(frame, sources, tz, str(path)))
    return _Reading(frame, sources, notes)


def _zone_notes(
    frame: pd.DataFrame, sources: list[_Source], tz: str | None, where: str
) -> list[str]:
    """Convert tz-aware timestamps (UTC instants in ``frame``) to the exchange's wall clock."""
    aware = [s for s in sources if s.zones]
    if not aware:
        if tz is not None and "timestamp" in frame.columns:
            return [f"timestamps carry no time zone: taken as the wall clock of {tz} already"]
        return []
    if len(aware) < len(sources):
        naive = [s.path.name for s in sources if not s.zones]
        raise DataError(
            f"{where}: {', '.join(s.path.name for s in aware[:3])} give(s) timestamps with a "
            f"time zone, {', '.join(naive[:3])} without; give all files in one form"
        )
    zones = list({str(z): z for s in aware for z in s.zones}.values())
    wall, note = to_exchange_time(frame["timestamp"], frame["symbol"].to_numpy(), zones, tz, where)
    frame["timestamp"] = wall.to_numpy()
    return [note]


def read_bars(
    path: str | os.PathLike[str], tz: str | None = None, adjust: bool = False
) -> tuple[pd.DataFrame, list[_Source]]:
    """Read bar files as they are: columns mapped and typed, rows untouched.

    Parameters
    ----------
    path : path-like
        A ``.csv`` / ``.parquet`` file, or a directory of them (read in name order; files
        without a timestamp and a close column, such as a sectors file, are skipped and
        listed in the report). A file with a symbol column may hold any number of symbols;
        one without holds one symbol, named after the file (``SH600000.csv`` → ``SH600000``).
    tz : str, optional
        The exchange's time zone (IANA name): tz-aware timestamps are converted to its wall
        clock; naive ones are taken to be in it already. See :mod:`.timezones`.
    adjust : bool
        With a raw close and an adjusted close (``adj close``, ``adj_close``, ``Adj Close``):
        scale open, high, low and close by adj close / close (the standard back-adjustment,
        so that splits and dividends do not look like crashes). Without ``adjust`` the
        adjusted close is not used.

    Returns
    -------
    frame : DataFrame
        ``symbol`` (str), ``timestamp`` (datetime64[ns], the exchange's wall clock; NaT where
        blank), the numeric columns found among open, high, low, close, volume, amount
        (float64), and ``_file`` / ``_line`` locating each row in its file. Column headers are
        matched case-insensitively, with the aliases in ``_ALIASES`` (``Date``, ``Ticker``,
        ``date`` + ``time``, …).
    sources : list
        Per bar file: its path and the columns renamed and ignored.

    Raises
    ------
    ConfigError
        For an unknown time zone.
    DataError
        For a missing, unreadable or corrupt file, an unsupported file type, a cell that is
        not a number or a time, a row without a symbol, tz-aware timestamps that need ``tz``
        (see :mod:`.timezones`), or ``adjust`` without both closes.
    """
    reading = _read(path, tz, adjust)
    return reading.frame, reading.sources
