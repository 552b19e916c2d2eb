import subprocess
import sys

import pytest
from typer.testing import CliRunner

from seqpgm.errors import ConfigError, DataError, InputError
from seqpgm.market._cli import app
from seqpgm.market.synthetic import write_synthetic

runner = CliRunner()


@pytest.fixture(scope="module")
def market(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli-market")
    write_synthetic(folder, n_sectors=2, stocks_per_sector=2, days=5, seed=2)
    return folder


@pytest.mark.parametrize("command", [[], ["validate"], ["synth"], ["train"], ["evaluate"]])
def test_every_command_has_help(command):
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output


def test_validate_exit_status(market, tmp_path):
    result = runner.invoke(app, ["validate", "--data", str(market / "bars.parquet")])
    assert result.exit_code == 0, result.output
    assert "no problems" in result.output
    bad = tmp_path / "bad.csv"
    text = (
        "symbol,timestamp,open,high,low,close,volume\n"
        "A,2015-01-05 09:31,10,10.2,9.9,10.1,100\n"
        "A,2015-01-05 09:31,10,10.2,9.9,10.1,100\n"
        "A,2015-01-05 09:32,10,9.8,9.9,10.1,-5\n"
    )
    bad.write_text(text)
    result = runner.invoke(app, ["validate", "--data", str(bad)])
    assert result.exit_code == 1
    for kind in ("duplicates: 1", "ohlc: 1", "negative_volume: 1", "bad.csv line 3"):
        assert kind in result.output, result.output


def test_train_and_evaluate_commands(market, tmp_path):
    run = tmp_path / "run"
    args = ["train", "--data", str(market / "bars.parquet"), "--out", str(run)]
    args += ["--model", "lstm", "--epochs", "1", "--lag", "10", "--hidden", "8"]
    args += ["--sectors", str(market / "sectors.csv"), "--policy", "gaps=ffill", "--no-progress"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "epoch 1/1" in result.output and "test: accuracy" in result.output
    assert "sectors: 2 sector(s)" in result.output
    result = runner.invoke(app, ["evaluate", "--run", str(run)])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, args)  # the same run again, without --resume
    assert isinstance(result.exception, InputError)


@pytest.mark.parametrize(
    ("args", "error", "message"),
    [
        (["train", "--data", "missing.csv", "--out", "{tmp}/r"], DataError, "does not exist"),
        (
            ["train", "--data", "{data}", "--out", "{tmp}/r", "--policy", "x=y"],
            ConfigError,
            "unknown",
        ),
        (["train", "--data", "{data}", "--out", "{tmp}/r", "--lr", "0"], ConfigError, "lr must"),
        (["evaluate", "--run", "{tmp}/none"], InputError, "not a directory"),
        (["validate", "--data", "{tmp}"], DataError, "holds no .csv"),
    ],
)
def test_user_errors_are_seqpgm_errors(market, tmp_path, args, error, message):
    args = [a.format(tmp=tmp_path, data=market / "bars.parquet") for a in args]
    result = runner.invoke(app, args)
    assert isinstance(result.exception, error), result.output
    assert message in str(result.exception)


def test_bad_choices_are_refused_by_the_parser(market, tmp_path):
    result = runner.invoke(
        app,
        ["train", "--data", str(market / "bars.parquet"), "--out", str(tmp_path), "--model", "gru"],
    )
    assert result.exit_code == 2


def test_seqpgm_market_prints_one_line_on_bad_input(tmp_path):
    """Through the `seqpgm` entry point (once `market` is registered there)."""
    proc = subprocess.run(
        [sys.executable, "-m", "seqpgm", "market", "validate", "--data", str(tmp_path / "x.csv")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "does not exist" in proc.stderr
    assert "Traceback" not in proc.stderr
