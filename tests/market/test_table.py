"""seqpgm market table: table 5.2's layout from hand-made run directories."""

import json

import pytest
from typer.testing import CliRunner

from seqpgm.cli import app
from seqpgm.errors import DataError
from seqpgm.market.table import format_runs_table, read_runs


def _run(
    folder, model, data, seed, accuracy, f1=0.5, up_rate=0.45, features="market",
    predicted_up=0.4, **config,
):  # fmt: skip
    """A run directory as `train` writes it, as far as the table reads it.

    ``up_rate`` is the share of test samples up: the majority row's answer follows from it.
    """
    folder.mkdir(parents=True)
    settings = {"data": data, "model": model, "features": features, "seed": seed, "epochs": 5}
    settings.update(config)
    saved = {"config": settings, "data": {"source": data}}
    (folder / "config.json").write_text(json.dumps(saved))
    metrics = {
        "split": "test",
        "accuracy": accuracy,
        "precision": 0.6,
        "recall": 0.4,
        "f1": f1,
        "up_rate": up_rate,
        "predicted_up_rate": predicted_up,
    }
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


@pytest.fixture
def runs(tmp_path):
    a, b = "/data/csi200/bars.parquet", "/data/csi300/bars.parquet"
    # Directory names lie on purpose: the table must go by the files.
    return [
        _run(tmp_path / "mmpl-seed9", "darnn", a, 0, 0.60),
        _run(tmp_path / "lstm", "darnn", a, 1, 0.62),
        _run(tmp_path / "darnn", "mmpl", a, 0, 0.65, f1=0.70),
        _run(tmp_path / "x", "darnn", b, 0, 0.70, f1=0.75, up_rate=0.49),
        _run(tmp_path / "y", "darnn", b, 0, 0.55, f1=0.20, up_rate=0.49, epochs=1),
    ]


def _rows(text):
    """The table's body rows, cells without the outer pipes (notes below it left out)."""
    return [line[2:-2].split(" | ") for line in text.splitlines()[2:] if line.startswith("|")]


def test_runs_are_grouped_by_their_config_and_pooled_over_seeds(runs):
    text = format_runs_table(read_runs(runs), "markdown")
    header = text.splitlines()[0]
    assert "csi200 Accuracy" in header and "csi300 F1" in header
    rows = {row[1]: row for row in _rows(text)}
    assert set(rows) == {
        "majority class ('not up')",
        "DARNN (epochs=5)",
        "DARNN (epochs=1)",
        "MMPL",
    }
    darnn = rows["DARNN (epochs=5)"]
    assert darnn[2] == "61.00 ± 1.41 (2)"  # seeds 0 and 1 on csi200: 60 and 62
    assert darnn[6] == "**70.00**"  # one run on csi300, the best there
    assert rows["MMPL"][2] == "**65.00**" and rows["MMPL"][6] == ""
    assert rows["DARNN (epochs=1)"][6] == "55.00"
    majority = rows["majority class ('not up')"]
    assert majority[2] == "55.00" and majority[6] == "51.00"


def test_best_is_bold_per_dataset_and_metric_ties_included(runs):
    rows = {row[1]: row for row in _rows(format_runs_table(read_runs(runs), "markdown"))}
    # precision 60 for every model run: all tie, all bold; the baseline never is
    assert rows["DARNN (epochs=5)"][3] == "**60.00 ± 0.00 (2)**"  # csi200 precision
    assert rows["MMPL"][3] == "**60.00**"
    for name in ("DARNN (epochs=5)", "DARNN (epochs=1)"):
        assert rows[name][7] == "**60.00**"  # csi300 precision
    assert rows["DARNN (epochs=5)"][9] == "**75.00**" and rows["DARNN (epochs=1)"][9] == "20.00"
    assert "**" not in " ".join(rows["majority class ('not up')"])


def test_each_feature_set_has_its_own_majority_baseline(tmp_path):
    """The indicator set drops each day's warm-up bars, so its test samples, and the accuracy
    of always answering the majority class, are not the market set's."""
    data = "/x/synth/bars.parquet"
    runs = [
        _run(tmp_path / "a", "darnn", data, 0, 0.58, up_rate=0.52),
        _run(tmp_path / "b", "darnn", data, 0, 0.57, up_rate=0.49, features="indicator"),
        _run(tmp_path / "c", "lstm", data, 0, 0.59, up_rate=0.49, features="indicator"),
    ]
    rows = [tuple(row[:3]) for row in _rows(format_runs_table(read_runs(runs)))]
    assert rows == [
        ("Indicator", "majority class ('not up')", "51.00"),
        ("Indicator", "LSTM", "**59.00**"),
        ("Indicator", "DARNN", "57.00"),
        ("Market", "majority class ('up')", "52.00"),
        ("Market", "DARNN", "58.00"),
    ]


def test_csv_and_latex(runs):
    lines = format_runs_table(read_runs(runs), "csv").splitlines()
    assert lines[0] == "data_set,model,dataset,metric,mean,std,n,constant,best"
    assert 'Market,"DARNN (epochs=5)","csi200",accuracy,61.0000,1.4142,2,0,false' in lines
    assert 'Market,"MMPL","csi200",f1,70.0000,,1,0,true' in lines  # no std of one run
    latex = format_runs_table(read_runs(runs), "latex")
    assert latex.startswith("\\begin{tabular}") and "\\textbf{65.00}" in latex
    assert "61.00 $\\pm$ 1.41 (2)" in latex


def test_a_directory_without_a_run_is_a_data_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"holds no config\.json"):
        read_runs([tmp_path / "empty"])


@pytest.mark.parametrize(
    ("sources", "labels"),
    [
        (["/runs/synth/bars.parquet"], ["synth"]),
        (["/a/csi200/bars.parquet", "/b/csi200/bars.parquet"], ["a/csi200", "b/csi200"]),
        (["/data/a.csv", "/data/b.parquet"], ["a.csv", "b.parquet"]),
        (["prices.csv"], ["prices.csv"]),
    ],
)
def test_dataset_columns_are_named_by_what_tells_them_apart(sources, labels):
    from seqpgm.market.table import _dataset_labels

    assert [_dataset_labels(sources)[s] for s in sources] == labels


def test_loading_settings_do_not_split_rows(tmp_path):
    """A load policy that one dataset needs is the dataset's business, not a row of its own."""
    a = _run(tmp_path / "a", "darnn-mrf", "/x/synth/bars.parquet", 0, 0.6)
    b = _run(tmp_path / "b", "darnn-mrf", "/y/pse/bars.parquet", 0, 0.5, policy={"ohlc": "drop"})
    text = format_runs_table(read_runs([a, b]), "markdown")
    assert [row[1] for row in _rows(text)] == ["majority class ('not up')", "DARNN+MRFs"]
    assert "synth Accuracy" in text.splitlines()[0] and "pse Accuracy" in text.splitlines()[0]


def _with_stages(folder, alone, two_stage=None):
    """Add what an MRF model's metrics.json holds of its earlier stages."""
    metrics = json.loads((folder / "metrics.json").read_text())
    metrics["without_mrf"] = {
        "accuracy": alone, "precision": 0.5, "recall": 0.5, "f1": 0.5, "predicted_up_rate": 0.5,
    }  # fmt: skip
    if two_stage is not None:
        metrics["without_e2e"] = {**metrics["without_mrf"], "accuracy": two_stage}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


def test_stages_give_rows_of_an_mrf_models_network_and_two_stages(tmp_path):
    data = "/x/synth/bars.parquet"
    runs = [
        _with_stages(_run(tmp_path / "a", "darnn-mrf", data, 0, 0.62), 0.58, 0.61),
        _with_stages(_run(tmp_path / "b", "darnn-mrf", data, 1, 0.64), 0.56, 0.63),
        _with_stages(_run(tmp_path / "c", "mmpl-mrf", data, 0, 0.60, e2e_epochs=0), 0.57),
        _run(tmp_path / "d", "darnn", data, 0, 0.55),
    ]
    plain = [row[1] for row in _rows(format_runs_table(read_runs(runs), "markdown"))]
    assert plain == ["majority class ('not up')", "DARNN", "MMPL+MRFs", "DARNN+MRFs"]
    rows = _rows(format_runs_table(read_runs(runs, stages=True), "markdown"))
    assert [(row[1], row[2]) for row in rows] == [
        ("majority class ('not up')", "55.00"),
        ("DARNN", "55.00"),
        ("MMPL+MRFs: network alone", "57.00"),  # no end-to-end stage: no two-stage row
        ("MMPL+MRFs", "60.00"),
        ("DARNN+MRFs: network alone", "57.00 ± 1.41 (2)"),
        ("DARNN+MRFs: two stages, no end-to-end", "62.00 ± 1.41 (2)"),
        ("DARNN+MRFs", "**63.00 ± 1.41 (2)**"),
    ]
    result = CliRunner().invoke(app, ["market", "table", "--stages", *map(str, runs)])
    assert result.exit_code == 0 and "DARNN+MRFs: network alone" in result.output
    broken = json.loads((runs[0] / "metrics.json").read_text())
    del broken["without_mrf"]["f1"]
    (runs[0] / "metrics.json").write_text(json.dumps(broken))
    with pytest.raises(DataError, match=r"a/metrics\.json: without_mrf lacks 'f1'"):
        read_runs(runs, stages=True)


def test_the_majority_row_is_the_best_constant_answer_on_the_test_samples(tmp_path):
    """Not the training days' majority: a constant answer must never beat the majority row."""
    data = "/x/synth/bars.parquet"
    up = _run(tmp_path / "a", "lstm", data, 0, 0.60, up_rate=0.75)
    text = format_runs_table(read_runs([up]))
    majority = _rows(text)[0]
    # always 'up' on 75 % up: accuracy = precision = 75, recall 100, F1 2·0.75 / 1.75
    assert majority[1:] == ["majority class ('up')", "75.00", "75.00", "100.00", "85.71"]
    results = read_runs([up])
    assert results[0].majority_class == "up"


def test_a_constant_predictor_is_marked_and_never_bold(tmp_path):
    """A model answering 'not up' for ≥ 99 % of the test samples is no winner, however it scores.

    The demo's DARNN+MRFs answered 'not up' everywhere and came out bold above a majority row
    of the training days; here its accuracy is also the column's best.
    """
    data = "/x/synth/bars.parquet"
    runs = [
        _run(
            tmp_path / "a", "darnn-mrf", data, 0, 0.5621, f1=0.0, up_rate=0.4379, predicted_up=0.0
        ),
        _run(tmp_path / "b", "darnn", data, 0, 0.5300, f1=0.55, up_rate=0.4379),
        _run(tmp_path / "c", "mmpl", data, 0, 0.5400, up_rate=0.4379, predicted_up=0.995),
    ]
    text = format_runs_table(read_runs(runs))
    rows = {row[1]: row for row in _rows(text)}
    assert rows["DARNN+MRFs"][2] == "56.21 (constant 'not up')"  # best accuracy, not bold
    assert rows["MMPL"][2] == "54.00 (constant 'up')"  # 99.5 % up counts as constant
    assert rows["DARNN"][2] == "53.00"  # the best non-constant row does not beat 56.21 majority
    assert rows["majority class ('not up')"][2] == "56.21"
    assert "**" not in " ".join(rows["DARNN+MRFs"]) + " ".join(rows["MMPL"])
    assert rows["DARNN"][5] == "**55.00**"  # F1: beats the majority's 0 and is the best
    assert "constant: the model answers that class for at least 99 %" in text
    pooled = format_runs_table(
        read_runs([*runs, _run(tmp_path / "d", "darnn-mrf", data, 1, 0.60, up_rate=0.4379)]),
        "csv",
    )
    assert 'Market,"DARNN+MRFs","synth",accuracy,58.1050,2.6799,2,1,false' in pooled.splitlines()


def test_a_row_that_only_ties_the_majority_row_is_not_bold(tmp_path):
    data = "/x/synth/bars.parquet"
    runs = [_run(tmp_path / "a", "lstm", data, 0, 0.55, up_rate=0.45)]
    rows = _rows(format_runs_table(read_runs(runs)))
    assert rows[1][2] == "55.00"  # ties the majority's 55.00: not bold
    assert rows[1][3] == "**60.00**"  # precision 60 against the majority's 0


def _checkpoint(folder, epoch, partial=None):
    import torch

    torch.save({"epoch": epoch, "partial": partial}, folder / "checkpoint.pt")


def test_unfinished_runs_go_below_the_table(tmp_path):
    """A run stopped in epoch 1 at batch 104 of 281 came out as a bold row."""
    import os

    data = "/x/synth/bars.parquet"
    done = _run(tmp_path / "done", "lstm", data, 0, 0.56)
    _checkpoint(done, 5)
    os.utime(done / "metrics.json")  # written after the last checkpoint, as training does
    stopped = _run(tmp_path / "stopped", "darnn", data, 0, 0.70)  # metrics.json of evaluate
    _checkpoint(stopped, 0, {"batch": 104, "n_batches": 281})
    short = _run(tmp_path / "short", "alstm", data, 0, 0.71)  # resumed for more epochs
    _checkpoint(short, 3)
    stale = _run(tmp_path / "stale", "mmpl", data, 0, 0.72)
    _checkpoint(stale, 5)
    os.utime(stale / "metrics.json", ns=(0, 0))  # older than the checkpoint
    started = _run(tmp_path / "started", "lstm", data, 1, 0.9)
    (started / "metrics.json").unlink()
    text = format_runs_table(read_runs([done, stopped, short, stale, started]))
    assert [row[1] for row in _rows(text)] == ["majority class ('not up')", "LSTM"]
    assert _rows(text)[1][2] == "**56.00**"
    notes = text.split("\n\n", 1)[1].splitlines()
    assert notes == [
        "not in the table, training not finished (4):",
        f"  {stopped}: stopped in epoch 1 of 5, batch 104 of 281",
        f"  {short}: 3 of 5 epochs done",
        f"  {stale}: metrics.json is older than checkpoint.pt (resumed, not finished)",
        f"  {started}: no metrics.json and no checkpoint.pt",
    ]
    only = format_runs_table(read_runs([stopped]))
    assert only.splitlines()[0] == "no finished run to tabulate"


def test_a_finished_run_lacking_a_metric_is_named(tmp_path):
    run = _run(tmp_path / "a", "lstm", "/x/synth/bars.parquet", 0, 0.6)
    metrics = json.loads((run / "metrics.json").read_text())
    del metrics["f1"]
    (run / "metrics.json").write_text(json.dumps(metrics))
    with pytest.raises(DataError, match=r"a/metrics\.json: the test metrics lack 'f1'"):
        read_runs([run])
