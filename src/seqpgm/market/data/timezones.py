"""Time zones of bar timestamps: the exchange's wall clock is what defines a trading day.

A trading day is a calendar day where the exchange is, so every timestamp ends up as the
exchange's local wall clock (naive ``datetime64[ns]``):

* naive timestamps are taken to be that wall clock already and stay as they are;
* tz-aware ones (``…Z``, ``…+08:00``, ``… UTC``, tz-aware Parquet columns) are converted to the
  zone given by ``tz`` (``--tz America/New_York``), which handles a daylight-saving change
  inside the file;
* without ``tz``, tz-aware timestamps that all carry one zone keep that zone's wall clock,
  unless that would split a session over two calendar days (UTC times of a Sydney session, say);
  that, and timestamps with several UTC offsets (a file across a DST change), are refused with a
  message that names ``--tz``.

This module sits between :mod:`.reading` (which parses) and the rest: validation and loading
both need timestamps in the exchange's zone, so the conversion happens once, while reading.
"""

from __future__ import annotations

import difflib
import functools
import zoneinfo
from datetime import tzinfo

import numpy as np
import pandas as pd

from seqpgm.errors import ConfigError, DataError

__all__ = ["check_zone", "to_exchange_time"]

SESSION_BREAK = pd.Timedelta(hours=4)
"""Bars of one symbol less than this apart belong to one session (the longest lunch break of
the big exchanges is 1.5 h; the shortest overnight break of equity markets is over 15 h)."""


@functools.cache
def _zone_names() -> tuple[str, ...]:
    return tuple(sorted(zoneinfo.available_timezones()))


def check_zone(tz: str | None, what: str = "--tz") -> str | None:
    """Return ``tz`` when it names a time zone (IANA, e.g. ``America/New_York``) or is None.

    Raises
    ------
    ConfigError
        For anything else, with the closest zone names.
    """
    if tz is None:
        return None
    if not isinstance(tz, str) or not tz.strip():
        raise ConfigError(f"{what} must be a time zone name such as America/New_York, got {tz!r}")
    try:
        zoneinfo.ZoneInfo(tz)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError):
        close = difflib.get_close_matches(tz, _zone_names(), n=3, cutoff=0.6)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ConfigError(
            f"{what} {tz!r} is not a known time zone{hint}; use an IANA name such as "
            "America/New_York, Europe/London, Asia/Shanghai or UTC"
        ) from None
    return tz


def _label(zone: tzinfo) -> str:
    name = str(zone)
    return "UTC" if name in ("UTC", "UTC+00:00", "UTC-00:00") else name


def _session_split(symbol: np.ndarray, wall: pd.Series) -> str | None:
    """The first place where one session of a symbol runs over midnight, or None."""
    order = np.lexsort((wall.to_numpy(), symbol))
    stamps = wall.to_numpy()[order]
    names = symbol[order]
    known = ~np.isnat(stamps)
    stamps, names = stamps[known], names[known]
    same = names[1:] == names[:-1]
    close = (stamps[1:] - stamps[:-1]) < SESSION_BREAK.to_timedelta64()
    other_day = stamps[1:].astype("datetime64[D]") != stamps[:-1].astype("datetime64[D]")
    split = np.flatnonzero(same & close & other_day)
    if split.size == 0:
        return None
    at = split[0]
    return f"{names[at]} {pd.Timestamp(stamps[at])} → {pd.Timestamp(stamps[at + 1])}"


def to_exchange_time(
    instants: pd.Series,
    symbol: np.ndarray,
    zones: list[tzinfo],
    tz: str | None,
    source: str,
) -> tuple[pd.Series, str]:
    """Wall clock of tz-aware timestamps in the exchange's zone.

    Parameters
    ----------
    instants : Series of datetime64[ns], shape (n,)
        The timestamps as UTC instants (NaT where blank).
    symbol : ndarray of str, shape (n,)
    zones : list of tzinfo
        The distinct zones / UTC offsets the input carried.
    tz : str, optional
        The exchange's zone (checked by :func:`check_zone`).
    source : str
        The data, for messages.

    Returns
    -------
    wall : Series of datetime64[ns], shape (n,)
    note : str
        What was done, in words, for the report.

    Raises
    ------
    DataError
        Without ``tz``, for several UTC offsets or for one zone whose wall clock would split a
        session over two calendar days.
    """
    labels = sorted({_label(z) for z in zones})
    utc = instants.dt.tz_localize("UTC")
    if tz is not None:
        wall = utc.dt.tz_convert(tz).dt.tz_localize(None).astype("datetime64[ns]")
        return wall, f"timestamps given in {', '.join(labels)}, converted to {tz}"
    if len(labels) > 1:
        raise DataError(
            f"{source}: the timestamps carry {len(labels)} different UTC offsets "
            f"({', '.join(labels)}: a daylight-saving change?); pass the exchange's time zone "
            "with --tz (e.g. --tz America/New_York) to convert them to its wall clock"
        )
    wall = utc.dt.tz_convert(zones[0]).dt.tz_localize(None).astype("datetime64[ns]")
    split = _session_split(symbol, wall)
    if split is not None:
        raise DataError(
            f"{source}: the timestamps are in {labels[0]}, where a trading session runs over "
            f"midnight ({split}), so days would be split; pass the exchange's time zone with "
            "--tz (e.g. --tz Australia/Sydney)"
        )
    return wall, (
        f"timestamps given in {labels[0]}: that wall clock defines the trading days "
        "(pass --tz to convert them to the exchange's zone)"
    )
