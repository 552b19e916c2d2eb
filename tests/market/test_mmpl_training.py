"""MMPL runs: the command line, bad settings, interrupts and resume, learning."""

import contextlib
import json
import signal

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

import seqpgm.market.training as training
from seqpgm.errors import ConfigError, InterruptedRunError
from seqpgm.market._cli import app
from seqpgm.market.synthetic import synthesize
from seqpgm.market.training import TrainConfig, resume_command, train
from tests.market import QUIET

runner = CliRunner()


def _config(market, **overrides):
    values = {
        "data": str(market / "bars.parquet"),
        "model": "mmpl",
        "epochs": 2,
        "lag": 10,
        "hidden": 4,
        "hidden_low": 4,
        "batch_size": 1024,
    }
    values.update(overrides)
    return TrainConfig(**values)


def _snapshot(run):
    return {p.name: p.read_bytes() for p in sorted(run.iterdir()) if p.is_file()}


@pytest.mark.parametrize(
    ("name", "tasks"),
    [("mmpl", {"trend", "volat", "multi"}), ("trend+multi", {"trend", "multi"}),
     ("volat+multi", {"volat", "multi"})],
)  # fmt: skip
def test_train_command_for_each_mmpl_model(market, tmp_path, name, tasks):
    run = tmp_path / "run"
    args = ["train", "--data", str(market / "bars.parquet"), "--out", str(run), "--model", name]
    args += ["--epochs", "1", "--lag", "10", "--hidden", "4", "--hidden-low", "4", "--no-progress"]
    args += ["--batch-size", "1024"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "MSE" in result.output and "test: accuracy" in result.output
    described = json.loads((run / "config.json").read_text())
    assert described["model"]["class"] == "MMPL" and described["config"]["dropout"] == 0.2
    assert set(described["model"]["task_probabilities"]) == tasks
    curves = pd.read_csv(run / "curves.csv")
    assert {c[6:] for c in curves.columns if c.startswith("steps_")} == tasks
    assert curves.loc[0, [f"steps_{t}" for t in tasks]].sum() > 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["model"] == name and 0 <= metrics["accuracy"] <= 1


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--model", "mmpl", "--task-weights", "0.5,0.5"], "three comma-separated numbers"),
        (["--model", "mmpl", "--task-weights", "0.25,0,0.5"], "trains volat"),
        (["--model", "lstm", "--task-weights", "0.25,0.25,0.5"], "task_weights applies to"),
        (["--model", "darnn", "--hidden-low", "8"], "hidden_low applies to"),
        (["--model", "mmpl", "--dropout", "1.5"], "dropout must be"),
    ],
)
def test_bad_settings_are_config_errors(market, tmp_path, extra, message):
    args = ["train", "--data", str(market / "bars.parquet"), "--out", str(tmp_path / "r"), *extra]
    result = runner.invoke(app, args)
    assert isinstance(result.exception, ConfigError), result.output
    assert message in str(result.exception)
    assert not (tmp_path / "r").exists()


def test_unknown_models_are_refused():
    with pytest.raises(ConfigError, match=r"model must be one of .*mmpl, trend\+multi.*mmpl-mrf"):
        TrainConfig(data="x", model="mmpl-crf")


def test_resume_with_other_task_weights_loses_nothing(market, tmp_path):
    run = tmp_path / "run"
    train(_config(market, epochs=1), run, **QUIET)
    before = _snapshot(run)
    with pytest.raises(ConfigError, match="task_weights: saved"):
        train(_config(market, task_weights=(0.1, 0.1, 0.8)), run, resume=True, **QUIET)
    assert _snapshot(run) == before


def _stopping(reads):
    class _StopAfter:
        def __init__(self):
            self.reads = reads

        @property
        def signal_number(self):
            self.reads -= 1
            return signal.SIGINT if self.reads < 0 else None

    @contextlib.contextmanager
    def requests():
        yield _StopAfter()

    return requests


def test_a_stop_mid_epoch_resumes_bit_identically(market, tmp_path, monkeypatch):
    config = _config(market, task_weights=(0.2, 0.3, 0.5), batch_size=512)
    straight = tmp_path / "straight"
    train(config, straight, **QUIET)
    stopped = tmp_path / "stopped"
    n_steps = round(11 / 0.5)  # 5,520 training samples in batches of 512, over p_multi
    monkeypatch.setattr(training, "stop_requests", _stopping(n_steps + 7))
    with pytest.raises(InterruptedRunError, match=f"at epoch 2, batch 7/{n_steps};") as caught:
        train(config, stopped, **QUIET)
    assert "--model mmpl" in str(caught.value) and "--task-weights 0.2,0.3,0.5" in str(caught.value)
    monkeypatch.undo()
    train(config, stopped, resume=True, **QUIET)
    first = torch.load(straight / "checkpoint.pt", weights_only=True)
    second = torch.load(stopped / "checkpoint.pt", weights_only=True)
    for key, value in first["model"].items():
        assert torch.equal(value, second["model"][key]), key
    for task in ("trend", "volat", "multi"):
        for key, value in first["optimizer"][task]["state"].items():
            assert torch.equal(value["exp_avg"], second["optimizer"][task]["state"][key]["exp_avg"])
    assert first["history"][1]["steps_multi"] == second["history"][1]["steps_multi"]
    pd.testing.assert_frame_equal(
        pd.read_parquet(straight / "predictions.parquet"),
        pd.read_parquet(stopped / "predictions.parquet"),
    )


def test_resume_command_names_the_mmpl_settings(tmp_path):
    config = TrainConfig(data="d.parquet", model="volat+multi", hidden_low=8, dropout=0.1)
    command = resume_command(config, tmp_path)
    assert "--model volat+multi" in command and "--hidden-low 8" in command
    assert "--dropout 0.1" in command and "--task-weights" not in command
    assert "--dropout" not in resume_command(TrainConfig(data="d", model="mmpl"), tmp_path)


@pytest.mark.slow
def test_mmpl_learns_a_small_market(tmp_path):
    """A sector factor with φ = 0.9 and little noise: the next move follows the last ones.

    Measured with these settings (seed 0, a busy 2-core machine, one thread, ≈ 60 s): test
    accuracy 47.4 % against 37.9 % for the training majority ('not up'), DARNN 64.0 %. The
    margin asked is half the one measured.
    """
    market = synthesize(1, 3, 4, 3, phi=0.9, noise_vol=2e-4, market_vol=1e-4, flat_prob=0.0)
    data = tmp_path / "bars.parquet"
    market.bars.to_parquet(data, index=False)
    config = TrainConfig(
        data=str(data), model="mmpl", epochs=8, lag=5, hidden=16, hidden_low=8, batch_size=64,
        dropout=0.0, test_fraction=0.25,
    )  # fmt: skip
    metrics = train(config, tmp_path / "run", **QUIET)
    majority = metrics["baselines"]["majority"]["accuracy"]
    assert metrics["accuracy"] > majority + 0.5 * (0.474 - 0.379)
    curves = pd.read_csv(tmp_path / "run" / "curves.csv")
    assert curves["train_loss_trend"].iloc[-1] < 0.2 * curves["train_loss_trend"].iloc[0]
