"""`market evaluate` reproduces what training wrote, exactly, and never replaces it."""

import json

import numpy as np
import pandas as pd
import pytest

import seqpgm.market.end_to_end as end_to_end_module
from seqpgm.errors import DataError, InputError
from seqpgm.market.training import TrainConfig, evaluate, train
from tests.market import QUIET

TINY = {"epochs": 1, "lag": 10, "hidden": 4, "batch_size": 1024}
MRF = {"mrf_lines": 4, "mrf_c": 10.0, "val_fraction": 0.2}


def _forced_selection(monkeypatch, scores):
    """Make the end-to-end stage see these validation scores (start, epoch 1, …).

    Which epoch it keeps then is fixed, whatever the tiny network learns: the test needs both
    cases, an epoch kept and the two-stage model kept.
    """
    original = end_to_end_module.end_to_end

    def fixed(*args, validate, **kwargs):
        seen = iter(scores)

        def scored(network, unary_map):
            validate(network, unary_map)  # the real one runs too: its cost, its side effects
            return next(seen)

        return original(*args, validate=scored, **kwargs)

    monkeypatch.setattr(end_to_end_module, "end_to_end", fixed)


CASES = {
    "darnn": ({"model": "darnn"}, None),
    "mmpl": ({"model": "mmpl", "hidden_low": 4}, None),
    "darnn-mrf, no end-to-end stage": ({"model": "darnn-mrf", "e2e_epochs": 0, **MRF}, None),
    "darnn-mrf, end-to-end epoch 1 kept": (
        {"model": "darnn-mrf", "e2e_epochs": 1, "e2e_lr": 3e-2, **MRF},
        [0.1, 0.9],
    ),
    "darnn-mrf, two-stage model kept": (
        {"model": "darnn-mrf", "e2e_epochs": 1, "e2e_lr": 3e-2, **MRF},
        [0.9, 0.1],
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_evaluate_reproduces_every_number_training_wrote(market, tmp_path, monkeypatch, case):
    settings, scores = CASES[case]
    if scores is not None:
        _forced_selection(monkeypatch, scores)
    config = TrainConfig(
        data=str(market / "bars.parquet"), sectors=str(market / "sectors.csv"), **TINY, **settings
    )
    run = tmp_path / "run"
    train(config, run, **QUIET)
    written = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    trained = json.loads((run / "metrics.json").read_text())
    if scores is not None:
        assert trained["mrf"]["end_to_end"]["epoch_kept"] == int(np.argmax(scores))
    lines = []
    again = evaluate(run, echo=lines.append)
    # Every figure, every stage: without_mrf (stage 1 alone), without_e2e, the gains, the map
    assert json.loads(json.dumps(again)) == {**trained, "data": config.data}
    out = run / "eval-bars-test"
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "predictions.parquet"), pd.read_parquet(run / "predictions.parquet")
    )
    # ... and nothing training wrote has changed
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == written
    if "without_mrf" in trained:
        alone = f"{trained['without_mrf']['accuracy']:.2%}"
        assert any(f"accuracy {alone}" in line and "(stage 1 alone)" in line for line in lines)
    with pytest.raises(InputError, match="never replaces what training wrote"):
        evaluate(run, out=run / ".", echo=QUIET["echo"])


def test_other_data_is_scored_only_outside_the_runs_training_and_validation_days(market, tmp_path):
    """`evaluate --data OTHER` re-splits OTHER: its 'test' may hold the run's training days."""
    config = TrainConfig(data=str(market / "bars.parquet"), **TINY, val_fraction=0.2)
    run = tmp_path / "run"
    trained = train(config, run, **QUIET)
    days = json.loads((run / "config.json").read_text())["data"]["days"]
    frame = pd.read_parquet(market / "bars.parquet")
    copy = tmp_path / "copy.parquet"
    frame.to_parquet(copy, index=False)
    lines = []
    # Every day of the same bars: only the run's own test day is left to score.
    metrics = evaluate(run, data=copy, split="all", echo=lines.append)
    assert metrics["n"] == trained["n"] and metrics["accuracy"] == trained["accuracy"]
    assert metrics["per_symbol"] == trained["per_symbol"]
    warning = next(line for line in lines if line.startswith("WARNING"))
    first, last = days["train"][0], days["val"][1]
    assert f"predict days the run trained or validated on ({first} … {last}, 4 day(s)" in warning
    # Bars of the fitted days only: nothing to score, and the error says why.
    fitted = frame[frame["timestamp"].dt.normalize() <= pd.Timestamp(last)]
    early = tmp_path / "early.parquet"
    fitted.to_parquet(early, index=False)
    with pytest.raises(DataError, match=f"trained or validated on \\({first} … {last}"):
        evaluate(run, data=early, echo=QUIET["echo"])
    # The same days' test split: the run's own test day, nothing left out, nothing said.
    lines.clear()
    again = evaluate(run, data=copy, split="test", echo=lines.append)
    assert not any(line.startswith("WARNING") for line in lines)
    assert again["n"] == trained["n"] and again["accuracy"] == trained["accuracy"]


def test_an_mrf_runs_validation_figures_are_said_to_be_in_sample(market, tmp_path):
    """`evaluate --split val` of an MRF run reported the MRF's 'gain' on the days stage 2 was
    fitted on without a word."""
    config = TrainConfig(
        data=str(market / "bars.parquet"), sectors=str(market / "sectors.csv"), **TINY,
        model="darnn-mrf", e2e_epochs=0, **MRF,
    )  # fmt: skip
    run = tmp_path / "run"
    train(config, run, **QUIET)
    lines = []
    val = evaluate(run, split="val", echo=lines.append)
    assert "stage 2 fitted the MRF on these validation days" in val["in_sample"]
    assert f"note: in-sample: {val['in_sample']}" in lines
    test = evaluate(run, echo=QUIET["echo"])
    assert "in_sample" not in test
    assert "in-sample" in evaluate(run, split="train", echo=QUIET["echo"])["in_sample"]
