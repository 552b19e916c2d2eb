import json
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from seqpgm.cli import app
from seqpgm.errors import ConfigError, SeqpgmError
from seqpgm.mrf import ConvergenceWarning
from seqpgm.mrf.datasets import checkerboard
from seqpgm.mrf.experiments import (
    BoardConfig,
    CheckerboardConfig,
    LSSVMConfig,
    SSVMConfig,
    load_config,
    reference_accuracies,
    run_checkerboard,
)

runner = CliRunner()


def test_run_checkerboard_small_monotonous(tmp_path):
    config = CheckerboardConfig()
    results = run_checkerboard(
        "monotonous", ("lssvm", "ssvm"), 2, tmp_path, config, echo=lambda line: None
    )
    assert [(r["seed"], r["method"]) for r in results["runs"]] == [
        (0, "lssvm"),
        (0, "ssvm"),
        (1, "lssvm"),
        (1, "ssvm"),
    ]
    for row in results["runs"]:
        assert row["test_accuracy"] >= 0.98
        assert row["n_inner"] >= 1 and row["fit_seconds"] > 0
    assert results["summary"]["lssvm"]["active_lines"]["max"] <= 3
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["summary"] == results["summary"]
    for name in ("boards.png", "envelopes.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"


def test_shipped_config_loads():
    config, run = load_config("experiments/checkerboard.toml")
    assert config.board.size == 128 and config.lssvm.C == 1000.0 and config.ssvm.n_samples == 10
    assert run["seeds"] == 5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[board]\nsize = 64\ncolour = 3\n", "unknown key"),
        ("[boards]\nsize = 64\n", "unknown section"),
        ("[lssvm]\nn_lines = 2.5\n", "must be an integer"),
        ("[lssvm]\nC = 'big'\n", "must be a number"),
        ("[board]\neta = [0.1]\n", "list of 2 numbers"),
        ("[run]\nrepeat = 3\n", "unknown key"),
        ("[board\nsize = 1\n", "not valid TOML"),
    ],
)
def test_bad_config_is_a_config_error(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "absent.toml")


def test_bad_run_arguments():
    with pytest.raises(ConfigError, match="kind must be one of"):
        run_checkerboard("striped")
    with pytest.raises(ConfigError, match="methods must be among"):
        run_checkerboard("monotonous", ["svm"])
    with pytest.raises(ConfigError, match="seeds must be a positive integer"):
        run_checkerboard("monotonous", seeds=0)


def test_checkerboard_command(tmp_path):
    config = tmp_path / "small.toml"
    config.write_text("[board]\nsize = 64\nsquare = 16\n[run]\nseeds = 1\n")
    result = runner.invoke(
        app,
        [
            "mrf",
            "checkerboard",
            "--kind",
            "unbalanced",
            "--method",
            "lssvm",
            "--config",
            str(config),
            "--out",
            str(tmp_path / "out"),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "unbalanced seed 0 lssvm: test accuracy" in result.output
    saved = json.loads((tmp_path / "out" / "results.json").read_text())
    assert saved["config"]["board"]["size"] == 64
    assert [r["method"] for r in saved["runs"]] == ["lssvm"]


def test_checkerboard_results_are_not_overwritten(tmp_path):
    (tmp_path / "results.json").write_text("{}")
    with pytest.raises(SeqpgmError, match=r"already holds results\.json"):
        run_checkerboard("monotonous", out=tmp_path, echo=lambda line: None)
    assert (tmp_path / "results.json").read_text() == "{}"


def test_checkerboard_command_rejects_a_bad_config(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("[board]\nsizes = 64\n")
    result = runner.invoke(
        app, ["mrf", "checkerboard", "--config", str(config), "--out", str(tmp_path / "o")]
    )
    assert result.exit_code != 0
    assert isinstance(result.exception, ConfigError)
    assert not (tmp_path / "o").exists()


def test_banded_board_is_scored_on_the_training_and_a_fresh_board(tmp_path):
    config = CheckerboardConfig(
        board=BoardConfig(size=32, square=8),
        lssvm=LSSVMConfig(max_outer=2, max_inner=30),
        ssvm=SSVMConfig(max_iter=3),
    )
    lines = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)  # reported in the rows, not raised
        results = run_checkerboard("banded", ("lssvm", "ssvm"), 1, None, config, lines.append)
    lssvm, ssvm = results["runs"]
    assert 0.0 <= lssvm["train_accuracy"] <= 1.0 and 0.0 <= lssvm["test_accuracy"] <= 1.0
    assert ssvm["converged"] is False and "max_iter = 3" in ssvm["note"]
    assert "note" not in lssvm or lssvm["converged"] is False
    assert "train board" in lines[0] and "not converged" in lines[1]
    summary = results["summary"]["ssvm"]["train_accuracy"]
    assert summary["mean"] == ssvm["train_accuracy"]
    (reference,) = results["reference"]
    train, train_truth = checkerboard("banded", size=32, square=8, seed=0)
    shares = np.array([train_truth[c].mean() for c in train.cliques])
    expected_minority = np.minimum(shares, 1 - shares).mean()
    assert reference["train"]["square_minority"] == pytest.approx(expected_minority)
    assert reference["train"]["square_majority"] == pytest.approx(1 - expected_minority)
    ones = train_truth.mean()
    assert reference["train"]["one_colour"] == pytest.approx(max(ones, 1 - ones))
    assert set(reference["test"]) == set(reference["train"])


def test_reference_accuracies_of_the_monotonous_board():
    mrf, truth = checkerboard(size=32, square=8)
    assert reference_accuracies(mrf, truth) == {
        "one_colour": 0.5,
        "square_majority": 1.0,
        "square_minority": 0.0,
    }


def test_checkerboard_command_offers_the_banded_board():
    result = runner.invoke(app, ["mrf", "checkerboard", "--help"])
    assert result.exit_code == 0
    assert "banded" in result.output
