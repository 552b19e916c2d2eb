"""A synthetic minute-bar market with sectors whose leaders move first (thesis §5.1's lead-lag).

The CSI data of chapter 5 is not public. This generator plants the structure the MRF head of
§5.2.2 is meant to exploit, so that a model that knows the sectors can be shown to win:

* every sector s has a latent factor f_s, an AR(1) process (coefficient ``phi``) driven by
  Gaussian news and by rare sector-wide shocks;
* stock i of sector s has the log-return ``r_i(t) = γ_i m(t) + β_i f_s(t − d_i) + ε_i(t)``:
  a market factor m, its sector's factor *delayed by d_i minutes*, and idiosyncratic noise.
  Leaders (the highest index weights of their sector) have d_i = 0; the laggards 1 … max_delay,
  longer for lower weights (§5.1: large, liquid stocks lead);
* some bars see no trade ("flat bars": OHLC = the previous close, zero volume), and prices sit
  on a tick grid, so unchanged closes occur, as in real minute data;
* volume rises with the size of the move and follows a U-shaped intraday profile; amount is
  volume × the bar's mean price.

* log prices are pulled back towards their start with a half-life of a day, so that the
  per-symbol z-scores of price levels (§5.3) are not dominated by a weeks-long random walk.

So a laggard's next move is partly known from its leaders' last moves (d_i ≥ 1), while its own
history predicts it only through the autocorrelation phi of the sector factor: a linear model
of one stock's window reaches about 58 % on the binary label, a sector-aware predictor more.

Optional *volatility regimes* (``volatile_bars``, ``seqpgm market synth --regimes``): each
sector alternates calm spells, as above, and volatile ones (mean lengths ``calm_bars`` and
``volatile_bars``, geometric) in which its factor has the coefficient ``volatile_phi`` (by
default no momentum) and ``volatile_ratio`` times the std, and in which every log price it
drives is pulled back with the half-life ``volatile_halflife``. The size of a stock's recent
moves then tells whether its momentum holds or its price reverts: the kind of information
MMPL's DARNN_volat (§5.2.1) is there to extract. docs/deviations.md measures what the
models make of it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.signal import lfilter

from seqpgm._util.io import atomic_write, output_dir, write_json
from seqpgm.errors import InputError

__all__ = ["PlantedStructure", "SyntheticMarket", "synthesize", "write_synthetic"]

SYNTH_FILES = ("bars.parquet", "sectors.csv", "structure.json")
_VOLATILE_BARS = 60.0  # mean length of the volatile spells of ``regimes=True``
_MORNING_OPEN = 9 * 60 + 31  # minutes after midnight of the first bar of each CSI session
_AFTERNOON_OPEN = 13 * 60 + 1
_HALF_SESSION = 120  # minutes in each of the two sessions


@dataclass(frozen=True)
class PlantedStructure:
    """What :func:`synthesize` planted, per symbol (arrays in the order of ``symbols``).

    Attributes
    ----------
    symbols : tuple of str, shape (N,)
    sector : tuple of str, shape (N,)
    weight : ndarray, shape (N,)
        Index weight, normalised to sum 1 within each sector; leaders have the largest.
    delay : ndarray of int, shape (N,)
        d_i in bars: 0 for leaders.
    beta : ndarray, shape (N,)
        Loading β_i on the sector factor.
    leaders : dict of str to tuple of str
        Leading symbols per sector.
    phi : float
        AR(1) coefficient of the sector factors in the calm regime.
    volatile_phi : float
        Their coefficient in the volatile regime.
    volatile : ndarray of bool, shape (T, N)
        Whether the regime of the sector factor that bar t of symbol i reads (its sector's,
        d_i bars earlier) is the volatile one.
    """

    symbols: tuple[str, ...]
    sector: tuple[str, ...]
    weight: NDArray[np.float64]
    delay: NDArray[np.int64]
    beta: NDArray[np.float64]
    leaders: dict[str, tuple[str, ...]]
    phi: float
    volatile_phi: float
    volatile: NDArray[np.bool_]

    def to_dict(self) -> dict[str, Any]:
        """Plain lists, for JSON (the regimes as each symbol's share of volatile bars)."""
        return {
            "symbols": list(self.symbols),
            "sector": list(self.sector),
            "weight": self.weight.tolist(),
            "delay": self.delay.tolist(),
            "beta": self.beta.tolist(),
            "leaders": {k: list(v) for k, v in self.leaders.items()},
            "phi": self.phi,
            "volatile_phi": self.volatile_phi,
            "volatile_share": self.volatile.mean(axis=0).tolist(),
        }


@dataclass(frozen=True)
class SyntheticMarket:
    """A generated market.

    Attributes
    ----------
    bars : DataFrame
        ``symbol, timestamp, open, high, low, close, volume, amount``, sorted by symbol then
        time, in the input format of :func:`seqpgm.market.load_bars`.
    sectors : DataFrame
        ``symbol, sector, weight``, the input format of :func:`seqpgm.market.read_sectors`.
    structure : PlantedStructure
    """

    bars: pd.DataFrame
    sectors: pd.DataFrame
    structure: PlantedStructure


def _check_count(value: int, name: str, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise InputError(f"{name} must be an integer ≥ {low}, got {value!r}")
    if high is not None and value > high:
        raise InputError(f"{name} must be at most {high}, got {value!r}")


def _check_dynamics(
    *,
    phi: float,
    volatile_phi: float,
    halflife: float | None,
    volatile_halflife: float | None,
    volatile_ratio: float,
    calm_bars: float,
    volatile_bars: float | None,
) -> None:
    """Refuse price dynamics :func:`synthesize` cannot generate (NaN fails every check)."""
    for name, value in (("phi", phi), ("volatile_phi", volatile_phi)):
        if not -1.0 < value < 1.0:
            raise InputError(f"{name} must lie in (-1, 1), got {value}")
    for name, bars in (("halflife", halflife), ("volatile_halflife", volatile_halflife)):
        if bars is not None and not bars > 0.0:
            raise InputError(f"{name} must be a positive number of bars, got {bars}")
    if not volatile_ratio >= 1.0:
        raise InputError(f"volatile_ratio must be at least 1, got {volatile_ratio}")
    for name, bars in (("calm_bars", calm_bars), ("volatile_bars", volatile_bars)):
        if bars is not None and not bars >= 1.0:
            raise InputError(f"{name} must be at least 1 (bars), got {bars}")


def _within_sector_shares(
    values: NDArray[np.float64], sector_of: NDArray[np.int64]
) -> NDArray[np.float64]:
    """``values`` divided by their sector's sum: index weights that sum to 1 in each sector."""
    return values / np.bincount(sector_of, values)[sector_of]


def _regimes(
    rng: np.random.Generator, steps: int, n_sectors: int, calm_bars: float, volatile_bars: float
) -> NDArray[np.bool_]:
    """(steps, n_sectors): whether each sector is in its volatile regime at each step.

    Each sector alternates calm and volatile spells of geometric lengths with means
    ``calm_bars`` and ``volatile_bars``, starting in a regime drawn from the stationary shares.
    """
    volatile = np.zeros((steps, n_sectors), dtype=bool)
    mean_length = np.array([calm_bars, volatile_bars])
    for sector in range(n_sectors):
        state = int(rng.random() < volatile_bars / (calm_bars + volatile_bars))
        t = 0
        while t < steps:
            length = int(rng.geometric(1.0 / mean_length[state]))
            volatile[t : t + length, sector] = bool(state)
            t += length
            state = 1 - state
    return volatile


def _switching_ar1(
    coefficient: NDArray[np.float64], news: NDArray[np.float64]
) -> NDArray[np.float64]:
    """f(t) = coefficient(t) f(t − 1) + news(t), f(−1) = 0, column by column."""
    factor = np.empty_like(news)
    previous = np.zeros(news.shape[1])
    for t in range(news.shape[0]):
        previous = coefficient[t] * previous + news[t]
        factor[t] = previous
    return factor


def _pull(halflife: float | None) -> float:
    """The share of a log price's distance to its start removed per bar (0: no pull)."""
    return 0.0 if halflife is None else 1.0 - 0.5 ** (1.0 / halflife)


def _pulled(log_return: NDArray[np.float64], pull: NDArray[np.float64]) -> NDArray[np.float64]:
    """x(t) = (1 − pull(t)) x(t − 1) + log_return(t), x(−1) = 0: log prices over their start."""
    return _switching_ar1(1.0 - pull, log_return)


def _timestamps(days: int, bars_per_day: int, start: str) -> NDArray[np.datetime64]:
    """Bar end times: CSI sessions 09:31-11:30 and 13:01-15:00 (daily bars: the date)."""
    dates = pd.bdate_range(start, periods=days)
    if bars_per_day == 1:
        return dates.to_numpy().astype("datetime64[ns]")
    k = np.arange(bars_per_day)
    minutes = np.where(k < _HALF_SESSION, _MORNING_OPEN + k, _AFTERNOON_OPEN + k - _HALF_SESSION)
    stamps = dates.to_numpy().astype("datetime64[m]")[:, None] + minutes.astype("timedelta64[m]")
    return stamps.ravel().astype("datetime64[ns]")


def synthesize(
    n_sectors: int = 4,
    stocks_per_sector: int = 6,
    days: int = 20,
    seed: int = 0,
    *,
    bars_per_day: int = 240,
    start: str = "2015-01-05",
    phi: float = 0.5,
    sector_vol: float = 8e-4,
    market_vol: float = 3e-4,
    noise_vol: float = 6e-4,
    shocks_per_day: float = 2.0,
    shock_vol: float = 4e-3,
    flat_prob: float = 0.01,
    max_delay: int = 3,
    tick: float = 0.01,
    halflife: float | None = 240.0,
    volatile_phi: float = 0.0,
    volatile_ratio: float = 3.0,
    volatile_halflife: float | None = 30.0,
    calm_bars: float = 180.0,
    volatile_bars: float | None = None,
    shuffle_sectors: int | None = None,
) -> SyntheticMarket:
    """Generate minute bars of ``n_sectors × stocks_per_sector`` stocks over ``days`` days.

    Parameters
    ----------
    n_sectors, stocks_per_sector : int
        Market size N = n_sectors · stocks_per_sector.
    days : int
        Trading days (business days from ``start``).
    seed : int
        Everything is a pure function of the arguments and this seed.
    bars_per_day : int
        1..240; 240 gives the CSI minute calendar, 1 gives daily bars stamped with the date.
    start : str
        First trading day.
    phi : float
        AR(1) coefficient of the sector factors in the calm regime, in (−1, 1): momentum
        where positive.
    sector_vol, market_vol, noise_vol : float
        Per-bar standard deviations of the sector factor (stationary, calm regime), the market
        factor and the idiosyncratic noise, in log-return units.
    shocks_per_day : float
        Expected sector-wide shocks per sector per day; each adds N(0, shock_vol²) to f_s.
    flat_prob : float
        Probability that a bar sees no trade.
    max_delay : int
        Longest lag d_i of a laggard, in bars.
    tick : float
        Price grid.
    halflife : float or None
        Half-life in bars of the pull of each log price back to its start (None: no pull, a
        pure random walk).
    volatile_phi : float
        AR(1) coefficient of the sector factors in the volatile regime, in (−1, 1).
    volatile_ratio : float
        Stationary std of the sector factor in the volatile regime over that in the calm one
        (≥ 1).
    volatile_halflife : float or None
        Half-life in bars of the pull of each log price back to its start while the sector
        factor the stock reads is volatile (None: ``halflife`` throughout).
    calm_bars, volatile_bars : float or None
        Mean durations in bars of the two regimes of each sector (geometric; ≥ 1). None for
        ``volatile_bars`` (the default): no volatile regime, and the ``volatile_*`` options
        are not read.
    shuffle_sectors : int or None
        None: ``sectors`` holds the planted sectors. An int: the control of a sector model,
        ``sectors`` holds the sector labels permuted across the symbols with this seed (each
        sector keeps its size, the weights are renormalised within the new sectors); the bars
        and ``structure`` are those of the planted market, unchanged.

    Returns
    -------
    SyntheticMarket
    """
    _check_count(n_sectors, "n_sectors", 1)
    _check_count(stocks_per_sector, "stocks_per_sector", 1)
    _check_count(days, "days", 2)
    _check_count(bars_per_day, "bars_per_day", 1, 2 * _HALF_SESSION)
    _check_count(max_delay, "max_delay", 1)
    if shuffle_sectors is not None:
        _check_count(shuffle_sectors, "shuffle_sectors", 0)
    if not 0.0 <= flat_prob < 1.0:
        raise InputError(f"flat_prob must lie in [0, 1), got {flat_prob}")
    _check_dynamics(
        phi=phi,
        volatile_phi=volatile_phi,
        halflife=halflife,
        volatile_halflife=volatile_halflife,
        volatile_ratio=volatile_ratio,
        calm_bars=calm_bars,
        volatile_bars=volatile_bars,
    )
    rng = np.random.default_rng(seed)
    n_stocks = n_sectors * stocks_per_sector
    n_bars = days * bars_per_day
    sector_of = np.repeat(np.arange(n_sectors), stocks_per_sector)
    rank = np.tile(np.arange(stocks_per_sector), n_sectors)

    # Index weights fall with rank (±10 % noise cannot reorder a 0.67 ratio); the top quarter
    # of each sector leads, the others follow later the lower their weight.
    raw_weight = np.exp(-0.4 * rank) * rng.uniform(0.9, 1.1, n_stocks)
    weight = _within_sector_shares(raw_weight, sector_of)
    n_leaders = max(1, stocks_per_sector // 4)
    n_laggards = max(1, stocks_per_sector - n_leaders)
    delay = np.where(rank < n_leaders, 0, 1 + ((rank - n_leaders) * max_delay) // n_laggards)
    beta = rng.uniform(0.8, 1.2, n_stocks)
    gamma = rng.uniform(0.5, 1.5, n_stocks)

    # Sector factors, with max_delay extra leading bars so every laggard has a delayed value.
    steps = n_bars + max_delay
    innovation = rng.standard_normal((steps, n_sectors))
    shocks = rng.random((steps, n_sectors)) < shocks_per_day / bars_per_day
    shock = shocks * rng.normal(0.0, shock_vol, (steps, n_sectors))
    if volatile_bars is None:
        volatile = np.zeros((steps, n_sectors), dtype=bool)
        news = sector_vol * np.sqrt(1.0 - phi**2) * innovation + shock
        factor = lfilter([1.0], [1.0, -phi], news, axis=0)
    else:
        # A stream of its own, so that the other draws are those of the market without regimes.
        regime_rng = np.random.default_rng([seed, 1])
        volatile = _regimes(regime_rng, steps, n_sectors, calm_bars, volatile_bars)
        coefficient = np.where(volatile, volatile_phi, phi)
        vol = np.where(volatile, volatile_ratio * sector_vol, sector_vol)
        news = vol * np.sqrt(1.0 - coefficient**2) * innovation + shock
        factor = _switching_ar1(coefficient, news)
    rows = np.arange(n_bars)[:, None] + max_delay - delay[None, :]
    sector_move = factor[rows, sector_of[None, :]]  # (T, N): f_s(t − d_i)
    volatile_read = volatile[rows, sector_of[None, :]]
    market = rng.normal(0.0, market_vol, (n_bars, 1))
    noise = rng.normal(0.0, noise_vol, (n_bars, n_stocks))
    log_return = gamma * market + beta * sector_move + noise

    start_price = np.exp(rng.uniform(np.log(50.0), np.log(500.0), n_stocks))
    # Log prices drift back towards their start with the given half-life, so that weeks of
    # minute bars are not one long random-walk trend next to which a minute's move is lost.
    pull = _pull(halflife)
    if volatile_bars is None or volatile_halflife is None:
        log_price = lfilter([1.0], [1.0, pull - 1.0], log_return, axis=0)
    else:
        # in volatile spells prices revert faster: the move's direction depends on the level
        log_price = _pulled(log_return, np.where(volatile_read, _pull(volatile_halflife), pull))
    latent = start_price * np.exp(log_price)
    # A bar without trade shows the last traded price; the latent move lands on the next trade.
    traded = rng.random((n_bars, n_stocks)) >= flat_prob
    traded[0] = True
    last_trade = np.maximum.accumulate(np.where(traded, np.arange(n_bars)[:, None], 0), axis=0)
    close_t = np.rint(latent[last_trade, np.arange(n_stocks)] / tick).astype(np.int64)
    open_t = np.vstack([np.rint(start_price / tick).astype(np.int64), close_t[:-1]])
    # Wicks in whole ticks keep high ≥ max(open, close) and low ≤ min(open, close) exactly.
    scale = np.sqrt(sector_vol**2 + market_vol**2 + noise_vol**2) * latent / tick
    wick_up = np.floor(np.abs(rng.normal(0.0, 0.5, (n_bars, n_stocks))) * scale).astype(np.int64)
    wick_down = np.floor(np.abs(rng.normal(0.0, 0.5, (n_bars, n_stocks))) * scale)
    high_t = np.maximum(open_t, close_t) + wick_up * traded
    low_t = np.maximum(np.minimum(open_t, close_t) - wick_down.astype(np.int64) * traded, 1)

    minute = np.arange(n_bars) % bars_per_day
    profile = 1.0 + 0.8 * np.cos(2.0 * np.pi * minute / bars_per_day)  # busy open and close
    base_volume = 10.0 ** rng.uniform(3.0, 4.0, n_stocks)
    size = np.abs(log_return) / np.sqrt(sector_vol**2 + noise_vol**2)
    lots = base_volume * profile[:, None] * (1.0 + size) * rng.lognormal(0.0, 0.4, size.shape)
    volume = np.where(traded, np.maximum(100.0, np.round(lots / 100.0) * 100.0), 0.0)

    def price(ticks: NDArray[np.int64]) -> NDArray[np.float64]:
        return np.round(ticks * tick, 10)

    o, h, lo, c = price(open_t), price(high_t), price(low_t), price(close_t)
    amount = np.round(volume * (o + h + lo + c) / 4.0, 2)

    sector_names = [f"S{j}" for j in range(n_sectors)]
    symbols = [f"S{j}_{k:02d}" for j, k in zip(sector_of, rank, strict=True)]
    stamps = _timestamps(days, bars_per_day, start)
    bars = pd.DataFrame(
        {
            "symbol": np.repeat(np.array(symbols, dtype=object), n_bars),
            "timestamp": np.tile(stamps, n_stocks),
            # (T, N) arrays → long format, one symbol after another
            "open": o.T.ravel(),
            "high": h.T.ravel(),
            "low": lo.T.ravel(),
            "close": c.T.ravel(),
            "volume": volume.T.ravel(),
            "amount": amount.T.ravel(),
        }
    )
    listed_sector, listed_weight = sector_of, weight
    if shuffle_sectors is not None:
        # A generator of its own, so that the bars do not depend on the control's seed.
        listed_sector = np.random.default_rng(shuffle_sectors).permutation(sector_of)
        listed_weight = _within_sector_shares(weight, listed_sector)
    sectors = pd.DataFrame(
        {
            "symbol": symbols,
            "sector": [sector_names[j] for j in listed_sector],
            "weight": np.round(listed_weight, 6),
        }
    )
    structure = PlantedStructure(
        symbols=tuple(symbols),
        sector=tuple(sector_names[j] for j in sector_of),
        weight=weight,
        delay=delay.astype(np.int64),
        beta=beta,
        leaders={
            name: tuple(
                s for s, j, d in zip(symbols, sector_of, delay, strict=True) if j == i and d == 0
            )
            for i, name in enumerate(sector_names)
        },
        phi=float(phi),
        volatile_phi=float(volatile_phi) if volatile_bars is not None else float(phi),
        volatile=volatile_read,
    )
    return SyntheticMarket(bars, sectors, structure)


def write_synthetic(
    out: str | os.PathLike[str], overwrite: bool = False, regimes: bool = False, **options: Any
) -> SyntheticMarket:
    """Generate a market with :func:`synthesize` and write it into ``out``.

    Writes ``bars.parquet`` (the input format), ``sectors.csv`` (``symbol, sector, weight``)
    and ``structure.json`` (the planted structure, and whether ``sectors.csv`` holds it or
    labels shuffled by ``shuffle_sectors``), each atomically.

    Parameters
    ----------
    out : path-like
        Output directory; one holding an earlier market is refused unless ``overwrite``.
    overwrite : bool
        Replace an earlier market in ``out``.
    regimes : bool
        Add the volatility regimes (volatile spells of 60 bars on average; the other regime
        options at their defaults unless ``options`` sets them).
    **options
        Passed to :func:`synthesize`.
    """
    if regimes:
        options = {"volatile_bars": _VOLATILE_BARS, **options}
    market = synthesize(**options)
    directory: Path = output_dir(out, owns=SYNTH_FILES, overwrite=overwrite)
    atomic_write(directory / "bars.parquet", lambda tmp: market.bars.to_parquet(tmp, index=False))
    atomic_write(directory / "sectors.csv", lambda tmp: market.sectors.to_csv(tmp, index=False))
    shuffled = options.get("shuffle_sectors")
    listed = "planted" if shuffled is None else f"shuffled with seed {shuffled}"
    write_json(directory / "structure.json", market.structure.to_dict() | {"sectors_csv": listed})
    return market
