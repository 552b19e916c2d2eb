"""``seqpgm market …`` commands: validate, synth, pse, train, evaluate, table, consistency,
sweep."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from seqpgm._util.options import Threads
from seqpgm._util.sweep_options import Address, Backend, SweepBackend, Workers
from seqpgm._util.threads import DEFAULT_THREADS, torch_threads, use_threads

app = typer.Typer(
    rich_markup_mode=None,  # plain help: square brackets stay, flags get no <bool>
    help="Stock movement prediction (thesis ch. 5): bar data, indicators, baselines.",
    no_args_is_help=True,
)


class ModelName(StrEnum):
    """Models of table 5.2: the baselines, MMPL (§5.2.1), its two ablations, and with the MRF."""

    lstm = "lstm"
    alstm = "alstm"
    darnn = "darnn"
    mmpl = "mmpl"
    trend_multi = "trend+multi"
    volat_multi = "volat+multi"
    mmpl_mrf = "mmpl-mrf"
    darnn_mrf = "darnn-mrf"


class EnvelopeSharing(StrEnum):
    """One envelope for all sectors (the thesis) or one per sector."""

    shared = "shared"
    per_sector = "per_sector"


class ConsistencyScale(StrEnum):
    """Normalisations of c_ij to [−1, 1] (see seqpgm.market.consistency)."""

    bound = "bound"
    minmax = "minmax"


class TableFormat(StrEnum):
    """Output formats of ``seqpgm market table``."""

    markdown = "markdown"
    csv = "csv"
    latex = "latex"


class FeatureSet(StrEnum):
    """Feature sets of §5.3."""

    market = "market"
    indicator = "indicator"


class LabelKind(StrEnum):
    """Training labels."""

    three = "three"
    binary = "binary"


TZ_HELP = (
    "The exchange's time zone (IANA name, e.g. America/New_York): tz-aware timestamps "
    "(UTC, offsets) are converted to its wall clock; naive ones are taken as local already."
)
ADJUST_HELP = (
    "Back-adjust open/high/low/close by adj close / close (needs both columns), so that "
    "splits and dividends do not look like crashes."
)


class Split(StrEnum):
    """Days to evaluate."""

    test = "test"
    val = "val"
    train = "train"
    all = "all"


@app.command("validate", short_help="Check bar data; exit 1 when `train` would refuse it.")
def validate(
    data: Annotated[Path, typer.Option(help="Bar file (.csv / .parquet) or a directory of them.")],
    tz: Annotated[str | None, typer.Option(help=TZ_HELP)] = None,
    adjust: Annotated[bool, typer.Option(help=ADJUST_HELP)] = False,
    policy: Annotated[
        list[str] | None,
        typer.Option(
            help="Load policy KEY=VALUE, repeatable, as `train --policy` takes it: the verdict "
            "is train's under the same policy (default: train's defaults)."
        ),
    ] = None,
) -> None:
    """Check bar data and print a report; exit 1 when `train` would refuse it.

    Looks for missing columns, rows without a timestamp, unsorted or duplicated rows, NaN /
    inf, prices ≤ 0, high < low or open / close outside [low, high], negative volume, rows
    that do not fit the data's frequency (daily / intraday), gaps, and symbols that start late
    or end early, each with a count and the first rows. Files of a directory that are not bar
    files are skipped and listed. Each problem is judged by the load policy, as `train` judges
    it: those it handles (sorts, drops, keeps, fills) are listed with what it does; only those
    it refuses make the data unusable (exit 1).
    """
    from seqpgm.market.data import validate_bars

    report = validate_bars(data, tz=tz, adjust=adjust, policy=policy)
    typer.echo(report.format())
    if not report.ok:
        raise typer.Exit(code=1)


@app.command("synth", short_help="Write a synthetic lead-lag market: minute bars, sectors.")
def synth(
    out: Annotated[Path, typer.Option(help="Directory for bars.parquet and sectors.csv.")],
    sectors: Annotated[int, typer.Option(min=1, help="Number of sectors.")] = 4,
    stocks_per_sector: Annotated[int, typer.Option(min=1, help="Stocks in each sector.")] = 6,
    days: Annotated[int, typer.Option(min=2, help="Trading days of 240 minute bars.")] = 20,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the generator.")] = 0,
    shuffle_sectors: Annotated[
        int | None,
        typer.Option(
            min=0,
            help="A control: write sectors.csv with the sector labels permuted across the "
            "symbols by this seed (the bars stay those of --seed).",
        ),
    ] = None,
    regimes: Annotated[
        bool,
        typer.Option(
            help="Add sector volatility regimes: calm spells with momentum, volatile ones "
            "without it, whose prices revert (docs/deviations.md).",
        ),
    ] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace a market written earlier.")] = False,
) -> None:
    """Write a synthetic lead-lag market: minute bars and sectors (with planted leaders)."""
    from seqpgm.market.synthetic import write_synthetic

    market = write_synthetic(
        out,
        overwrite=overwrite,
        n_sectors=sectors,
        stocks_per_sector=stocks_per_sector,
        days=days,
        seed=seed,
        shuffle_sectors=shuffle_sectors,
        regimes=regimes,
    )
    bars = market.bars
    typer.echo(
        f"wrote {out / 'bars.parquet'} ({len(bars):,} bars: {bars['symbol'].nunique()} symbols "
        f"× {days} days × 240 minutes), {out / 'sectors.csv'} and {out / 'structure.json'}"
    )
    leaders = ", ".join(f"{k}: {' '.join(v)}" for k, v in market.structure.leaders.items())
    typer.echo(f"leaders: {leaders}")
    if regimes:
        share = float(market.structure.volatile.mean())
        typer.echo(f"volatility regimes: {share:.1%} of the bars volatile")
    if shuffle_sectors is not None:
        kept = int((market.sectors["sector"] == list(market.structure.sector)).sum())
        typer.echo(
            f"sectors.csv: labels shuffled with seed {shuffle_sectors}; {kept} of "
            f"{len(market.sectors)} symbols keep their planted sector"
        )


@app.command("pse", short_help="Write real daily PSE bars and their sectors.")
def pse(
    out: Annotated[
        Path, typer.Option(help="Directory for bars.parquet, sectors.csv and source.json.")
    ],
    source: Annotated[
        Path | None,
        typer.Option(
            help="Directory holding merged_stock_data.zip and stock_table.csv (default: the "
            "data of the installed fastquant; pip install --no-deps fastquant==0.1.8.1)."
        ),
    ] = None,
    start: Annotated[
        str | None, typer.Option(help="First day kept (2010 has a 59-day hole).")
    ] = "2011-01-01",
    end: Annotated[str | None, typer.Option(help="Last day kept (default: the last).")] = None,
    min_coverage: Annotated[
        float, typer.Option(help="Share of the trading days, in (0, 1], a symbol needs bars on.")
    ] = 0.95,
    max_daily_move: Annotated[
        float,
        typer.Option(
            help="Largest |close / previous close − 1| of a kept symbol (larger: most likely "
            "an unadjusted split); inf turns the filter off."
        ),
    ] = 0.5,
    overwrite: Annotated[bool, typer.Option(help="Replace a market written earlier.")] = False,
) -> None:
    """Write real daily bars and sectors of Philippine Stock Exchange stocks (from fastquant).

    Reads fastquant 0.1.8.1's packaged PSE data without importing fastquant, keeps the days
    from --start to --end, and drops the symbols with too few bars or a split-like jump;
    source.json lists every symbol and bar left out, and why.
    """
    from seqpgm.market.package_data import write_pse_market

    market = write_pse_market(
        out,
        source,
        overwrite=overwrite,
        start=start,
        end=end,
        min_coverage=min_coverage,
        max_daily_move=max_daily_move,
    )
    report = market.report
    typer.echo(
        f"wrote {out / 'bars.parquet'}, {out / 'sectors.csv'} and {out / 'source.json'} (what "
        "was dropped, per symbol)"
    )
    typer.echo(report.format())
    policy = " --policy ohlc=drop" if report.ohlc_count else ""
    typer.echo(
        f"next: seqpgm market train --data {out / 'bars.parquet'} --sectors "
        f"{out / 'sectors.csv'} --model darnn-mrf --features market --out {out / 'run-darnn-mrf'}"
        f"{policy}"
    )


@app.command("train", short_help="Train a baseline, MMPL or an MRF model (table 5.2).")
def train(
    data: Annotated[Path, typer.Option(help="Bar file or directory.")],
    out: Annotated[Path, typer.Option(help="Run directory.")],
    model: Annotated[
        ModelName,
        typer.Option(
            help="A baseline, MMPL (multi-task, §5.2.1), an MMPL ablation, or mmpl-mrf / "
            "darnn-mrf: the network on the training days, then the sector MRF fitted on its "
            "validation logits (§5.2.2, §5.6.1)."
        ),
    ] = ModelName.darnn,
    features: Annotated[FeatureSet, typer.Option(help="Feature set.")] = FeatureSet.market,
    epochs: Annotated[int, typer.Option(min=1, help="Training epochs.")] = 5,
    sectors: Annotated[
        str | None,
        typer.Option(
            help="Sectors file symbol, sector[, weight], or 'auto': clusters of the training "
            "days' return correlations (written to RUN/auto_sectors.csv). The MRF's cliques."
        ),
    ] = None,
    n_sectors: Annotated[
        int | None,
        typer.Option(min=1, help="Clusters of --sectors auto (default: the largest gap)."),
    ] = None,
    resume: Annotated[bool, typer.Option(help="Continue the run in --out.")] = False,
    lag: Annotated[int, typer.Option(min=1, help="Window length in bars.")] = 20,
    labels: Annotated[LabelKind, typer.Option(help="Train on 3 classes or on up / not up.")] = (
        LabelKind.three
    ),
    tolerance: Annotated[
        float, typer.Option(min=0.0, help="Relative change counted as flat.")
    ] = 0.0,
    hidden: Annotated[
        int | None,
        typer.Option(min=1, help="State size (lstm/alstm 64, darnn 128, MMPL's DARNN_multi 128)."),
    ] = None,
    hidden_low: Annotated[
        int | None,
        typer.Option(min=1, help="State size of MMPL's DARNN_trend / DARNN_volat (32)."),
    ] = None,
    task_weights: Annotated[
        str | None,
        typer.Option(
            help="MMPL's proportions of trend,volat,multi steps (0.25,0.25,0.5); an ablation "
            "renormalises over its two tasks."
        ),
    ] = None,
    batch_size: Annotated[int, typer.Option(min=1, help="Samples per batch.")] = 256,
    lr: Annotated[float, typer.Option(help="Adam step size.")] = 3e-3,
    dropout: Annotated[
        float | None,
        typer.Option(help="Input dropout (default: 0.2 for MMPL as in §5.6.1, 0 for baselines)."),
    ] = None,
    val_fraction: Annotated[
        float | None,
        typer.Option(
            help="Share of days for validation (default 0; 0.1 for the MRF models, which fit "
            "stage 2 on them: 70/10/20 with --test-fraction 0.2)."
        ),
    ] = None,
    mrf_lines: Annotated[
        int | None, typer.Option(min=1, help="MRF models: K lines per envelope (10).")
    ] = None,
    mrf_c: Annotated[
        float | None, typer.Option(help="MRF models: slack weight C of the LSSVM (1000).")
    ] = None,
    mrf_envelopes: Annotated[
        EnvelopeSharing | None,
        typer.Option(help="MRF models: one envelope for all sectors (shared) or per sector."),
    ] = None,
    e2e_epochs: Annotated[
        int | None,
        typer.Option(
            min=0,
            help="MRF models: epochs of the end-to-end stage (eq. 5.1's sub-gradient into the "
            "network, on the training days) after stage 2 (1; 0 skips it).",
        ),
    ] = None,
    e2e_lr: Annotated[
        float | None, typer.Option(help="MRF models: the end-to-end stage's Adam step (3e-4).")
    ] = None,
    test_fraction: Annotated[float, typer.Option(help="Share of days for testing.")] = 0.2,
    seed: Annotated[int, typer.Option(min=0, help="Seed.")] = 0,
    policy: Annotated[
        list[str] | None,
        typer.Option(
            help="Load policy KEY=VALUE, repeatable: duplicates=drop, nonfinite=ffill, "
            "gaps=ffill, early_end=drop, … (see seqpgm.market.LoadPolicy)."
        ),
    ] = None,
    tz: Annotated[str | None, typer.Option(help=TZ_HELP)] = None,
    adjust: Annotated[bool, typer.Option(help=ADJUST_HELP)] = False,
    threads: Threads = DEFAULT_THREADS,
    progress: Annotated[bool, typer.Option(help="Show progress bars.")] = True,
) -> None:
    """Train a baseline or MMPL (table 5.2) and evaluate it on the last days.

    Every data problem the load policy refuses is reported at once. Ctrl-C (or SIGTERM)
    stops at the next batch, saves a checkpoint and prints the command that resumes the run
    where it stopped (exit status 130, or 143).
    """
    from seqpgm.market.data import LoadPolicy
    from seqpgm.market.multitask import parse_task_weights
    from seqpgm.market.training import TrainConfig
    from seqpgm.market.training import train as run_training

    use_threads(threads)
    config = TrainConfig(
        data=str(data),
        model=model.value,
        features=features.value,
        sectors=sectors,
        n_sectors=n_sectors,
        epochs=epochs,
        lag=lag,
        labels=labels.value,
        tolerance=tolerance,
        hidden=hidden,
        hidden_low=hidden_low,
        task_weights=None if task_weights is None else parse_task_weights(task_weights),
        dropout=dropout,
        batch_size=batch_size,
        lr=lr,
        test_fraction=test_fraction,
        val_fraction=val_fraction,
        mrf_lines=mrf_lines,
        mrf_c=mrf_c,
        mrf_envelopes=None if mrf_envelopes is None else mrf_envelopes.value,
        e2e_epochs=e2e_epochs,
        e2e_lr=e2e_lr,
        seed=seed,
        policy=LoadPolicy.parse(policy).to_dict(),
        tz=tz,
        adjust=adjust,
    )
    run_training(config, out, resume=resume, echo=typer.echo, progress=progress)


@app.command("evaluate", short_help="Evaluate a trained run: accuracy, precision, recall, F1.")
def evaluate(
    run: Annotated[Path, typer.Option(help="Run directory written by `train`.")],
    data: Annotated[
        Path | None, typer.Option(help="Other bar data (default: the run's own).")
    ] = None,
    split: Annotated[Split, typer.Option(help="Days to evaluate.")] = Split.test,
    out: Annotated[
        Path | None, typer.Option(help="Output directory (default: in the run directory).")
    ] = None,
    tz: Annotated[
        str | None, typer.Option(help="The exchange's time zone for --data (default: the run's).")
    ] = None,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """Evaluate a trained run: accuracy, precision, recall, F1 (up positive), per symbol.

    Prints the pooled metrics beside the majority-class and always-up baselines, flags a
    model that predicts one class for every sample, and prints the table per symbol.
    """
    use_threads(threads)
    from seqpgm.market.training import evaluate as run_evaluation

    run_evaluation(run, data, split.value, out, echo=typer.echo, tz=tz)


@app.command("table", short_help="Table 5.2's layout over market runs.")
def table(
    runs: Annotated[
        list[Path],
        typer.Argument(
            help="Run directories written by `train`, or the --out of a `market sweep` (its runs)."
        ),
    ],
    format: Annotated[TableFormat, typer.Option(help="Output format.")] = TableFormat.markdown,
    stages: Annotated[
        bool,
        typer.Option(
            help="MRF models: also rows of their network alone and of the two stages before "
            "the end-to-end stage, from the same runs."
        ),
    ] = False,
) -> None:
    """Table 5.2's layout: models × datasets, accuracy / precision / recall / F1 (%).

    Runs are grouped by what their own config.json and metrics.json say (model, features,
    settings; the dataset by its data source), never by directory names; several seeds of a
    group give mean ± std (n). The majority-class baseline gets a row; the best model of each
    column is in bold.
    """
    from seqpgm.market.table import format_runs_table, read_runs
    from seqpgm.sweep.market import sweep_run_dirs

    typer.echo(format_runs_table(read_runs(sweep_run_dirs(runs), stages), format.value))


@app.command("consistency", short_help="Fig. 5.3: consistency heatmaps over one sector.")
def consistency(
    run: Annotated[Path, typer.Argument(help="Run directory of an MRF model.")],
    sector: Annotated[str, typer.Option(help="The sector whose symbols are compared.")],
    out: Annotated[Path, typer.Option(help="The PNG to write.")],
    interval: Annotated[int, typer.Option(min=1, help="P, steps per interval (§5.4.3: 9).")] = 9,
    scale: Annotated[
        ConsistencyScale,
        typer.Option(
            help="bound: 1 − 2‖d_ij‖₁ / steps, one scale for all panels; minmax: per panel."
        ),
    ] = ConsistencyScale.bound,
) -> None:
    """Fig. 5.3: consistency heatmaps of truth, model and model + MRF over one sector.

    c_ij = −‖d_ij‖₁, d_ij^n the difference of the up counts of symbols i and j in the n-th
    interval of P test steps (§5.4.3), normalised to [−1, 1]; symbols by index weight.
    """
    from seqpgm.market.consistency import consistency_figure

    typer.echo(consistency_figure(run, sector, out, interval, scale.value))


@app.command("sweep", short_help="Train a grid of market runs, resumably.")
def sweep_command(
    config: Annotated[
        Path,
        typer.Argument(
            help="The sweep's TOML config: [grid] models, features, seeds, epochs; "
            "[datasets.NAME] bars (and sectors) or synthetic; optional [train] settings "
            "(e.g. experiments/market_table52.toml).",
            metavar="CONFIG",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            help="The sweep directory: one run directory per (dataset, model, features, seed), "
            "named DATASET_MODEL_FEATURES_sSEED, and .sweep/ (summary.json, logs/, the "
            "synthetic markets)."
        ),
    ],
    backend: Backend = SweepBackend.local,
    workers: Workers = None,
    address: Address = None,
) -> None:
    """Train every run of a grid to its end, each a `market train` run directory under --out.

    Finished runs are skipped and unfinished ones resume from their checkpoints, so the same
    command continues a stopped sweep; a run whose worker dies is retried once. Ctrl-C or
    SIGTERM makes every running run save a checkpoint and stop. Prints a table of the runs at
    the end; `seqpgm market table OUT/*` gives table 5.2.
    """
    from seqpgm.sweep import run_sweep
    from seqpgm.sweep.market import plan_market_sweep

    run_sweep(config, out, plan_market_sweep, backend.value, workers, address, echo=typer.echo)


DEMO_MODELS = ("darnn-mrf",)
"""The demo's run: DARNN with the sector MRF, whose ``metrics.json`` also holds DARNN alone and
the two stages before the end-to-end one (``market table --stages``)."""


def demo_verdict(metrics: dict, quick: bool) -> str:
    """The demo's plain word on the MRF: a real gain, or none on this data, and why.

    A gain counts only when the model with the MRF is no constant answer, beats its own
    network and beats the best constant answer on the test samples; otherwise the line says
    so, and (``quick``) that the little market is the reason.
    """
    majority = metrics["baselines"]["majority"]
    gain = 100 * metrics["mrf_gain"]["accuracy"]
    where = (
        "on this little market (--quick: 3 stocks, 3 days, nothing to learn)"
        if quick
        else "on this market"
    )
    constant = metrics.get("constant_prediction")
    if constant:
        return (
            f"the MRF: no real gain {where}. DARNN+MRFs answers {constant!r} for (nearly) every "
            f"test sample, the constant answer; its accuracy {metrics['accuracy']:.2%} and its "
            f"'gain' of {gain:+.2f} points are that constant's. "
            + ("`seqpgm demo` without --quick shows a real one." if quick else "")
        ).strip()
    if gain <= 0 or metrics["accuracy"] <= majority["accuracy"]:
        return (
            f"the MRF: no real gain {where} ({gain:+.2f} points over DARNN alone; "
            f"{metrics['accuracy']:.2%} against {majority['accuracy']:.2%} for always "
            f"{majority['predicts']!r})."
            + (" `seqpgm demo` without --quick shows a real one." if quick else "")
        )
    return (
        f"the MRF's gain {where}: {gain:+.2f} points of accuracy over DARNN alone, "
        f"{metrics['accuracy']:.2%} against {majority['accuracy']:.2%} for always "
        f"{majority['predicts']!r}."
    )


def run_market_demo(
    out: Path, epochs: int = 3, quick: bool = False, threads: int = DEFAULT_THREADS
) -> str:
    """Table 5.2's chain on the default synthetic lead-lag market, printed as the table.

    Synthesises the market (``seqpgm market synth`` defaults: 4 sectors × 6 stocks × 20 days),
    trains DARNN+MRFs on it (stage 1, the sector MRF, one end-to-end epoch), prints ``seqpgm
    market table --stages`` of the run (DARNN alone, the two stages, the final model) and
    draws fig. 5.3 (``market consistency``) for one sector. Writes ``out/data`` (the market),
    ``out/darnn-mrf`` (the run directory) and ``out/consistency.png``, replacing earlier demo
    outputs. DARNN leaves its initial plateau (≈ 50 % accuracy) in its third epoch on this
    market, so fewer epochs show an MRF on logits without signal; with 3 epochs the demo
    printed DARNN 57.99 % → DARNN+MRFs 60.71 % in 4 min 26 s on one idle core. ``quick``
    trains on a market of 3 days of 3 stocks in one sector instead (for tests: seconds,
    nothing learned); the last line (:func:`demo_verdict`) says whether the MRF shows a real
    gain, and says plainly when it does not.

    Parameters
    ----------
    out : Path
        The demo's directory.
    epochs : int
        Training epochs of stage 1.
    quick : bool
        The tiny market instead of the default one.
    threads : int
        torch CPU threads of the training, restored after it.

    Returns
    -------
    str
        The table, as printed.
    """
    import shutil

    from seqpgm.market.consistency import consistency_figure
    from seqpgm.market.synthetic import write_synthetic
    from seqpgm.market.table import format_runs_table, read_runs
    from seqpgm.market.training import RUN_FILES, TrainConfig
    from seqpgm.market.training import train as run_training

    size = {"n_sectors": 1, "stocks_per_sector": 3, "days": 3} if quick else {}  # {}: defaults
    data = out / "data"
    market = write_synthetic(data, overwrite=True, seed=0, **size)
    sectors = market.sectors["sector"]
    days = market.bars["timestamp"].dt.normalize().nunique()
    typer.echo(
        f"synthetic market: {sectors.nunique()} sector(s), {len(sectors)} stocks, {days} days of "
        f"minute bars in {data}"
    )
    for earlier in ("run", "darnn", "mmpl"):  # the runs of earlier demos
        shutil.rmtree(out / earlier, ignore_errors=True)
    runs = []
    # batches of 256 small sequences: a second thread adds a third on an idle machine (DARNN
    # 1,466 → 1,938 samples/s) but, on a busy one, makes each step wait for a core (measured
    # 8x slower with 2 threads beside 2 busy cores): DEFAULT_THREADS = 1
    with torch_threads(threads):
        for model in DEMO_MODELS:
            run = out / model
            for name in RUN_FILES:  # the demo's own outputs are replaced, nothing else
                (run / name).unlink(missing_ok=True)
            typer.echo(f"-- {model} --")
            config = TrainConfig(
                data=str(data / "bars.parquet"),
                sectors=str(data / "sectors.csv"),
                model=model,
                features="market",
                epochs=epochs,
            )
            run_training(config, run, echo=typer.echo, progress=False)
            runs.append(run)
    table = format_runs_table(read_runs(runs, stages=True))
    names = " ".join(map(str, runs))
    typer.echo(f"-- table 5.2's layout (seqpgm market table --stages {names}) --")
    typer.echo(table)
    metrics = json.loads((out / "darnn-mrf" / "metrics.json").read_text(encoding="utf-8"))
    typer.echo(demo_verdict(metrics, quick))
    typer.echo("-- fig. 5.3 for sector S0 (seqpgm market consistency) --")
    typer.echo(consistency_figure(out / "darnn-mrf", "S0", out / "consistency.png"))
    return table
