"""The end-to-end stage of the MRF models (eq. 5.1): the hinge, its gradient, the runs."""

import itertools
import json
import signal

import numpy as np
import pandas as pd
import pytest
import torch

import seqpgm.market.end_to_end as e2e
from seqpgm.errors import ConfigError, DataError, InputError, InterruptedRunError
from seqpgm.market.data import load_bars, make_dataset, make_panel, read_sectors
from seqpgm.market.end_to_end import UnaryMap, end_to_end, structured_hinge
from seqpgm.market.mrf_head import sector_assignment, sector_batch
from seqpgm.market.training import TrainConfig, _Windows, evaluate, load_run, train
from seqpgm.mrf.envelope import LowerLinearEnvelope
from seqpgm.mrf.separable import SeparableBatch
from tests.market import QUIET, write_bars

SMALL = {
    "model": "darnn-mrf", "epochs": 1, "lag": 10, "hidden": 4, "batch_size": 256,
    "mrf_lines": 4, "mrf_c": 10.0,
}  # fmt: skip
ENVELOPE = LowerLinearEnvelope([-3.0, -1.0, 0.5], [0.0, -0.8, -1.9])


def _batch():
    """Two MRFs: cliques of 3 and 2 nodes in the first, one of 4 nodes in the second."""
    clique = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])
    weights = np.array([0.5, 0.2, 0.3, 1.0, 3.0, 0.1, 0.4, 0.4, 0.1])
    return SeparableBatch(clique, weights, example=np.array([0, 0, 1]))


def _brute_force_hinge(d, truth, batch, envelope):
    """max over every labelling ŷ of each MRF of Δ(y, ŷ) + E(y) − E(ŷ), by enumeration."""
    out = np.empty(batch.n_examples)
    for n in range(batch.n_examples):
        nodes = np.flatnonzero(batch.node_example == n)

        def energy(y, nodes=nodes):
            full = np.zeros(batch.n_nodes)
            full[nodes] = y
            values = np.bincount(batch.clique, weights=batch.weights * full)
            cliques = np.unique(batch.clique[nodes])
            psi = np.min(values[cliques, None] * envelope.a + envelope.b, axis=1)
            return float(d[nodes] @ y + psi.sum())

        y = truth[nodes].astype(float)
        best = -np.inf
        for labels in itertools.product((0.0, 1.0), repeat=nodes.size):
            guess = np.array(labels)
            loss = np.mean(guess != y)
            best = max(best, loss + energy(y) - energy(guess))
        out[n] = best
    return out


@pytest.mark.parametrize("seed", range(6))
def test_the_hinge_is_the_exact_loss_augmented_maximum(seed):
    rng = np.random.default_rng(seed)
    batch = _batch()
    d = rng.normal(0.0, 1.0, batch.n_nodes)
    truth = rng.integers(0, 2, batch.n_nodes)
    hinge = structured_hinge(torch.from_numpy(d), truth, batch, ENVELOPE).numpy()
    np.testing.assert_allclose(hinge, _brute_force_hinge(d, truth, batch, ENVELOPE), atol=1e-12)
    assert np.all(hinge >= -1e-12)


def test_the_gradient_is_eq_5_1_truth_minus_augmented_map():
    """∂hinge/∂v = Σ_i (y_i − ŷ_i) φ_i (eq. 5.1), checked against the energies themselves."""
    rng = np.random.default_rng(7)
    batch = _batch()
    features = torch.from_numpy(rng.normal(0.0, 1.0, (batch.n_nodes, 3)))
    v = torch.tensor([0.4, -0.2, 0.9], dtype=torch.float64, requires_grad=True)
    truth = np.array([1, 0, 1, 1, 0, 0, 1, 1, 0])
    hinge = structured_hinge(features @ v, truth, batch, ENVELOPE)
    hinge.sum().backward()
    d = (features @ v).detach().numpy()
    sizes = batch.example_sizes[batch.node_example]
    augmented = e2e.separable_map(d - (1 - 2 * truth) / sizes, batch, ENVELOPE).labels
    expected = ((truth - augmented)[:, None] * features.numpy()).sum(axis=0)
    np.testing.assert_allclose(v.grad.numpy(), expected, atol=1e-12)
    assert np.any(truth != augmented)  # a case where the gradient is not zero


def test_a_confident_correct_labelling_has_no_hinge_and_no_gradient():
    batch = _batch()
    truth = np.array([1, 1, 1, 0, 0, 1, 1, 1, 1])
    d = torch.from_numpy(np.where(truth == 1, -50.0, 50.0)).requires_grad_()
    hinge = structured_hinge(d, truth, batch, ENVELOPE)
    np.testing.assert_allclose(hinge.detach().numpy(), 0.0, atol=1e-12)
    hinge.sum().backward()
    assert torch.count_nonzero(d.grad) == 0


def test_the_hinge_checks_its_inputs():
    batch = _batch()
    with pytest.raises(InputError, match=r"unary_diff must have shape \(9,\)"):
        structured_hinge(torch.zeros(8, dtype=torch.float64), np.zeros(9), batch, ENVELOPE)
    with pytest.raises(InputError, match="labels must hold only 0 and 1"):
        structured_hinge(torch.zeros(9, dtype=torch.float64), np.full(9, 2), batch, ENVELOPE)


# -- runs ------------------------------------------------------------------------------------
def _config(market, **overrides):
    values = {"data": str(market / "bars.parquet"), "sectors": str(market / "sectors.csv")}
    return TrainConfig(**{**values, **SMALL, **overrides})


@pytest.fixture(scope="module")
def e2e_run(market, tmp_path_factory):
    run = tmp_path_factory.mktemp("e2e") / "run"
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        metrics = train(_config(market, e2e_epochs=3, e2e_lr=3e-3), run, **QUIET)
    finally:
        torch.set_num_threads(before)
    return run, metrics


def test_the_stage_reports_with_and_without_it(e2e_run, market, tmp_path):
    run, metrics = e2e_run
    assert (run / "e2e.pt").is_file()
    head = json.loads((run / "mrf_head.json").read_text())
    saved = head["end_to_end"]
    assert (saved["epochs"], saved["lr"], saved["fit_split"]) == (3, 3e-3, "train")
    scores = [saved["start_score"]] + [row["score"] for row in saved["history"]]
    assert saved["epoch_kept"] == int(np.argmax(scores))  # the first of the best
    assert metrics["mrf"]["end_to_end"]["epoch_kept"] == saved["epoch_kept"]
    same_map = saved["unary_map"]["weights"] == head["unary_map"]["weights"]
    assert same_map == (saved["epoch_kept"] == 0)
    frame = pd.read_parquet(run / "predictions.parquet")
    truth = frame["label"].to_numpy()
    for column, key in (("pred_mrf", None), ("pred_two_stage", "without_e2e")):
        accuracy = float(np.mean(frame[column].to_numpy() == truth))
        assert accuracy == pytest.approx((metrics[key] if key else metrics)["accuracy"])
    gain = metrics["e2e_gain"]["accuracy"]
    assert gain == pytest.approx(metrics["accuracy"] - metrics["without_e2e"]["accuracy"])
    # stage 1 alone is the network before the end-to-end stage (its logits)
    alone = float(np.mean(frame["pred"].to_numpy() == truth))
    assert alone == pytest.approx(metrics["without_mrf"]["accuracy"])
    # the two-stage labels are those of a run without the stage
    plain = tmp_path / "plain"
    before = train(_config(market, e2e_epochs=0), plain, **QUIET)
    assert not (plain / "e2e.pt").exists() and "without_e2e" not in before
    np.testing.assert_array_equal(
        pd.read_parquet(plain / "predictions.parquet")["pred_mrf"], frame["pred_two_stage"]
    )
    assert before["accuracy"] == pytest.approx(metrics["without_e2e"]["accuracy"])
    # the start's score is the two-stage model's MAP accuracy on the validation days
    val = evaluate(plain, split="val", out=tmp_path / "val", echo=lambda line: None)
    assert saved["start_score"] == pytest.approx(val["accuracy"])


def test_the_stage_lowers_the_objective_and_trains_the_network(market):
    """From a linear network and a zero map, the training days' mean hinge falls, and every
    weight of the network moves: the sub-gradient reaches it through the logits."""
    dataset, codes, weights, panel, samples, x, model = _linear_case(market)
    cliques = sector_batch(panel.mask, codes, weights)
    envelope = LowerLinearEnvelope([-1.0, 0.0, 1.0], [0.0, -0.3, -1.0])

    def objective(model, unary_map):
        with torch.no_grad():
            d = unary_map(model(x).double().numpy())
        hinge = structured_hinge(torch.from_numpy(d), dataset.binary[samples], cliques.batch,
                                 envelope)  # fmt: skip
        return float(hinge.mean())

    start = [p.detach().clone() for p in model.parameters()]
    zero = UnaryMap(np.zeros(3), 0.0)
    before = objective(model, zero)
    settings = {"lr": 1e-2, "C": 1000.0, "grad_clip": 5.0, "batch_size": 256, "seed": 0}
    result = end_to_end(model, zero, envelope, dataset, codes, weights, epochs=6, **settings,
                        echo=lambda line: None)  # fmt: skip
    after = objective(model, result.unary_map)
    assert after < 0.985 * before, (before, after)
    assert [row["epoch"] for row in result.history] == list(range(1, 7))
    for old, new in zip(start, model.parameters(), strict=True):
        assert not torch.equal(old, new.detach())
    assert np.any(result.unary_map.weights != 0.0)
    assert result.epoch_kept == 6  # no validation: the last epoch is the model


def _linear_case(market):
    """The training days' windows, their cliques, and a linear network on them."""
    dataset = make_dataset(load_bars(market / "bars.parquet"), "market", lag=10,
                           test_fraction=0.2, val_fraction=0.1)  # fmt: skip
    names, weights = sector_assignment(read_sectors(market / "sectors.csv"), dataset.symbols)
    codes = np.array([sorted(set(names)).index(n) for n in names])
    panel = make_panel(dataset, "train")
    samples = panel.sample[panel.mask]
    x, _ = _Windows(dataset, dataset.label3).batch(torch.from_numpy(samples))
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(x.shape[1] * x.shape[2], 3))
    return dataset, codes, weights, panel, samples, x, model


def test_the_logged_hinge_is_the_training_days_mean_hinge_of_the_map_as_evaluated(market):
    """With a zero step size nothing moves, so the epoch's logged mean hinge must equal the
    mean hinge of the start map applied as ``UnaryMap`` applies it (intercept added) over
    every training step: a sign of the intercept or a lost step in the mean shows here."""
    dataset, codes, weights, panel, samples, x, model = _linear_case(market)
    start = UnaryMap(np.array([0.4, -0.3, 0.2]), 0.7)
    with torch.no_grad():
        d = start(model(x).double().numpy())
    cliques = sector_batch(panel.mask, codes, weights)
    expected = structured_hinge(torch.from_numpy(d), dataset.binary[samples], cliques.batch,
                                ENVELOPE)  # fmt: skip
    settings = {"lr": 0.0, "C": 1000.0, "grad_clip": 5.0, "batch_size": 64, "seed": 0}
    result = end_to_end(model, start, ENVELOPE, dataset, codes, weights, epochs=1, **settings,
                        echo=lambda line: None)  # fmt: skip
    assert result.history[0]["hinge"] == pytest.approx(float(expected.mean()), rel=1e-9)
    assert result.unary_map.intercept == 0.7


def test_the_map_penalty_pulls_the_map_towards_zero(market):
    """Eq. 4.34's ‖v‖² / (2C), with C small, outweighs the hinge: every weight of the map and
    its intercept shrink (a penalty subtracted, or the intercept's square subtracted, grows
    them)."""
    dataset, codes, weights, _, _, _, model = _linear_case(market)
    start = UnaryMap(np.array([2.0, -2.0, 1.5]), -1.5)
    settings = {"lr": 1e-2, "C": 1e-3, "grad_clip": 1e9, "batch_size": 256, "seed": 0}
    result = end_to_end(model, start, ENVELOPE, dataset, codes, weights, epochs=1, **settings,
                        echo=lambda line: None)  # fmt: skip
    assert np.all(np.abs(result.unary_map.weights) < np.abs(start.weights) - 0.05)
    assert abs(result.unary_map.intercept) < abs(start.intercept) - 0.05


def _selection_case(market, scores):
    """end_to_end with a validate that records the network and returns the given scores."""
    dataset = make_dataset(load_bars(market / "bars.parquet"), "market", lag=10,
                           test_fraction=0.2, val_fraction=0.1)  # fmt: skip
    names, weights = sector_assignment(read_sectors(market / "sectors.csv"), dataset.symbols)
    codes = np.array([sorted(set(names)).index(n) for n in names])
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(10 * 6, 3))
    seen = []

    def validate(network, unary_map):
        assert not network.training
        seen.append(({k: v.clone() for k, v in network.state_dict().items()}, unary_map))
        return scores[len(seen) - 1]

    settings = {"lr": 1e-2, "C": 1000.0, "grad_clip": 5.0, "batch_size": 256, "seed": 0}
    result = end_to_end(model, UnaryMap(np.zeros(3), 0.0), ENVELOPE, dataset, codes, weights,
                        epochs=len(scores) - 1, validate=validate, **settings,
                        echo=lambda line: None)  # fmt: skip
    return model, result, seen


@pytest.mark.parametrize(("scores", "kept"), [([0.5, 0.6, 0.55], 1), ([0.5, 0.5, 0.4], 0),
                                              ([0.1, 0.2, 0.3], 2)])  # fmt: skip
def test_the_epoch_kept_is_the_best_validated_one(market, scores, kept):
    model, result, seen = _selection_case(market, scores)
    assert result.epoch_kept == kept and result.start_score == scores[0]
    assert [row["score"] for row in result.history] == scores[1:]
    state, unary_map = seen[kept]
    for key, value in model.state_dict().items():
        assert torch.equal(value, state[key]), key
    np.testing.assert_array_equal(result.unary_map.weights, unary_map.weights)
    assert result.unary_map.intercept == unary_map.intercept


def test_evaluate_rebuilds_the_tuned_model(e2e_run):
    run, metrics = e2e_run
    loaded = load_run(run)
    assert loaded.end_to_end
    tuned = torch.load(run / "e2e.pt", weights_only=True)["model"]
    for key, value in loaded.model.state_dict().items():
        assert torch.equal(value, tuned[key]), key
    out = run.parent / "eval"
    again = evaluate(run, out=out, echo=lambda line: None)
    np.testing.assert_array_equal(
        pd.read_parquet(out / "predictions.parquet")["pred_mrf"],
        pd.read_parquet(run / "predictions.parquet")["pred_mrf"],
    )
    assert again["accuracy"] == metrics["accuracy"]


def _perturbed_test_days(market, run, path):
    frame = pd.read_parquet(market / "bars.parquet")
    first = json.loads((run / "config.json").read_text())["data"]["days"]["test"][0]
    later = frame["timestamp"].dt.normalize() >= pd.Timestamp(first)
    rng = np.random.default_rng(5)
    factor = rng.uniform(0.8, 1.25, int(later.sum()))
    for column in ("open", "high", "low", "close"):
        frame.loc[later, column] = frame.loc[later, column].to_numpy() * factor
    return write_bars(frame, path)


def test_the_stage_never_sees_the_test_days(e2e_run, market, tmp_path):
    run, _ = e2e_run
    data = _perturbed_test_days(market, run, tmp_path / "bars.parquet")
    other = tmp_path / "run"
    train(_config(market, data=str(data), e2e_epochs=3, e2e_lr=3e-3), other, **QUIET)
    ours, theirs = (torch.load(r / "e2e.pt", weights_only=True)["model"] for r in (run, other))
    for key in ours:
        assert torch.equal(ours[key], theirs[key]), key
    maps = [json.loads((r / "mrf_head.json").read_text())["end_to_end"]["unary_map"]
            for r in (run, other)]  # fmt: skip
    assert maps[0] == maps[1]


def test_a_run_stopped_in_the_stage_resumes_and_evaluate_refuses_it_meanwhile(
    market, tmp_path, monkeypatch
):
    run = tmp_path / "run"
    config = _config(market, e2e_epochs=1)
    calls = []
    real = e2e.structured_hinge

    def signalled(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            signal.raise_signal(signal.SIGTERM)
        return real(*args, **kwargs)

    monkeypatch.setattr(e2e, "structured_hinge", signalled)
    with pytest.raises(InterruptedRunError, match="end-to-end stage") as stopped:
        train(config, run, **QUIET)
    assert stopped.value.signal_number == signal.SIGTERM
    assert (run / "checkpoint.pt").is_file() and not (run / "e2e.pt").exists()
    with pytest.raises(DataError, match=r"holds no e2e\.pt"):
        evaluate(run, echo=lambda line: None)
    monkeypatch.undo()
    metrics = train(config, run, resume=True, **QUIET)
    assert "without_e2e" in metrics and (run / "e2e.pt").is_file()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"e2e_epochs": -1}, "e2e_epochs must be an integer ≥ 0"),
        ({"e2e_epochs": 1.5}, "e2e_epochs must be an integer ≥ 0"),
        ({"e2e_lr": 0.0}, "e2e_lr must be a number > 0"),
    ],
)
def test_bad_end_to_end_settings_are_config_errors(market, overrides, message):
    with pytest.raises(ConfigError, match=message):
        _config(market, **overrides)


def test_the_end_to_end_settings_belong_to_the_mrf_models(market):
    with pytest.raises(ConfigError, match="e2e_epochs applies to mmpl-mrf, darnn-mrf only"):
        TrainConfig(data=str(market / "bars.parquet"), model="darnn", e2e_epochs=2)
