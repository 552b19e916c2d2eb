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


def test_evaluate_prints_the_table_per_symbol(market, tmp_path):
    run = tmp_path / "run"
    args = ["train", "--data", str(market / "bars.parquet"), "--out", str(run), "--model", "lstm"]
    args += ["--epochs", "1", "--lag", "10", "--hidden", "4", "--no-progress"]
    assert runner.invoke(app, args).exit_code == 0
    result = runner.invoke(app, ["evaluate", "--run", str(run), "--tz", "Asia/Shanghai"])
    assert result.exit_code == 0, result.output
    assert "baselines: " in result.output
    lines = result.output.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("symbol "))
    assert [line.split()[0] for line in lines[start + 1 : start + 5]] == [
        "S0_00", "S0_01", "S1_00", "S1_01",
    ]  # fmt: skip


@pytest.mark.parametrize("command", ["validate", "train", "evaluate"])
def test_tz_is_an_option_of_every_data_command(command):
    assert "--tz" in runner.invoke(app, [command, "--help"]).output


def test_validate_with_a_zone_and_adjust(market):
    data = str(market / "bars.parquet")
    result = runner.invoke(app, ["validate", "--data", data, "--tz", "Asia/Shanghai"])
    assert result.exit_code == 0 and "taken as the wall clock of Asia/Shanghai" in result.output
    result = runner.invoke(app, ["validate", "--data", data, "--tz", "Asia/Shangai"])
    assert isinstance(result.exception, ConfigError)
    assert "did you mean Asia/Shanghai" in str(result.exception)
    result = runner.invoke(app, ["validate", "--data", data, "--adjust"])
    assert isinstance(result.exception, DataError) and "no adjusted close" in str(result.exception)


def test_validate_a_directory_lists_the_files_it_skips(market):
    result = runner.invoke(app, ["validate", "--data", str(market)])
    assert result.exit_code == 0, result.output
    assert "note: skipped 1 file(s) that are not bar files: sectors.csv" in result.output


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=120
    )


def test_market_train_is_the_function_whatever_was_imported_before():
    proc = _python(
        "import inspect, seqpgm.market.training\n"
        "import seqpgm.market as market\n"
        "market.TrainConfig\n"
        "from seqpgm.market import TrainConfig, train\n"
        "assert inspect.isfunction(train), train\n"
        "assert train is seqpgm.market.training.train and train.__name__ == 'train'\n"
        "assert market.train is train and TrainConfig.__name__ == 'TrainConfig'\n"
        "import seqpgm.market.data, seqpgm.market.data.samples\n"
        "from seqpgm.market import train as again\n"
        "assert again is train\n"
    )
    assert proc.returncode == 0, proc.stderr


def test_the_market_commands_import_nothing_heavy():
    proc = _python(
        "import sys, seqpgm.market._cli, seqpgm.market\n"
        "heavy = [m for m in ('pandas', 'numpy', 'torch', 'pyarrow') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    assert proc.returncode == 0, proc.stderr
