"""Ctrl-C / SIGTERM during training: a checkpoint at the next batch, a resume that is exact."""

import contextlib
import os
import shlex
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

import seqpgm.market.training as training
from seqpgm.errors import ConfigError, InterruptedRunError
from seqpgm.market._cli import app
from seqpgm.market.training import TrainConfig, resume_command, train
from tests.market import QUIET


def _config(market, **overrides):
    values = {
        "data": str(market / "bars.parquet"),
        "model": "lstm",
        "epochs": 3,
        "lag": 10,
        "hidden": 8,
        "batch_size": 512,
        "dropout": 0.2,  # the dropout masks come from the RNG state the checkpoint keeps
    }
    values.update(overrides)
    return TrainConfig(**values)


class _StopAfter:
    """A stop request that arrives after ``reads`` looks at it (one per batch)."""

    def __init__(self, reads: int, signal_number: int = signal.SIGINT):
        self.reads, self.number = reads, signal_number

    @property
    def signal_number(self) -> int | None:
        self.reads -= 1
        return self.number if self.reads < 0 else None


def _stopping(reads: int, signal_number: int = signal.SIGINT):
    @contextlib.contextmanager
    def requests():
        yield _StopAfter(reads, signal_number)

    return requests


def _same_weights(a, b):
    first = torch.load(a / "checkpoint.pt", weights_only=True)
    second = torch.load(b / "checkpoint.pt", weights_only=True)
    for key, value in first["model"].items():
        assert torch.equal(value, second["model"][key]), key
    for key, value in first["optimizer"]["state"].items():
        assert torch.equal(value["exp_avg"], second["optimizer"]["state"][key]["exp_avg"])
    assert [r["train_loss"] for r in first["history"]] == [
        r["train_loss"] for r in second["history"]
    ]


def test_a_stop_mid_epoch_saves_and_the_resume_is_bit_identical(market, tmp_path, monkeypatch):
    straight = tmp_path / "straight"
    train(_config(market), straight, **QUIET)
    stopped = tmp_path / "stopped"
    # 11 batches an epoch (5,520 training samples / 512): 15 looks stop before batch 5 of epoch 2
    monkeypatch.setattr(training, "stop_requests", _stopping(15))
    with pytest.raises(InterruptedRunError) as caught:
        train(_config(market), stopped, **QUIET)
    error = caught.value
    assert error.signal_number == signal.SIGINT
    assert str(error).startswith(
        f"interrupted (SIGINT) at epoch 2, batch 4/11; saved {stopped / 'checkpoint.pt'} — "
        "resume with: seqpgm market train --data "
    )
    assert str(error).endswith(" --resume")
    saved = torch.load(stopped / "checkpoint.pt", weights_only=True)
    assert saved["epoch"] == 1 and saved["partial"]["batch"] == 4
    assert not (stopped / "metrics.json").exists()
    monkeypatch.undo()
    lines = []
    train(_config(market), stopped, resume=True, echo=lines.append, progress=False)
    assert f"resuming {stopped} in epoch 2 at batch 5 of 11 (where it was interrupted)" in lines
    _same_weights(straight, stopped)
    pd.testing.assert_frame_equal(
        pd.read_parquet(straight / "predictions.parquet"),
        pd.read_parquet(stopped / "predictions.parquet"),
    )


def test_a_stop_between_epochs_and_after_the_last(market, tmp_path, monkeypatch):
    straight = tmp_path / "straight"
    train(_config(market, epochs=2), straight, **QUIET)
    run = tmp_path / "run"
    monkeypatch.setattr(training, "stop_requests", _stopping(11, signal.SIGTERM))
    with pytest.raises(InterruptedRunError, match=r"\(SIGTERM\) at the end of epoch 1;") as caught:
        train(_config(market, epochs=2), run, **QUIET)
    assert caught.value.signal_number == signal.SIGTERM
    assert torch.load(run / "checkpoint.pt", weights_only=True)["partial"] is None
    monkeypatch.setattr(training, "stop_requests", _stopping(11))  # the last batch of epoch 2
    with pytest.raises(InterruptedRunError, match="at the end of epoch 2"):
        train(_config(market, epochs=2), run, resume=True, **QUIET)
    monkeypatch.undo()
    lines = []
    train(_config(market, epochs=2), run, resume=True, echo=lines.append, progress=False)
    assert f"resuming {run} after epoch 2" in lines
    _same_weights(straight, run)


def test_an_interrupted_epoch_needs_epochs_to_finish_it(market, tmp_path, monkeypatch):
    run = tmp_path / "run"
    monkeypatch.setattr(training, "stop_requests", _stopping(14))  # epoch 2, batch 3
    with pytest.raises(InterruptedRunError, match="at epoch 2, batch 3/11"):
        train(_config(market, epochs=2), run, **QUIET)
    monkeypatch.undo()
    with pytest.raises(ConfigError, match="interrupted in epoch 2; --epochs must be at least 2"):
        train(_config(market, epochs=1), run, resume=True, **QUIET)


def test_resume_command_names_what_differs_from_the_defaults(tmp_path):
    config = TrainConfig(
        data="my bars.csv", model="lstm", epochs=7, tz="America/New_York", adjust=True,
        policy={"gaps": "ffill"},
    )  # fmt: skip
    assert resume_command(config, tmp_path / "run") == (
        f"seqpgm market train --data 'my bars.csv' --out {tmp_path / 'run'} --model lstm "
        "--epochs 7 --tz America/New_York --adjust --policy gaps=ffill --resume"
    )
    assert resume_command(TrainConfig(data="b.csv", grad_clip=1.0), "r") == (
        "seqpgm.market.train(config, 'r', resume=True)"
    )


def _wait_for(proc: subprocess.Popen, text: str, seconds: float = 60.0) -> list[str]:
    lines, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    proc.kill()
    raise AssertionError(f"no {text!r} in the output: {''.join(lines)}")


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM], ids=["INT", "TERM"])
def test_a_real_signal_stops_training_in_process(market, tmp_path, signal_number):
    """The handler of seqpgm._util.interrupt, not a stand-in: the signal is sent to this process."""

    def echo(line: str) -> None:
        if line.startswith("epoch 1/"):
            os.kill(os.getpid(), signal_number)

    run = tmp_path / "run"
    # As found (a job started in the background by a shell without job control ignores SIGINT)
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(InterruptedRunError, match="at the end of epoch 1;") as caught:
        train(_config(market, epochs=2), run, echo=echo, progress=False)
    assert caught.value.signal_number == signal_number
    assert {s: signal.getsignal(s) for s in before} == before  # handlers restored
    assert torch.load(run / "checkpoint.pt", weights_only=True)["epoch"] == 1


@pytest.mark.slow
@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM], ids=["INT", "TERM"])
def test_seqpgm_market_train_stops_on_a_signal_and_resumes(market, tmp_path, signal_number):
    run = tmp_path / "run"
    args = ["--data", str(market / "bars.parquet"), "--out", str(run), "--model", "lstm"]
    args += ["--epochs", "500", "--lag", "10", "--hidden", "8", "--batch-size", "128"]
    args += ["--dropout", "0.2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "seqpgm", "market", "train", *args, "--threads", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    _wait_for(proc, "epoch 1/500")
    proc.send_signal(signal_number)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal_number, err
    name = signal.Signals(signal_number).name
    assert err.startswith(f"seqpgm: interrupted ({name}) at "), err
    assert "Traceback" not in err
    command = err.split("resume with: ", 1)[1].strip()
    assert command == resume_command(
        TrainConfig(
            data=str(market / "bars.parquet"), model="lstm", epochs=500, lag=10, hidden=8,
            batch_size=128, dropout=0.2,
        ),
        run,
    )  # fmt: skip
    saved = torch.load(run / "checkpoint.pt", weights_only=True)
    epochs = saved["epoch"] + (saved["partial"] is not None)
    # The command resumes the run; with fewer epochs, it ends where a straight run ends.
    resume = shlex.split(command)[3:]
    resume[resume.index("--epochs") + 1] = str(epochs)
    result = CliRunner().invoke(app, ["train", *resume, "--no-progress"])
    assert result.exit_code == 0, result.output
    assert f"resuming {run} " in result.output
    straight = tmp_path / "straight"
    options = {"epochs": epochs, "batch_size": 128}
    train(_config(market, **options), straight, **QUIET)
    _same_weights(straight, run)
