import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from seqpgm.errors import InputError
from seqpgm.market._cli import app
from seqpgm.market.data import load_bars, read_sectors, validate_bars
from seqpgm.market.synthetic import synthesize, write_synthetic

runner = CliRunner()


@pytest.fixture(scope="module")
def market():
    return synthesize(n_sectors=3, stocks_per_sector=4, days=6, seed=3)


def test_layout_and_determinism(market):
    bars = market.bars
    assert list(bars.columns) == [
        "symbol",
        "timestamp",
        "open",
        "high",
        "low",
        "close",
        "volume",
        "amount",
    ]
    assert len(bars) == 12 * 6 * 240
    stamps = bars.loc[bars["symbol"] == "S0_00", "timestamp"]
    assert (
        str(stamps.iloc[0]) == "2015-01-05 09:31:00"
        and str(stamps.iloc[119]) == "2015-01-05 11:30:00"
    )
    assert (
        str(stamps.iloc[120]) == "2015-01-05 13:01:00"
        and str(stamps.iloc[239]) == "2015-01-05 15:00:00"
    )
    again = synthesize(n_sectors=3, stocks_per_sector=4, days=6, seed=3)
    pd.testing.assert_frame_equal(again.bars, bars)
    other = synthesize(n_sectors=3, stocks_per_sector=4, days=6, seed=4)
    assert not other.bars["close"].equals(bars["close"])


def test_bars_are_valid_with_flat_bars(tmp_path, market):
    path = tmp_path / "bars.parquet"
    market.bars.to_parquet(path)
    assert validate_bars(path).ok
    close = market.bars["close"].to_numpy().reshape(12, -1)
    flat = np.diff(close, axis=1) == 0
    assert 0.01 < flat.mean() < 0.1
    assert (market.bars["volume"] == 0).any()  # bars without trade


def test_planted_structure(market):
    s = market.structure
    assert s.symbols == tuple(market.sectors["symbol"])
    for sector, leaders in s.leaders.items():
        members = [i for i, x in enumerate(s.sector) if x == sector]
        weights = s.weight[members]
        assert weights.sum() == pytest.approx(1.0)
        top = s.symbols[members[int(np.argmax(weights))]]
        assert top in leaders and all(s.delay[s.symbols.index(x)] == 0 for x in leaders)
        assert set(leaders) == {s.symbols[i] for i in members if s.delay[i] == 0}
        assert (np.diff(s.delay[members]) >= 0).all()  # lower weight, longer delay
        assert s.delay[members].max() >= 1


def _returns(market):
    n = len(market.structure.symbols)
    close = market.bars["close"].to_numpy().reshape(n, -1).T
    return np.diff(np.log(close), axis=0)  # (T − 1, N): returns[t] moves bar t to t + 1


def test_a_model_that_uses_the_sectors_wins(market):
    """Least squares on the last 3 returns of the stock alone, against the same plus its
    sector leaders' last 3 returns; fitted on the first 80 % of bars, scored on the rest."""
    s = market.structure
    r = _returns(market)
    lags = 3
    t = np.arange(lags, r.shape[0] - 1)
    split = int(0.8 * t.size)
    own_scores, sector_scores = [], []
    for i in range(len(s.symbols)):
        if s.delay[i] == 0:
            continue
        leaders = [s.symbols.index(x) for x in s.leaders[s.sector[i]]]
        own = np.stack([r[t - k, i] for k in range(lags)], axis=1)
        lead = np.stack([r[t - k, j] for k in range(lags) for j in leaders], axis=1)
        target = r[t + 1, i]
        for features, scores in ((own, own_scores), (np.hstack([own, lead]), sector_scores)):
            x = np.hstack([features, np.ones((t.size, 1))])
            coef, *_ = np.linalg.lstsq(x[:split], target[:split], rcond=None)
            moved = target[split:] != 0
            hit = np.sign(x[split:] @ coef) == np.sign(target[split:])
            scores.append(hit[moved].mean())
    assert np.mean(sector_scores) > np.mean(own_scores) + 0.08, (sector_scores, own_scores)
    assert np.mean(sector_scores) > 0.62


def test_daily_bars_and_bad_options():
    daily = synthesize(n_sectors=1, stocks_per_sector=2, days=10, bars_per_day=1).bars
    assert len(daily) == 20 and (daily["timestamp"].dt.hour == 0).all()
    for kwargs in ({"days": 1}, {"n_sectors": 0}, {"bars_per_day": 241}, {"phi": 1.0}):
        with pytest.raises(InputError):
            synthesize(**kwargs)


def test_write_and_read_back(tmp_path):
    market = write_synthetic(tmp_path, n_sectors=2, stocks_per_sector=2, days=2)
    bars = load_bars(tmp_path / "bars.parquet")
    assert bars.frequency == "intraday" and bars.symbols == tuple(sorted(market.structure.symbols))
    sectors = read_sectors(tmp_path / "sectors.csv", bars.symbols)
    assert sectors.names == ("S0", "S1") and not sectors.unassigned
    structure = json.loads((tmp_path / "structure.json").read_text())
    assert structure["delay"] == market.structure.delay.tolist()
    assert structure["sectors_csv"] == "planted"


def test_shuffled_sectors_permute_the_labels_and_keep_the_bars(tmp_path, market):
    shuffled = synthesize(n_sectors=3, stocks_per_sector=4, days=6, seed=3, shuffle_sectors=1)
    pd.testing.assert_frame_equal(shuffled.bars, market.bars)  # the same market …
    assert shuffled.structure.sector == market.structure.sector  # … and the same truth
    planted, listed = market.sectors, shuffled.sectors
    assert listed["symbol"].tolist() == planted["symbol"].tolist()
    assert (listed["sector"] != planted["sector"]).sum() >= 4  # labels moved …
    assert sorted(listed["sector"]) == sorted(planted["sector"])  # … sizes kept
    np.testing.assert_allclose(listed.groupby("sector")["weight"].sum(), 1.0, atol=1e-5)
    again = synthesize(n_sectors=3, stocks_per_sector=4, days=6, seed=3, shuffle_sectors=1)
    pd.testing.assert_frame_equal(again.sectors, listed)
    other = synthesize(n_sectors=3, stocks_per_sector=4, days=6, seed=3, shuffle_sectors=2)
    assert not other.sectors["sector"].equals(listed["sector"])
    with pytest.raises(InputError, match="shuffle_sectors"):
        synthesize(n_sectors=2, stocks_per_sector=2, days=2, shuffle_sectors=-1)

    write_synthetic(tmp_path, n_sectors=3, stocks_per_sector=4, days=6, seed=3, shuffle_sectors=1)
    structure = json.loads((tmp_path / "structure.json").read_text())
    assert structure["sectors_csv"] == "shuffled with seed 1"
    assert structure["sector"] == list(market.structure.sector)
    written = pd.read_csv(tmp_path / "sectors.csv")
    assert written["sector"].tolist() == listed["sector"].tolist()


def test_synth_command_writes_the_shuffled_control(tmp_path):
    args = ["synth", "--out", str(tmp_path), "--sectors", "2", "--stocks-per-sector", "3"]
    result = runner.invoke(app, [*args, "--days", "2", "--shuffle-sectors", "4"])
    assert result.exit_code == 0, result.output
    kept = (pd.read_csv(tmp_path / "sectors.csv")["sector"] == ["S0"] * 3 + ["S1"] * 3).sum()
    assert f"labels shuffled with seed 4; {kept} of 6 symbols keep their planted sector" in (
        result.output
    )
    planted = json.loads((tmp_path / "structure.json").read_text())["sectors_csv"]
    assert planted == "shuffled with seed 4"


def test_synth_command_refuses_to_overwrite(tmp_path):
    args = [
        "synth",
        "--out",
        str(tmp_path),
        "--sectors",
        "2",
        "--stocks-per-sector",
        "2",
        "--days",
        "2",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and (tmp_path / "sectors.csv").is_file()
    before = (tmp_path / "bars.parquet").read_bytes()
    result = runner.invoke(app, [*args, "--seed", "5"])
    assert isinstance(result.exception, InputError) and "already holds" in str(result.exception)
    assert (tmp_path / "bars.parquet").read_bytes() == before
    result = runner.invoke(app, [*args, "--seed", "5", "--overwrite"])
    assert result.exit_code == 0 and (tmp_path / "bars.parquet").read_bytes() != before


def _leader_returns_by_regime(market):
    """Returns of the leaders (d = 0) and the regime of the factor each return reads."""
    s = market.structure
    leaders = np.flatnonzero(s.delay == 0)
    returns = _returns(market)[:, leaders]  # returns[t] is the log-return of bar t + 1
    return returns, s.volatile[1:, leaders]


def _quiet_market(**options):
    """Without noise, market factor, shocks, flat bars or pull: a leader's return is β f_s(t)."""
    quiet = {"shocks_per_day": 0.0, "noise_vol": 1e-6, "market_vol": 1e-6, "flat_prob": 0.0}
    return synthesize(2, 4, 20, 5, halflife=None, tick=1e-4, volatile_bars=60.0, **quiet, **options)


def _lag1_correlation(r, pairs):
    return np.corrcoef(r[:-1][pairs], r[1:][pairs])[0, 1]


@pytest.mark.parametrize("volatile_phi", [0.0, -0.5])
def test_volatility_regimes_set_the_momentum_size_and_reversion_of_the_moves(volatile_phi):
    market = _quiet_market(volatile_phi=volatile_phi)  # no pull in calm spells
    s = market.structure
    assert s.volatile_phi == volatile_phi
    returns, volatile = _leader_returns_by_regime(market)
    leaders = np.flatnonzero(s.delay == 0)
    log_close = np.log(market.bars["close"].to_numpy().reshape(len(s.symbols), -1).T)
    level = (log_close - log_close[0])[:-1, leaders]  # before each return
    for j in range(returns.shape[1]):
        r, v = returns[:, j], volatile[:, j]
        assert _lag1_correlation(r, ~v[1:] & ~v[:-1]) == pytest.approx(0.5, abs=0.06)
        # in volatile spells the return is the news minus the pull: no lag-1 term but φ_v's
        assert _lag1_correlation(r, v[1:] & v[:-1]) == pytest.approx(volatile_phi, abs=0.08)
        assert r[v].std() / r[~v].std() == pytest.approx(3.0, rel=0.12)
        # the pull of a 30-bar half-life acts in volatile spells only (without momentum there,
        # the slope of the return on the level is the pull itself)
        if volatile_phi == 0.0:
            assert np.polyfit(level[v, j], r[v], 1)[0] == pytest.approx(
                -(1 - 0.5 ** (1 / 30)), abs=0.01
            )
        assert abs(np.polyfit(level[~v, j], r[~v], 1)[0]) < 0.004
    # geometric spells of 180 and 60 bars on average: a quarter of the bars volatile
    assert s.volatile.mean() == pytest.approx(0.25, abs=0.06)
    spells = np.diff(np.flatnonzero(np.diff(s.volatile[:, 0].astype(int)))).mean()
    assert spells == pytest.approx((180 + 60) / 2, rel=0.35)


def test_the_size_of_recent_moves_tells_when_prices_revert():
    """What a model of one stock's window can see: the size of its last 10 moves tells the
    regime, and after the quarter of windows with the largest moves the next move leans
    against the price's distance to its mean, far more than after the others."""
    from scipy.stats import mannwhitneyu

    def reversion_slopes(market):
        n = len(market.structure.symbols)
        log_close = np.log(market.bars["close"].to_numpy().reshape(n, -1).T)
        r = np.diff(log_close, axis=0)
        t = np.arange(10, r.shape[0] - 1)
        size = np.sqrt(np.mean(np.stack([r[t - k] for k in range(10)], axis=1) ** 2, axis=1))
        large = size > np.quantile(size, 0.75, axis=0)
        level = (log_close - log_close.mean(axis=0))[t + 1]
        slopes = [np.polyfit(level[m], r[t + 1][m], 1)[0] for m in (large, ~large)]
        return *slopes, size, t

    market = synthesize(3, 4, 10, 3, volatile_bars=60.0)
    after_large, after_small, size, t = reversion_slopes(market)
    assert after_large < after_small - 0.006, (after_large, after_small)
    volatile = market.structure.volatile[t + 2]  # the regime of the move r[t + 1]
    auc = mannwhitneyu(size[volatile], size[~volatile]).statistic
    assert auc / (volatile.sum() * (~volatile).sum()) > 0.9
    after_large, after_small, *_ = reversion_slopes(synthesize(3, 4, 10, 3))
    assert abs(after_large - after_small) < 0.004, (after_large, after_small)


def _digest(array) -> str:
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def _bars_digest(market) -> str:
    return _digest(market.bars[["open", "high", "low", "close", "volume", "amount"]].to_numpy())


def test_without_regimes_the_market_is_the_one_of_a_single_calm_regime():
    plain = synthesize(2, 2, 3, 0)
    assert (
        not plain.structure.volatile.any() and plain.structure.volatile_phi == plain.structure.phi
    )
    # the bars of the generator before the regimes existed, bit for bit (the default market of
    # every figure in docs/reproduction.md)
    assert _bars_digest(plain) == "9a83b8edda871aa03396c474feca2a44fe778dd344933bd01506ece6b4f82693"
    ignored = synthesize(
        2, 2, 3, 0, volatile_bars=None, volatile_phi=-0.9, volatile_ratio=5.0, volatile_halflife=2.0
    )
    pd.testing.assert_frame_equal(ignored.bars, plain.bars)
    # the regimes draw from a stream of their own: the bars without trade are the same
    regimes = synthesize(2, 2, 3, 0, volatile_bars=60.0)
    assert regimes.structure.volatile.any()
    assert (regimes.bars["volume"] == 0).equals(plain.bars["volume"] == 0)
    assert not regimes.bars["close"].equals(plain.bars["close"])


def test_the_regime_market_of_a_seed_is_the_same_in_every_version():
    """Pinned: a figure made on ``--regimes`` can be remade (and a change to how the spells
    or the switching AR(1) are drawn fails here first)."""
    market = synthesize(2, 2, 3, 0, volatile_bars=60.0)
    assert (
        _bars_digest(market) == "19bfa441f1c946d48de55d3cc8651e25c7bc2ae0dfab6f3006f425506e00ab55"
    )
    assert _digest(market.structure.volatile) == (
        "462a50f31e9b33e99231428f90e44beeac4c3654a6ef8941cbbdce5e342310a8"
    )


def test_the_default_market_is_the_documented_one():
    """4 sectors × 6 stocks × 20 days, seed 0: the market of docs/reproduction.md."""
    market = synthesize()
    pd.testing.assert_frame_equal(market.bars, synthesize(4, 6, 20, 0).bars)
    assert market.structure.volatile.dtype == bool and not market.structure.volatile.any()


def test_without_a_volatile_half_life_the_calm_pull_holds_throughout():
    options = {"volatile_bars": 60.0, "halflife": 240.0}
    calm_pull = synthesize(2, 2, 3, 0, **options, volatile_halflife=None)
    pd.testing.assert_frame_equal(
        calm_pull.bars, synthesize(2, 2, 3, 0, **options, volatile_halflife=240.0).bars
    )
    assert not calm_pull.bars.equals(synthesize(2, 2, 3, 0, **options).bars)


def test_each_sector_starts_in_a_regime_drawn_with_its_stationary_share():
    volatile = synthesize(400, 1, 2, 1, volatile_bars=60.0).structure.volatile
    # 60 / (180 + 60) = 0.25 of the sectors start volatile (sd 0.022 over 400 sectors)
    assert volatile[0].mean() == pytest.approx(0.25, abs=0.07)
    assert volatile.mean() == pytest.approx(0.25, abs=0.04)


@pytest.mark.parametrize(
    "options",
    [{"halflife": 0.5}, {"volatile_halflife": 0.5}, {"volatile_ratio": 1.0}, {"calm_bars": 1.0}],
)
def test_regime_options_at_their_bounds_are_taken(options):
    synthesize(1, 2, 2, **({"volatile_bars": 1.0} | options))


@pytest.mark.parametrize(
    "options",
    [
        {"phi": 1.0},
        {"volatile_phi": 1.0},
        {"volatile_phi": -1.0},
        {"volatile_halflife": 0.0},
        {"halflife": -1.0},
        {"volatile_ratio": 0.5},
        {"calm_bars": 0.5},
        {"volatile_bars": 0.0},
        {"volatile_bars": float("nan")},
    ],
)
def test_bad_regime_options_are_refused(options):
    name = next(iter(options))
    with pytest.raises(InputError, match=rf"^{name} must"):
        synthesize(1, 2, 2, **({"volatile_bars": 60.0} | options))


def test_structure_json_records_the_regimes(tmp_path):
    market = write_synthetic(tmp_path, n_sectors=2, stocks_per_sector=2, days=3, volatile_bars=60.0)
    structure = json.loads((tmp_path / "structure.json").read_text())
    s = market.structure
    assert structure == {
        "symbols": list(s.symbols),
        "sector": list(s.sector),
        "weight": s.weight.tolist(),
        "delay": s.delay.tolist(),
        "beta": s.beta.tolist(),
        "leaders": {k: list(v) for k, v in s.leaders.items()},
        "phi": 0.5,
        "volatile_phi": 0.0,
        "volatile_share": s.volatile.mean(axis=0).tolist(),
        "sectors_csv": "planted",
    }
    assert 0.0 < np.mean(structure["volatile_share"]) < 1.0


def test_synth_command_writes_the_market_with_or_without_regimes(tmp_path):
    args = ["synth", "--sectors", "2", "--stocks-per-sector", "2", "--days", "3"]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "r"), "--regimes"])
    assert result.exit_code == 0, result.output
    share = synthesize(2, 2, 3, 0, volatile_bars=60.0).structure.volatile.mean()
    assert f"volatility regimes: {share:.1%} of the bars volatile" in result.output
    written = pd.read_parquet(tmp_path / "r" / "bars.parquet")
    pd.testing.assert_frame_equal(written, synthesize(2, 2, 3, 0, volatile_bars=60.0).bars)
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "plain")])
    assert result.exit_code == 0 and "volatility regimes" not in result.output
    written = pd.read_parquet(tmp_path / "plain" / "bars.parquet")
    pd.testing.assert_frame_equal(written, synthesize(2, 2, 3, 0).bars)
    structure = json.loads((tmp_path / "plain" / "structure.json").read_text())
    assert structure["volatile_share"] == [0.0] * 4
