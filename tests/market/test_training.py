import json
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

import seqpgm.market.scoring as scoring
from seqpgm.errors import ConfigError, DataError, InputError
from seqpgm.market._cli import demo_verdict, run_market_demo
from seqpgm.market.synthetic import write_synthetic
from seqpgm.market.training import TrainConfig, evaluate, load_run, train
from tests.market import QUIET


def _config(market, **overrides):
    values = {
        "data": str(market / "bars.parquet"),
        "model": "lstm",
        "epochs": 2,
        "lag": 10,
        "hidden": 8,
        "batch_size": 512,
    }
    values.update(overrides)
    return TrainConfig(**values)


def _snapshot(run):
    return {p.name: p.read_bytes() for p in sorted(run.iterdir()) if p.is_file()}


def test_a_run_directory_holds_everything(market, tmp_path):
    run = tmp_path / "run"
    config = _config(market, sectors=str(market / "sectors.csv"))
    metrics = train(config, run, **QUIET)
    names = {p.name for p in run.iterdir()}
    assert names == {
        "config.json",
        "checkpoint.pt",
        "curves.csv",
        "curves.png",
        "predictions.parquet",
        "metrics.json",
    }
    saved = json.loads((run / "metrics.json").read_text())
    assert saved == json.loads(json.dumps(metrics))
    for key in ("accuracy", "precision", "recall", "f1", "accuracy_3class"):
        assert 0.0 <= saved[key] <= 1.0
    assert set(saved["per_symbol"]) == {f"S{j}_{k:02d}" for j in range(2) for k in range(3)}
    assert set(saved["per_sector"]) == {"S0", "S1"}
    assert sum(m["n"] for m in saved["per_symbol"].values()) == saved["n"]
    predictions = pd.read_parquet(run / "predictions.parquet")
    assert len(predictions) == saved["n"] == 6 * 1 * (240 - 10)
    assert predictions["pred"].mean() == pytest.approx(saved["predicted_up_rate"])
    assert ((predictions["label"] == predictions["pred"]).mean()) == pytest.approx(
        saved["accuracy"]
    )
    assert (predictions["timestamp"] > predictions["window_end"]).all()
    checkpoint = torch.load(run / "checkpoint.pt", weights_only=True)
    assert checkpoint["epoch"] == 2 and len(checkpoint["history"]) == 2
    described = json.loads((run / "config.json").read_text())
    assert described["config"] == config.to_dict()
    assert described["data"]["days"]["train"][2] == 4 and described["data"]["days"]["test"][2] == 1
    assert len(pd.read_csv(run / "curves.csv")) == 2


def test_the_data_source_is_recorded_as_an_absolute_path(market, tmp_path, monkeypatch):
    """Tables tell datasets apart by it: "bars.parquet" from two folders is two datasets."""
    monkeypatch.chdir(market)
    train(_config(market, data="bars.parquet", epochs=1), tmp_path / "run", **QUIET)
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["config"]["data"] == "bars.parquet"  # as given, for the resume command
    assert saved["data"]["source"] == str((market / "bars.parquet").resolve())


def test_runs_are_deterministic_and_resume_bit_identical(market, tmp_path):
    straight = tmp_path / "straight"
    train(_config(market), straight, **QUIET)
    stopped = tmp_path / "stopped"
    train(_config(market, epochs=1), stopped, **QUIET)
    train(_config(market, epochs=2), stopped, resume=True, **QUIET)
    a = torch.load(straight / "checkpoint.pt", weights_only=True)
    b = torch.load(stopped / "checkpoint.pt", weights_only=True)
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    pd.testing.assert_frame_equal(
        pd.read_parquet(straight / "predictions.parquet"),
        pd.read_parquet(stopped / "predictions.parquet"),
    )


def test_training_leaves_the_global_rng_alone(market, tmp_path):
    torch.manual_seed(123)
    state = torch.random.get_rng_state()
    train(_config(market, epochs=1), tmp_path / "run", **QUIET)
    assert torch.equal(torch.random.get_rng_state(), state)


def test_another_run_is_never_overwritten(market, tmp_path):
    run = tmp_path / "run"
    train(_config(market, epochs=1), run, **QUIET)
    before = _snapshot(run)
    with pytest.raises(InputError, match=r"already holds a run.*--resume"):
        train(_config(market, epochs=1, seed=5), run, **QUIET)
    with pytest.raises(ConfigError, match="seed: saved 0, given 5"):
        train(_config(market, epochs=1, seed=5), run, resume=True, **QUIET)
    assert _snapshot(run) == before


def test_unreadable_checkpoint_is_an_error_and_loses_nothing(market, tmp_path):
    run = tmp_path / "run"
    train(_config(market, epochs=1), run, **QUIET)
    checkpoint = run / "checkpoint.pt"
    checkpoint.write_bytes(checkpoint.read_bytes()[:100])
    before = _snapshot(run)
    with pytest.raises(DataError, match="cannot be read"):
        train(_config(market, epochs=2), run, resume=True, **QUIET)
    with pytest.raises(DataError, match="cannot be read"):
        evaluate(run, **{"echo": QUIET["echo"]})
    assert _snapshot(run) == before


def test_resume_refuses_changed_data(market, tmp_path):
    run = tmp_path / "run"
    data = tmp_path / "bars.parquet"
    data.write_bytes((market / "bars.parquet").read_bytes())
    train(_config(market, data=str(data), epochs=1), run, **QUIET)
    other = tmp_path / "other"
    write_synthetic(other, n_sectors=2, stocks_per_sector=3, days=5, seed=9)
    data.write_bytes((other / "bars.parquet").read_bytes())
    with pytest.raises(DataError, match="differ from those"):
        train(_config(market, data=str(data), epochs=2), run, resume=True, **QUIET)


def test_evaluate_reproduces_training_metrics(market, tmp_path):
    run = tmp_path / "run"
    trained = train(_config(market, labels="binary"), run, **QUIET)
    again = evaluate(run, echo=QUIET["echo"])
    for key in ("accuracy", "precision", "recall", "f1", "n", "per_symbol"):
        assert again[key] == trained[key]
    assert "accuracy_3class" not in again
    loaded = load_run(run)
    assert loaded.epoch == 2 and not loaded.model.training


def test_evaluate_on_other_data(market, tmp_path):
    run = tmp_path / "run"
    train(_config(market, epochs=1), run, **QUIET)
    frame = pd.read_parquet(market / "bars.parquet")
    subset = tmp_path / "subset.csv"
    frame[frame["symbol"].isin(["S0_00", "S1_02"])].to_csv(subset, index=False)
    metrics = evaluate(run, data=subset, split="all", echo=QUIET["echo"])
    assert set(metrics["per_symbol"]) == {"S0_00", "S1_02"}
    assert (run / "eval-subset-all" / "metrics.json").is_file()
    assert json.loads((run / "metrics.json").read_text())["n"] != metrics["n"]  # untouched
    unknown = tmp_path / "unknown.csv"
    frame.assign(symbol="NEW").drop_duplicates(["symbol", "timestamp"]).to_csv(unknown, index=False)
    with pytest.raises(DataError, match="NEW"):
        evaluate(run, data=unknown, echo=QUIET["echo"])
    with pytest.raises(DataError, match=r"no config\.json"):
        evaluate(tmp_path, echo=QUIET["echo"])


def test_validation_part_picks_the_best_epoch(market, tmp_path):
    metrics = train(_config(market, epochs=3, val_fraction=0.2), tmp_path / "run", **QUIET)
    checkpoint = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    history = checkpoint["history"]
    best = int(np.argmax([row["val_accuracy"] for row in history])) + 1
    assert metrics["epoch_evaluated"] == checkpoint["best_epoch"] == best


@pytest.mark.parametrize("model", ["alstm", "darnn"])
def test_attention_models_train_on_indicators(market, tmp_path, model):
    metrics = train(
        _config(market, model=model, features="indicator", epochs=1), tmp_path / model, **QUIET
    )
    assert metrics["n"] == 6 * (240 - 33 - 10) and metrics["model"] == model


def test_darnn_without_driving_series_is_refused_before_writing(tmp_path, market):
    frame = pd.read_parquet(market / "bars.parquet")[["symbol", "timestamp", "close"]]
    data = tmp_path / "close.csv"
    frame.to_csv(data, index=False)
    with pytest.raises(ConfigError, match="driving series"):
        train(_config(market, data=str(data), model="darnn"), tmp_path / "run", **QUIET)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"model": "gru"}, "model must be one of"),
        ({"features": "news"}, "features must be one of"),
        ({"epochs": 0}, "epochs must be a positive integer"),
        ({"lr": -1.0}, "lr must be a number > 0"),
        ({"dropout": 1.0}, "dropout must be a number"),
        ({"labels": "five"}, "labels must be one of"),
        ({"policy": {"gaps": "guess"}}, "not valid"),
        ({"val_fraction": 0.9}, "too few"),
    ],
)
def test_bad_settings_are_config_or_data_errors(market, tmp_path, overrides, message):
    with pytest.raises((ConfigError, DataError), match=message):
        train(_config(market, **overrides), tmp_path / "run", **QUIET)
    assert not (tmp_path / "run").exists()


def test_missing_data_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        train(TrainConfig(data=str(tmp_path / "nope.csv")), tmp_path / "run", **QUIET)


def test_demo_runs(tmp_path, capsys):
    run_market_demo(tmp_path, epochs=1, quick=True)
    table = run_market_demo(tmp_path, epochs=1, quick=True)  # replaces its own outputs
    printed = capsys.readouterr().out
    assert "test: accuracy" in printed and table in printed
    rows = [
        [cell.strip() for cell in line.strip("|").split("|")[:2]]
        for line in table.splitlines()[2:]
        if line.startswith("|")
    ]
    assert [row[1] for row in rows[1:4]] == [
        "DARNN+MRFs: network alone",
        "DARNN+MRFs: two stages, no end-to-end",
        "DARNN+MRFs",
    ]
    assert rows[0][1].startswith("majority class (")
    metrics = json.loads((tmp_path / "darnn-mrf" / "metrics.json").read_text())
    assert demo_verdict(metrics, quick=True) in printed.splitlines()
    assert (tmp_path / "darnn-mrf" / "metrics.json").is_file()
    assert (tmp_path / "consistency.png").is_file()


def _demo_metrics(accuracy, alone, predicted_up, majority=0.5621):
    return {
        "accuracy": accuracy,
        "predicted_up_rate": predicted_up,
        "constant_prediction": "not up" if predicted_up < 0.01 else None,
        "mrf_gain": {"accuracy": accuracy - alone},
        "baselines": {"majority": {"predicts": "not up", "accuracy": majority}},
    }


def test_the_demo_says_plainly_when_the_mrf_shows_no_real_gain():
    """`demo --quick` printed "the MRF's gain: accuracy +12.42 points" for a constant answer."""
    constant = demo_verdict(_demo_metrics(0.5621, 0.4379, 0.0), quick=True)
    assert constant.startswith("the MRF: no real gain on this little market")
    assert "answers 'not up'" in constant and "+12.42 points are that constant's" in constant
    assert "without --quick" in constant
    below = demo_verdict(_demo_metrics(0.55, 0.53, 0.4), quick=False)  # gains, under majority
    assert below.startswith("the MRF: no real gain on this market (+2.00 points")
    real = demo_verdict(_demo_metrics(0.6071, 0.5799, 0.45), quick=False)
    assert real.startswith("the MRF's gain on this market: +2.72 points of accuracy")


def test_checkpoint_of_another_model_or_fewer_epochs(market, tmp_path):
    run = tmp_path / "run"
    train(_config(market, epochs=2), run, **QUIET)
    with pytest.raises(ConfigError, match="done 2 epochs already"):
        train(_config(market, epochs=1), run, resume=True, **QUIET)
    other = tmp_path / "other"
    train(_config(market, epochs=1, hidden=4), other, **QUIET)
    (run / "checkpoint.pt").write_bytes((other / "checkpoint.pt").read_bytes())
    with pytest.raises(DataError, match="does not fit this run"):
        evaluate(run, echo=QUIET["echo"])
    torch.save({"format": "something else"}, run / "checkpoint.pt")
    with pytest.raises(DataError, match="not a seqpgm market checkpoint"):
        load_run(run)


@pytest.fixture(scope="module")
def one_epoch(market, tmp_path_factory):
    """A one-epoch run on binary labels, trained once for the tests that only read it."""
    run = tmp_path_factory.mktemp("one-epoch") / "run"
    train(_config(market, labels="binary", epochs=1), run, **QUIET)
    return run


@pytest.fixture
def own_copy(one_epoch, tmp_path):
    """A copy of the one-epoch run that a test may change."""
    shutil.copytree(one_epoch, tmp_path / "run")
    return tmp_path / "run"


def test_metrics_give_the_baselines_beside_the_model(one_epoch):
    metrics = json.loads((one_epoch / "metrics.json").read_text())
    predictions = pd.read_parquet(one_epoch / "predictions.parquet")
    up = predictions["label"].to_numpy()
    saved = json.loads((one_epoch / "config.json").read_text())
    counts = saved["data"]["train_labels"]
    assert (
        set(counts) == {"not up", "up"}
        and sum(counts.values()) == saved["data"]["samples"]["train"]
    )
    baselines = metrics["baselines"]
    # the majority baseline is the test samples' own majority: no constant can beat it
    majority = "up" if up.mean() >= 0.5 else "not up"
    assert baselines["majority"]["predicts"] == majority
    assert baselines["majority"]["accuracy"] == pytest.approx(max(up.mean(), 1 - up.mean()))
    trained = "up" if counts["up"] > counts["not up"] else "not up"
    assert baselines["training_majority"]["class"] == trained
    assert baselines["always_up"]["accuracy"] == pytest.approx(up.mean())
    assert baselines["always_up"]["recall"] == 1.0
    rate = metrics["predicted_up_rate"]
    assert (metrics["constant_prediction"] is None) == (0.01 < rate < 0.99)


def test_a_model_that_predicts_one_class_is_flagged(own_copy, monkeypatch):
    def always_not_up(model, dataset, samples, batch_size=2048):
        return np.tile(np.log(np.array([0.7, 0.3], dtype=np.float32)), (len(samples), 1))

    lines = []
    monkeypatch.setattr(scoring, "predict_logits", always_not_up)
    metrics = evaluate(own_copy, echo=lines.append)
    assert metrics["constant_prediction"] == "not up" and metrics["predicted_up_rate"] == 0.0
    flagged = [line for line in lines if line.startswith("warning: the model predicts")]
    assert flagged == [
        f"warning: the model predicts 'not up' for at least 99% of the {metrics['n']:,} test "
        "samples: it has learned no more than a constant (see docs/deviations.md on DARNN and "
        "daily prices)"
    ]
    assert "(constant 'not up': 100.0% of the samples)" in lines[0]
    written = json.loads((own_copy / "eval-bars-test" / "metrics.json").read_text())
    assert written["constant_prediction"] == "not up"


def test_a_rare_class_is_warned_about(tmp_path):
    # A random walk of continuous prices: an unchanged close never happens.
    rng = np.random.default_rng(0)
    close = 50 * np.exp(np.cumsum(rng.normal(0, 0.01, (80, 2)), axis=0))
    frame = pd.DataFrame(
        {
            "symbol": np.repeat(["A", "B"], 80),
            "timestamp": np.tile(pd.bdate_range("2015-01-05", periods=80), 2),
            "close": close.T.ravel(),
        }
    )
    data = tmp_path / "walk.csv"
    frame.to_csv(data, index=False)
    lines = []
    config = TrainConfig(data=str(data), model="lstm", epochs=1, lag=5, hidden=4)
    train(config, tmp_path / "run", echo=lines.append, progress=False)
    rare = [line for line in lines if line.startswith("warning: class 'flat' holds 0.00%")]
    assert len(rare) == 1 and "--tolerance" in rare[0]
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["data"]["warnings"][0] == rare[0].removeprefix("warning: ")


def test_train_reports_every_data_problem_at_once(market, tmp_path):
    frame = pd.read_parquet(market / "bars.parquet")
    frame.loc[5, "high"] = frame.loc[5, "low"] - 0.01
    frame.loc[9, "volume"] = -1.0
    frame = pd.concat([frame, frame.iloc[[20]]], ignore_index=True)
    data = tmp_path / "bad.parquet"
    frame.to_parquet(data, index=False)
    with pytest.raises(DataError, match="3 problems that the load policy refuses") as caught:
        train(_config(market, data=str(data)), tmp_path / "run", **QUIET)
    for kind in ("duplicates", "ohlc", "negative_volume"):
        assert f"--policy {kind}=drop" in str(caught.value)
    assert not (tmp_path / "run").exists()


def test_time_zone_and_adjust_settings(market, tmp_path):
    with pytest.raises(ConfigError, match="tz 'Europe/Londn' is not a known time zone"):
        _config(market, tz="Europe/Londn")
    with pytest.raises(ConfigError, match="adjust must be true or false"):
        _config(market, adjust="yes")
    config = _config(market, tz="Asia/Shanghai", epochs=1)
    lines = []
    train(config, tmp_path / "run", echo=lines.append, progress=False)
    assert "loading: timestamps carry no time zone: taken as the wall clock of Asia/Shanghai" in (
        " ".join(lines)
    )
    assert json.loads((tmp_path / "run" / "config.json").read_text())["config"]["tz"] == (
        "Asia/Shanghai"
    )


def test_evaluate_prints_baselines_and_the_table_per_symbol(own_copy):
    lines = []
    metrics = evaluate(own_copy, echo=lines.append)
    text = "\n".join(lines)
    assert "baselines: the best constant answer on these test samples, their majority" in text
    table = next(line for line in lines if line.startswith("symbol ")).splitlines()
    assert table[0].split() == [
        "symbol",
        "n",
        "accuracy",
        "precision",
        "recall",
        "F1",
        "up",
        "pred",
        "up",
    ]
    assert [row.split()[0] for row in table[1:]] == list(metrics["per_symbol"])
    assert table[1].split()[1] == f"{metrics['per_symbol']['S0_00']['n']:,}"


def test_runs_written_before_tz_and_adjust_still_load(market, own_copy):
    run = own_copy
    path = run / "config.json"
    saved = json.loads(path.read_text())
    for key in ("tz", "adjust"):
        del saved["config"][key]
    for key in ("missing_timestamp", "mixed_frequency"):
        del saved["config"]["policy"][key]
    del saved["data"]["train_labels"]
    path.write_text(json.dumps(saved))
    again = evaluate(run, echo=QUIET["echo"])
    assert "baselines" in again
    train(_config(market, labels="binary", epochs=2), run, resume=True, **QUIET)


def test_market_train_is_the_function_after_importing_the_module():
    import seqpgm.market
    import seqpgm.market.training

    assert seqpgm.market.TrainConfig is seqpgm.market.training.TrainConfig
    from seqpgm.market import train as function

    assert function is seqpgm.market.training.train and callable(function)
