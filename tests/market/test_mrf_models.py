"""The two-stage models (§5.6.1): darnn-mrf / mmpl-mrf runs, their split, stage 2, resume."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

import seqpgm.market.stage2 as stage2
import seqpgm.market.training as training
from seqpgm.errors import ConfigError, DataError, InterruptedRunError
from seqpgm.market.data import load_bars, make_dataset, read_sectors
from seqpgm.market.mrf_head import SectorMRFHead, sector_assignment
from seqpgm.market.training import TrainConfig, evaluate, load_run, predict_logits, train
from tests.market import QUIET, write_bars

# Stage 1 tiny and short: the tests are about what each stage sees, not about accuracy. The
# end-to-end stage is off here (its own tests are in test_end_to_end.py).
SMALL = {
    "epochs": 1, "lag": 10, "hidden": 4, "batch_size": 1024, "mrf_lines": 4, "mrf_c": 10.0,
    "e2e_epochs": 0,
}  # fmt: skip


def _config(market, **overrides):
    values = {
        "data": str(market / "bars.parquet"),
        "model": "darnn-mrf",
        "sectors": str(market / "sectors.csv"),
        **SMALL,
    }
    values.update(overrides)
    return TrainConfig(**values)


@pytest.fixture(scope="module")
def mrf_run(market, tmp_path_factory):
    """One trained darnn-mrf run; on one thread like the tests' runs (bit-equal weights)."""
    run = tmp_path_factory.mktemp("mrf") / "run"
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # module fixtures are set up before the autouse _one_thread
    try:
        metrics = train(_config(market), run, **QUIET)
    finally:
        torch.set_num_threads(before)
    return run, metrics


def _dataset(config):
    return make_dataset(
        load_bars(config.data), config.features, lag=config.lag,
        test_fraction=config.test_fraction, val_fraction=config.val_fraction,
    )  # fmt: skip


def test_mrf_defaults_split_80_10_10_and_are_reported(mrf_run):
    run, metrics = mrf_run
    saved = json.loads((run / "config.json").read_text())
    config = saved["config"]
    assert (config["val_fraction"], config["test_fraction"]) == (0.1, 0.2)
    assert (config["mrf_lines"], config["mrf_c"], config["mrf_envelopes"]) == (4, 10.0, "shared")
    days = saved["data"]["days"]
    assert (days["train"][2], days["val"][2], days["test"][2]) == (3, 1, 1)  # of 5 days
    report = metrics["mrf"]
    assert (report["lines"], report["C"], report["envelope_sharing"]) == (4, 10.0, "shared")
    assert report["fit_split"] == "val" and report["fit_days"] == days["val"]
    assert {"envelope.png", "mrf_head.json"} <= {p.name for p in run.iterdir()}


def test_metrics_with_and_without_the_mrf_come_from_the_predictions(mrf_run):
    run, metrics = mrf_run
    predictions = pd.read_parquet(run / "predictions.parquet")
    label = predictions["label"].to_numpy()
    assert metrics["accuracy"] == pytest.approx(np.mean(predictions["pred_mrf"] == label))
    without = metrics["without_mrf"]
    assert without["accuracy"] == pytest.approx(np.mean(predictions["pred"] == label))
    for key in ("accuracy", "precision", "recall", "f1"):
        assert metrics["mrf_gain"][key] == pytest.approx(metrics[key] - without[key])
    assert metrics["model"] == "darnn-mrf"
    assert sum(m["n"] for m in metrics["per_symbol"].values()) == len(predictions)


def _perturb_from(frame, first_day, seed=3):
    """Other, still valid, prices and volumes on ``first_day`` and every later day."""
    frame = frame.copy()
    later = frame["timestamp"].dt.normalize() >= pd.Timestamp(first_day)
    rng = np.random.default_rng(seed)
    factor = rng.uniform(0.8, 1.25, int(later.sum()))
    for column in ("open", "high", "low", "close"):
        frame.loc[later, column] = frame.loc[later, column].to_numpy() * factor
    frame.loc[later, "volume"] = frame.loc[later, "volume"].to_numpy() * 2.0
    frame.loc[later, "amount"] = frame.loc[later, "amount"].to_numpy() * 2.0
    return frame


def _head(run):
    saved = json.loads((run / "mrf_head.json").read_text())
    return saved["unary_map"], saved["envelopes"]


def test_stage1_never_sees_validation_or_test_days_and_stage2_never_the_test_days(
    market, mrf_run, tmp_path
):
    """Look-ahead: new values on the validation and test days change no stage-1 weight;
    new values on the test days alone change nothing stage 2 learns either."""
    base_run, _ = mrf_run
    frame = pd.read_parquet(market / "bars.parquet")
    days = json.loads((base_run / "config.json").read_text())["data"]["days"]
    base = load_run(base_run).model.state_dict()
    for changed_from in ("val", "test"):
        data = write_bars(
            _perturb_from(frame, days[changed_from][0]), tmp_path / f"{changed_from}.parquet"
        )
        run = tmp_path / f"run-{changed_from}"
        train(_config(market, data=str(data)), run, **QUIET)
        weights = load_run(run).model.state_dict()
        for key in base:
            assert np.array_equal(weights[key].numpy(), base[key].numpy()), (changed_from, key)
        if changed_from == "test":
            assert _head(run) == _head(base_run)
        else:  # stage 2 does learn from the validation days
            assert _head(run) != _head(base_run)


def test_stage2_is_fitted_on_the_validation_logits_only(market, tmp_path, monkeypatch):
    seen = []
    fit = SectorMRFHead.fit

    def spy(self, features, labels, sectors, index_weights=None, mask=None):
        seen.append((np.array(features), np.array(labels), np.array(mask)))
        return fit(self, features, labels, sectors, index_weights, mask)

    monkeypatch.setattr(SectorMRFHead, "fit", spy)
    config = _config(market)
    run = tmp_path / "run"
    train(config, run, **QUIET)
    assert len(seen) == 1
    features, labels, mask = seen[0]
    dataset = _dataset(config)
    val = dataset.indices("val")
    assert int(mask.sum()) == val.size  # one node per validation sample, nothing else
    logits = predict_logits(load_run(run).model, dataset, val)
    expected, expected_labels, expected_mask, _ = stage2.panel_arrays(dataset, "val", logits)
    np.testing.assert_array_equal(mask, expected_mask)
    np.testing.assert_allclose(features[mask], expected[mask], rtol=1e-6)
    np.testing.assert_array_equal(labels[mask], expected_labels[mask])
    assert np.isin(dataset.target_times(val).astype("datetime64[D]"),
                   dataset.days[dataset.day_split == 1].astype("datetime64[D]")).all()  # fmt: skip


def test_map_labels_are_those_of_the_head_and_of_evaluate(market, mrf_run):
    run, _ = mrf_run
    config = load_run(run).config
    model = load_run(run).model
    dataset = _dataset(config)
    sectors = read_sectors(config.sectors, dataset.symbols)
    names, weights = sector_assignment(sectors, dataset.symbols)
    val_features, val_labels, val_mask, _ = stage2.panel_arrays(
        dataset, "val", predict_logits(model, dataset, dataset.indices("val"))
    )
    head = SectorMRFHead(SectorMRFHead.default_learner(n_lines=4, C=10.0, random_state=config.seed))
    head.fit(val_features, val_labels, names, weights, val_mask)
    test_logits = predict_logits(model, dataset, dataset.indices("test"))
    features, _, mask, position = stage2.panel_arrays(dataset, "test", test_logits)
    expected = np.empty(position.size, dtype=np.int8)
    expected[position] = head.predict(features, mask)[mask]
    written = pd.read_parquet(run / "predictions.parquet")["pred_mrf"].to_numpy()
    np.testing.assert_array_equal(written, expected)
    # evaluate rebuilds the MAP from mrf_head.json: the same labels
    out = run.parent / "eval"
    metrics = evaluate(run, out=out, echo=lambda line: None)
    np.testing.assert_array_equal(
        pd.read_parquet(out / "predictions.parquet")["pred_mrf"], expected
    )
    assert metrics["accuracy"] == json.loads((run / "metrics.json").read_text())["accuracy"]


def test_a_resume_after_stage1_trains_nothing_again(market, tmp_path, monkeypatch):
    run = tmp_path / "run"
    config = _config(market)

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(stage2, "run_stage2", stopped)
    with pytest.raises(InterruptedRunError, match="--resume") as stopped:
        train(config, run, **QUIET)
    for flag in ("--model darnn-mrf", f"--sectors {market / 'sectors.csv'}", "--mrf-lines 4"):
        assert flag in str(stopped.value)
    assert (run / "checkpoint.pt").is_file() and not (run / "metrics.json").exists()
    monkeypatch.undo()

    def no_training(*args, **kwargs):
        raise AssertionError("stage 1 trained again")

    monkeypatch.setattr(training, "_train_epoch", no_training)
    metrics = train(config, run, resume=True, **QUIET)
    assert "without_mrf" in metrics and (run / "mrf_head.json").is_file()


def test_mmpl_mrf_runs_its_network_at_stage1(market, tmp_path):
    config = _config(market, model="mmpl-mrf", hidden_low=4)
    assert config.network == "mmpl" and config.is_multitask and config.dropout == 0.2
    metrics = train(config, tmp_path / "run", **QUIET)
    assert metrics["model"] == "mmpl-mrf" and "without_mrf" in metrics


def test_auto_sectors_run_writes_its_clusters(market, tmp_path):
    lines = []
    run = tmp_path / "run"
    train(_config(market, sectors="auto"), run, echo=lines.append, progress=False)
    clusters = pd.read_csv(run / "auto_sectors.csv")
    assert set(clusters.columns) == {"symbol", "sector", "weight"}
    assert len(clusters) == 6 and clusters["sector"].str.startswith("auto-").all()
    assert any(line.startswith("auto sectors:") for line in lines)
    assert json.loads((run / "metrics.json").read_text())["per_sector"].keys() == set(
        clusters["sector"]
    )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"val_fraction": 0.0}, "val_fraction must be > 0"),
        ({"sectors": None}, "needs sectors"),
        ({"mrf_envelopes": "both"}, "mrf_envelopes must be one of"),
        ({"mrf_lines": 0}, "mrf_lines must be a positive integer"),
        ({"n_sectors": 3}, "n_sectors applies to sectors='auto' only"),
        ({"model": "darnn"}, "mrf_lines applies to mmpl-mrf, darnn-mrf only"),
    ],
)
def test_bad_mrf_settings_are_config_errors(market, overrides, message):
    with pytest.raises(ConfigError, match=message):
        _config(market, **overrides)


def test_an_empty_validation_split_is_a_data_error(market):
    config = _config(market)
    dataset = make_dataset(load_bars(config.data), lag=10, val_fraction=0.0)
    sectors = read_sectors(config.sectors, dataset.symbols)
    with pytest.raises(DataError, match="the val split holds no samples"):
        stage2.fit_sector_mrf(dataset, np.zeros((0, 3)), sectors, SectorMRFHead())


def test_overlapping_sectors_are_refused_before_training(market, tmp_path):
    frame = pd.read_csv(market / "sectors.csv")
    both = pd.concat([frame, frame.assign(sector="ALL")], ignore_index=True)
    both.to_csv(tmp_path / "overlap.csv", index=False)
    with pytest.raises(DataError, match="several sectors"):
        train(_config(market, sectors=str(tmp_path / "overlap.csv")), tmp_path / "run", **QUIET)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("model", ["darnn-mrf", "darnn"])
def test_stage1_never_chooses_its_epoch_by_the_validation_days(
    market, tmp_path, monkeypatch, model
):
    """Stage 2 is fitted on the validation days: stage 1 must not also pick its epoch there.

    The validation accuracy is made best at epoch 1 of 3. DARNN alone keeps epoch 1 (the
    selection works); DARNN+MRFs keeps the last epoch, and stage 2 gets those weights.
    """
    scores = iter([0.9, 0.1, 0.2])
    monkeypatch.setattr(training, "_evaluate_split", lambda *args: (1.0, next(scores)))
    given = []
    original = stage2.run_stage2

    def spy(network, *args, **kwargs):
        given.append({k: v.clone() for k, v in network.state_dict().items()})
        return original(network, *args, **kwargs)

    monkeypatch.setattr(stage2, "run_stage2", spy)
    config = _config(market, epochs=3, val_fraction=0.2)
    if model == "darnn":  # the same network and epochs, without the MRF's settings
        config = TrainConfig(
            data=config.data, model="darnn", epochs=3, val_fraction=0.2, lag=config.lag,
            hidden=config.hidden, batch_size=config.batch_size,
        )  # fmt: skip
    metrics = train(config, tmp_path / "run", **QUIET)
    checkpoint = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    if model == "darnn":
        assert checkpoint["best_epoch"] == metrics["epoch_evaluated"] == 1
        return
    assert checkpoint["best"] is None and checkpoint["best_epoch"] is None
    assert metrics["epoch_evaluated"] == 3
    (weights,) = given
    for key, value in checkpoint["model"].items():  # the weights after epoch 3
        assert torch.equal(weights[key], value), key
