"""Market sweeps: config expansion, validation before any run, the tiny grid on both backends."""

from __future__ import annotations

import glob
import json
import re
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from seqpgm.cli import app
from seqpgm.errors import ConfigError
from seqpgm.market.synthetic import synthesize, write_synthetic
from seqpgm.sweep import run_sweep
from seqpgm.sweep.market import _ensure_synthetic, plan_market_sweep, sweep_run_dirs

ROOT = Path(__file__).resolve().parents[1]

TINY = """
[grid]
models = ["lstm"]
features = ["market"]
seeds = [0, 1]
epochs = 1

[datasets.tiny]
synthetic = { sectors = 1, stocks_per_sector = 2, days = 3 }
"""
TINY_RUNS = ["tiny_lstm_market_s0", "tiny_lstm_market_s1"]
QUIET = {"echo": lambda line: None}


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def bar_files(tmp_path_factory) -> Path:
    """A small market on disk, as a user's own bars and sectors files."""
    directory = tmp_path_factory.mktemp("data")
    write_synthetic(directory, n_sectors=2, stocks_per_sector=2, days=3, seed=1)
    return directory


def test_a_config_expands_into_one_run_per_dataset_model_features_and_seed(tmp_path, bar_files):
    config = _write(
        tmp_path / "grid.toml",
        f"""
[grid]
models = ["darnn", "mmpl-mrf"]
features = ["market", "indicator"]
seeds = [3, 4]
epochs = 2
threads = 2

[datasets.synth]
synthetic = {{ days = 5 }}

[datasets.mine]
bars = "{bar_files / "bars.parquet"}"
sectors = "{bar_files / "sectors.csv"}"
tz = "Asia/Shanghai"

[train]
batch_size = 64
[train."mmpl-mrf"]
mrf_lines = 4
hidden_low = 8
""",
    )
    out = tmp_path / "out"
    plan = plan_market_sweep(config, out)
    names = [run.name for run in plan.runs]
    assert len(names) == 2 * 2 * 2 * 2 == len(set(names))
    # seed by seed: a grid stopped early has every (dataset, features, model) once
    assert names[:4] == [
        "synth_darnn_market_s3",
        "synth_mmpl-mrf_market_s3",
        "synth_darnn_indicator_s3",
        "synth_mmpl-mrf_indicator_s3",
    ]
    assert all(name.endswith("_s3") for name in names[:8])
    runs = {run.name: run for run in plan.runs}
    mine = runs["mine_mmpl-mrf_indicator_s4"]
    settings = mine.arguments["config"]
    assert settings["data"] == str((bar_files / "bars.parquet").resolve())
    assert settings["sectors"] == str((bar_files / "sectors.csv").resolve())
    assert (settings["model"], settings["features"], settings["seed"]) == (
        "mmpl-mrf",
        "indicator",
        4,
    )
    assert (settings["epochs"], settings["batch_size"], settings["tz"]) == (2, 64, "Asia/Shanghai")
    assert (settings["mrf_lines"], settings["hidden_low"], settings["val_fraction"]) == (4, 8, 0.1)
    assert mine.arguments["synthetic"] is None and mine.cpus == 2
    darnn = runs["synth_darnn_market_s3"].arguments
    assert darnn["config"]["mrf_lines"] is None and darnn["config"]["batch_size"] == 64
    market = out.resolve() / ".sweep" / "markets" / "synth"
    assert darnn["config"]["data"] == str(market / "bars.parquet")
    assert darnn["synthetic"] == {"sectors": 4, "stocks_per_sector": 6, "days": 5, "seed": 0}
    assert plan.result_columns == ("epochs", "accuracy_%", "f1_%")
    assert not any(run.finished for run in plan.runs)
    assert not out.exists()  # planning writes nothing


def test_the_table_52_experiment_reads(tmp_path):
    plan = plan_market_sweep(ROOT / "experiments" / "market_table52.toml", tmp_path / "t52")
    models = ("lstm", "alstm", "darnn", "trend+multi", "volat+multi", "mmpl", "mmpl-mrf")
    assert len(plan.runs) == len(models) * 2 * 3
    settings = [run.arguments["config"] for run in plan.runs]
    assert {s["model"] for s in settings} == set(models)
    assert {s["features"] for s in settings} == {"market", "indicator"}
    assert {s["seed"] for s in settings} == {0, 1, 2}
    assert {json.dumps(run.arguments["synthetic"]) for run in plan.runs} == {
        json.dumps({"sectors": 4, "stocks_per_sector": 6, "days": 20, "seed": 0})
    }


def test_the_mrf_evidence_experiments_read_and_the_control_shuffles_the_same_market(tmp_path):
    main = plan_market_sweep(ROOT / "experiments" / "market_mrf_evidence.toml", tmp_path / "m")
    control = plan_market_sweep(ROOT / "experiments" / "market_mrf_shuffled.toml", tmp_path / "c")
    assert {r.arguments["config"]["model"] for r in main.runs} == {"darnn-mrf", "mmpl-mrf"}
    assert {r.arguments["config"]["model"] for r in control.runs} == {"darnn-mrf", "mmpl-mrf"}
    assert len(main.runs) == 6 and len(control.runs) == 6
    converged = plan_market_sweep(
        ROOT / "experiments" / "market_mrf_evidence_8epochs.toml", tmp_path / "m8"
    )
    assert [r.arguments["config"]["epochs"] for r in converged.runs] == [8] * 10
    assert {r.arguments["config"]["seed"] for r in converged.runs} == {0, 1, 2, 3, 4}
    assert {r.name for r in main.runs} < {r.name for r in converged.runs}
    converged_control = plan_market_sweep(
        ROOT / "experiments" / "market_mrf_shuffled_8epochs.toml", tmp_path / "c8"
    )
    assert [r.arguments["config"]["epochs"] for r in converged_control.runs] == [8] * 6
    assert [r.name for r in converged_control.runs] == [r.name for r in control.runs]
    assert [r.arguments["synthetic"] for r in converged_control.runs] == [
        r.arguments["synthetic"] for r in control.runs
    ]
    planted = main.runs[0].arguments["synthetic"]
    shuffled = control.runs[0].arguments["synthetic"]
    assert shuffled == {**planted, "shuffle_sectors": 0}
    # the first run of each writes its market: the same bars, other sector labels
    for options, name in ((planted, "planted"), (shuffled, "shuffled")):
        small = {**options, "days": 2}
        _ensure_synthetic(tmp_path / name, small, lambda _: None)
    bars = [pd.read_parquet(tmp_path / n / "bars.parquet") for n in ("planted", "shuffled")]
    pd.testing.assert_frame_equal(*bars)
    sectors = [pd.read_csv(tmp_path / n / "sectors.csv") for n in ("planted", "shuffled")]
    assert not sectors[0]["sector"].equals(sectors[1]["sector"])


def test_regimes_true_writes_the_regime_market_and_false_is_the_default_market(tmp_path):
    """``regimes = false`` is the market without the option (the same spec, so an existing
    sweep resumes); ``regimes = true`` is another market, refused over the default one."""
    out = tmp_path / "out"
    grid = GRID + "[datasets.s]\nsynthetic = { sectors = 1, stocks_per_sector = 2, days = 3"
    plain = plan_market_sweep(_write(tmp_path / "a.toml", grid + " }\n"), out)
    false = plan_market_sweep(_write(tmp_path / "b.toml", grid + ", regimes = false }\n"), out)
    assert plain.runs[0].arguments["synthetic"] == false.runs[0].arguments["synthetic"]
    assert "regimes" not in plain.runs[0].arguments["synthetic"]
    market = out / ".sweep" / "markets" / "s"
    _ensure_synthetic(market, plain.runs[0].arguments["synthetic"], lambda _: None)
    default = pd.read_parquet(market / "bars.parquet")
    pd.testing.assert_frame_equal(default, synthesize(1, 2, 3, 0).bars)
    with pytest.raises(ConfigError, match=r"was written with .*the config gives .*'regimes': True"):
        plan_market_sweep(_write(tmp_path / "c.toml", grid + ", regimes = true }\n"), out)
    regimes = plan_market_sweep(
        _write(tmp_path / "c.toml", grid + ", regimes = true }\n"), tmp_path / "r"
    )
    options = regimes.runs[0].arguments["synthetic"]
    assert options["regimes"] is True
    _ensure_synthetic(tmp_path / "r" / "m", options, lambda _: None)
    written = pd.read_parquet(tmp_path / "r" / "m" / "bars.parquet")
    pd.testing.assert_frame_equal(written, synthesize(1, 2, 3, 0, volatile_bars=60.0).bars)
    assert not written["close"].equals(default["close"])


GRID = '[grid]\nmodels = ["lstm"]\nfeatures = ["market"]\nseeds = [0]\nepochs = 1\n'
SYNTH = "[datasets.s]\nsynthetic = { days = 3 }\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GRID.replace("epochs = 1\n", "") + SYNTH, "needs epochs"),
        (GRID + "epoch = 3\n" + SYNTH, r"unknown key 'epoch' \(did you mean 'epochs'\?\)"),
        (GRID + SYNTH + "[trian]\n", r"unknown table 'trian' \(did you mean 'train'\?\)"),
        (GRID.replace('"lstm"', '"darn"') + SYNTH, r"unknown model 'darn' \(did you mean 'darnn'"),
        (GRID.replace('"market"', '"indicators"') + SYNTH, r"did you mean 'indicator'"),
        (GRID.replace("[0]", "[0, 0]") + SYNTH, "more than once"),
        (GRID.replace('["lstm"]', '["lstm", "lstm"]') + SYNTH, "'lstm' more than once"),
        (GRID.replace("= 1", "= 0") + SYNTH, r"grid.epochs must be an integer ≥ 1"),
        (GRID, r"has no \[datasets\] table"),
        (GRID + "[datasets.s]\nsectors = 'x.csv'\n", r"needs bars = FILE .* or synthetic"),
        (GRID + "[datasets.s]\nbars = 'nope.parquet'\n", r"bars .*nope\.parquet does not exist"),
        (GRID + "[datasets.s]\nsynthetic = { dayz = 3 }\n", r"did you mean 'days'"),
        (GRID + "[datasets.s]\nsynthetic = { days = 1 }\n", r"synthetic.days must be .* ≥ 2"),
        (
            GRID + "[datasets.s]\nsynthetic = { shuffle_sectors = -1 }\n",
            r"synthetic.shuffle_sectors must be an integer ≥ 0",
        ),
        (
            GRID + "[datasets.s]\nsynthetic = { regimes = 1 }\n",
            r"synthetic.regimes must be true or false, got 1",
        ),
        (GRID + SYNTH + "[train]\nbatch_sise = 8\n", r"did you mean 'batch_size'"),
        (GRID + SYNTH + "[train]\nseed = 8\n", r"\[train\] cannot set seed"),
        (GRID + SYNTH + "[train]\nlr = -1.0\n", r"run s_lstm_market_s0: .*lr"),
        (GRID + SYNTH + "[train]\nhidden_low = 8\n", "hidden_low applies to mmpl"),
        (GRID + SYNTH + "[train.mmpl]\nhidden_low = 8\n", "unknown model of the grid 'mmpl'"),
        ("[grid\n", "not valid TOML"),
    ],
)
def test_bad_configs_are_refused_before_any_run(tmp_path, text, message):
    config = _write(tmp_path / "bad.toml", text)
    with pytest.raises(ConfigError, match=message):
        run_sweep(config, tmp_path / "out", plan_market_sweep, **QUIET)
    assert not (tmp_path / "out").exists()


def test_bad_files_and_missing_sectors_are_refused_before_any_run(tmp_path, bar_files):
    bars = bar_files / "bars.parquet"
    grid = GRID.replace('"lstm"', '"lstm", "darnn-mrf"')
    config = _write(tmp_path / "grid.toml", f"{grid}[datasets.d]\nbars = '{bars}'\n")
    with pytest.raises(ConfigError, match=r"run d_darnn-mrf_market_s0: .*needs sectors"):
        run_sweep(config, tmp_path / "out", plan_market_sweep, **QUIET)
    config = _write(
        tmp_path / "grid.toml", f"{grid}[datasets.d]\nbars = '{bars}'\nsectors = 'sectors.csv'\n"
    )  # relative to the config's directory
    for text, message in [
        ("symbol,weight\nA,1\n", r"sectors\.csv lacks column\(s\) sector"),
        ("symbol,sector\nA,x\n", r"sectors\.csv lists none of the data's symbols"),
    ]:
        _write(tmp_path / "sectors.csv", text)
        with pytest.raises(ConfigError, match=rf"\[datasets.d\]: sectors file .*{message}"):
            run_sweep(config, tmp_path / "out", plan_market_sweep, **QUIET)
    config = _write(
        tmp_path / "grid.toml", f"{GRID}[datasets.d]\nbars = '{bars}'\ntz = 'Mars/Base'\n"
    )
    with pytest.raises(ConfigError, match=r"\[datasets.d\]: .*Mars/Base"):
        run_sweep(config, tmp_path / "out", plan_market_sweep, **QUIET)
    assert not (tmp_path / "out").exists()


def test_an_out_that_holds_another_run_is_refused(tmp_path):
    config = _write(tmp_path / "grid.toml", GRID + SYNTH)
    out = tmp_path / "out"
    plan = plan_market_sweep(config, out)
    saved = dict(plan.runs[0].arguments["config"])
    run = out / plan.runs[0].name
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"config": {**saved, "lag": 10}}))
    with pytest.raises(ConfigError, match=r"is a run of other settings: lag = 10 \(the config: 20"):
        run_sweep(config, out, plan_market_sweep, **QUIET)
    (run / "config.json").write_text(json.dumps({"config": {**saved, "epochs": 3}}))
    with pytest.raises(ConfigError, match="epochs may only grow"):
        run_sweep(config, out, plan_market_sweep, **QUIET)


# -- the tiny grid, end to end -------------------------------------------------------------------


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """The tiny grid trained once on the local backend: its config, --out and records."""
    root = tmp_path_factory.mktemp("local")
    config = _write(root / "tiny.toml", TINY)
    out = root / "runs"
    lines: list[str] = []
    records = run_sweep(config, out, plan_market_sweep, workers=2, echo=lines.append)
    return config, out, records, lines


def test_the_tiny_grid_trains_on_the_local_backend(local_sweep):
    _, out, records, lines = local_sweep
    assert [(r.name, r.status, r.attempts) for r in records] == [
        (name, "finished", 1) for name in TINY_RUNS
    ]
    for record in records:
        assert record.results["epochs"] == 1 and 0 < record.results["accuracy_%"] < 100
        assert (out / record.name / "metrics.json").is_file()
    market = out / ".sweep" / "markets" / "tiny"
    assert (market / "bars.parquet").is_file() and (market / "sectors.csv").is_file()
    summary = json.loads((out / ".sweep" / "summary.json").read_text())
    assert summary["counts"]["finished"] == 2
    assert re.search(r"^tiny_lstm_market_s1 +finished +1 +1 +\d+\.\d\d ", "\n".join(lines), re.M)


def test_market_table_reads_the_sweep_as_the_shell_expands_it_and_as_one_directory(local_sweep):
    _, out, _, _ = local_sweep
    run_dirs = sorted(glob.glob(str(out / "*")))  # as the shell expands runs/t52/*: no .sweep
    assert [Path(p).name for p in run_dirs] == TINY_RUNS
    assert sweep_run_dirs([out]) == [out / name for name in TINY_RUNS]
    by_runs = CliRunner().invoke(app, ["market", "table", *run_dirs])
    by_sweep = CliRunner().invoke(app, ["market", "table", str(out)])
    assert by_runs.exit_code == 0 and by_sweep.exit_code == 0, by_runs.output + by_sweep.output
    assert by_runs.output == by_sweep.output
    assert re.search(r"^\| Market \| LSTM \| \**\d+\.\d\d ± \d+\.\d\d \(2\)", by_runs.output, re.M)


def test_a_second_call_skips_finished_runs_and_finishes_an_unfinished_one(local_sweep):
    config, out, _, _ = local_sweep
    kept = out / TINY_RUNS[0] / "metrics.json"
    before = kept.stat().st_mtime_ns
    (out / TINY_RUNS[1] / "metrics.json").unlink()  # as if killed before writing its results
    result = CliRunner().invoke(app, ["market", "sweep", str(config), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "1 finished already, 1 to train" in result.output
    records = {r["name"]: r for r in json.loads((out / ".sweep/summary.json").read_text())["runs"]}
    assert records[TINY_RUNS[0]]["status"] == "done" and records[TINY_RUNS[0]]["attempts"] == 0
    assert records[TINY_RUNS[1]]["status"] == "finished"
    assert records[TINY_RUNS[1]]["epochs"] == 1  # resumed after its epoch, not trained again
    assert kept.stat().st_mtime_ns == before
    log = (out / ".sweep" / "logs" / f"{TINY_RUNS[1]}.log").read_text()
    assert f"resuming {out / TINY_RUNS[1]} after epoch 1" in log


@pytest.fixture(scope="module")
def ray_sweep(tmp_path_factory):
    """The tiny grid trained on a local Ray instance, then asked for again."""
    ray = pytest.importorskip("ray", reason='Ray is not installed (pip install "seqpgm[ray]")')
    root = tmp_path_factory.mktemp("ray")
    config = _write(root / "tiny.toml", TINY)
    out = root / "runs"
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        first = run_sweep(config, out, plan_market_sweep, backend="ray", **QUIET)
        again = run_sweep(config, out, plan_market_sweep, backend="ray", **QUIET)
    finally:
        ray.shutdown()
    return out, first, again


def test_the_tiny_grid_on_ray_lands_in_the_same_run_directories(ray_sweep):
    out, first, again = ray_sweep
    assert [(r.name, r.status, r.attempts) for r in first] == [
        (name, "finished", 1) for name in TINY_RUNS
    ]
    for name in TINY_RUNS:
        assert (out / name / "metrics.json").is_file()
        assert "finished" in (out / ".sweep" / "logs" / f"{name}.log").read_text()
    assert {r.status for r in again} == {"done"}
