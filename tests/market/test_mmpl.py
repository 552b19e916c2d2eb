"""MMPL (§5.2.1, §5.6.1): the modules, their losses, the task sampler, one training step each."""

import math

import numpy as np
import pytest
import torch

from seqpgm.errors import ConfigError
from seqpgm.market.models import DARNN, MMPL, build_model
from seqpgm.market.multitask import (
    EpochPlan,
    TaskOptimizers,
    check_task_weights,
    epoch_plan,
    parse_task_weights,
    task_loss,
    task_probabilities,
    train_epoch,
)

F, CLOSE, LAG = 6, 3, 8


class _NeverStop:
    signal_number = None


def _model(name="mmpl", **options):
    torch.manual_seed(0)
    return build_model(name, F, CLOSE, LAG, 3, hidden=8, hidden_low=4, **options)


def _batch(n=16, seed=0):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(n, LAG, F, generator=generator)
    labels = torch.randint(0, 3, (n,), generator=generator)
    targets = torch.randn(n, 2, generator=generator)
    return x, labels, targets


def test_shapes_defaults_and_ablations():
    model = build_model("mmpl", F, CLOSE, 20, 3)
    assert set(model.low) == {"trend", "volat"} and model.tasks == ("trend", "volat", "multi")
    for module in model.low.values():
        assert module.encoder.cell.hidden_size == 32 and module.decoder.v_y.out_features == 1
    assert model.multi.encoder.cell.hidden_size == 128
    # DARNN_multi's driving series: the 5 raw ones and both modules' 32-wide contexts
    assert model.multi.driving.numel() == (F - 1) + 2 * 32
    for module in (*model.low.values(), model.multi):
        assert module.dropout.p == 0.2
    x = torch.randn(3, 20, F)
    assert model(x).shape == (3, 3) and model.regress(x, "volat").shape == (3,)
    assert model.multi_input(x).shape == (3, 20, F + 64)
    for name, low in (("trend+multi", "trend"), ("volat+multi", "volat")):
        ablation = build_model(name, F, CLOSE, 20, 3)
        assert tuple(ablation.low) == (low,) and ablation.tasks == (low, "multi")
        assert ablation.multi.driving.numel() == (F - 1) + 32
    with pytest.raises(ConfigError, match="hidden_low applies"):
        build_model("darnn", F, CLOSE, 20, 3, hidden_low=4)
    with pytest.raises(ValueError, match="low_tasks"):
        MMPL(F, CLOSE, 20, 3, low_tasks=("trend", "trend"))


def test_context_vectors_are_the_attention_weighted_encoder_states_per_step():
    torch.manual_seed(0)
    darnn = DARNN(F, CLOSE, LAG, 1, hidden=4).eval()
    x = torch.randn(5, LAG, F)
    result = darnn.run(x)
    h, _ = darnn.encoder(x.index_select(2, darnn.driving))
    assert result.context.shape == (5, LAG, 4)
    torch.testing.assert_close(result.context, torch.bmm(result.beta, h))
    torch.testing.assert_close(darnn(x), result.output)  # forward is the pass's output


def test_multi_reads_the_raw_series_and_each_low_context():
    model = _model().eval()
    x, _, _ = _batch()
    inputs = model.multi_input(x)
    torch.testing.assert_close(inputs[:, :, :F], x)
    torch.testing.assert_close(inputs[:, :, F : F + 4], model.low["trend"].run(x).context)
    torch.testing.assert_close(inputs[:, :, F + 4 :], model.low["volat"].run(x).context)
    before = model(x)
    with torch.no_grad():
        model.low["volat"].encoder.cell.weight_ih.add_(0.5)
    assert not torch.allclose(model(x), before)
    # logits, not probabilities
    assert not torch.allclose(before.exp().sum(1), torch.ones(len(x)))


@pytest.mark.parametrize("task", ["trend", "volat", "multi"])
def test_each_loss_reaches_exactly_its_task_parameters(task):
    model = _model().train()
    x, labels, targets = _batch()
    loss, _ = task_loss(model, task, x, labels, targets)
    loss.backward()
    reached = {id(p) for p in model.parameters() if p.grad is not None and p.grad.abs().sum() > 0}
    assert reached == {id(p) for p in model.task_parameters(task)}
    if task == "multi":  # through the contexts into the low-level encoders, not their heads
        assert all(p.grad is not None for p in model.low["trend"].encoder.parameters())
        assert model.low["trend"].decoder.v_y.weight.grad is None


def test_the_loss_of_each_task():
    model = _model().eval()
    x, labels, targets = _batch()
    trend, _ = task_loss(model, "trend", x, labels, targets)
    volat, _ = task_loss(model, "volat", x, labels, targets)
    multi, logits = task_loss(model, "multi", x, labels, targets)
    with torch.no_grad():
        own_trend = model.low["trend"](x)[:, 0]
        own_volat = model.low["volat"](x)[:, 0]
        torch.testing.assert_close(trend, ((own_trend - targets[:, 0]) ** 2).mean())
        torch.testing.assert_close(volat, ((own_volat - targets[:, 1]) ** 2).mean())
        torch.testing.assert_close(multi, torch.nn.functional.cross_entropy(model(x), labels))
        torch.testing.assert_close(logits, model(x))


@pytest.mark.parametrize("task", ["trend", "volat", "multi"])
def test_dropout_before_every_lstm_in_training_only(task):
    model = _model()
    x, labels, targets = _batch()
    model.train()
    first, second = (task_loss(model, task, x, labels, targets)[0] for _ in range(2))
    assert not torch.equal(first, second)
    model.eval()
    first, second = (task_loss(model, task, x, labels, targets)[0] for _ in range(2))
    assert torch.equal(first, second)


@pytest.mark.parametrize(
    ("model", "weights", "expected"),
    [
        ("mmpl", None, {"trend": 0.25, "volat": 0.25, "multi": 0.5}),
        ("mmpl", (1.0, 3.0, 6.0), {"trend": 0.1, "volat": 0.3, "multi": 0.6}),
        ("trend+multi", None, {"trend": 1 / 3, "multi": 2 / 3}),
        ("volat+multi", (0.0, 0.25, 0.5), {"volat": 1 / 3, "multi": 2 / 3}),
    ],
)
def test_task_sampling_frequencies(model, weights, expected):
    probabilities = task_probabilities(check_task_weights(weights, model), model)
    assert probabilities == pytest.approx(expected)
    n_train, batch_size = 40_000, 2
    plan = epoch_plan(
        torch.arange(n_train), batch_size, probabilities, torch.Generator().manual_seed(0)
    )
    # as many steps as make the classifier see each training sample once, on average
    assert len(plan) == round(n_train / batch_size / expected["multi"])
    counts = torch.bincount(plan.task_of_step, minlength=len(plan.tasks)).numpy()
    for task, count in zip(plan.tasks, counts, strict=True):
        p = expected[task]
        assert abs(count / len(plan) - p) < 4 * math.sqrt(p * (1 - p) / len(plan)), task


def test_each_task_takes_its_batches_from_its_own_permutation():
    train_idx = torch.arange(100, 150)
    probabilities = {"trend": 0.25, "volat": 0.25, "multi": 0.5}
    plan = epoch_plan(train_idx, 5, probabilities, torch.Generator().manual_seed(3))
    again = epoch_plan(train_idx, 5, probabilities, torch.Generator().manual_seed(3))
    assert torch.equal(plan.task_of_step, again.task_of_step)
    for task in plan.tasks:
        steps = [i for i in range(len(plan)) if plan.tasks[int(plan.task_of_step[i])] == task]
        drawn = torch.cat([plan.step(i)[1] for i in steps])
        assert all(plan.step(i)[0] == task for i in steps)
        assert all(plan.step(i)[1].numel() == 5 for i in steps)
        first_pass = drawn[: min(drawn.numel(), 50)]
        assert first_pass.unique().numel() == first_pass.numel()  # no sample twice in a pass
        assert set(drawn.tolist()) <= set(train_idx.tolist())


@pytest.mark.parametrize(
    ("weights", "model", "message"),
    [
        ((0.25, 0.25), "mmpl", "three numbers"),
        ("0.25,0.25,0.5", "mmpl", "three numbers"),
        ((0.25, -1.0, 0.5), "mmpl", "volat must be a finite number ≥ 0"),
        ((0.25, float("nan"), 0.5), "mmpl", "volat must be a finite number"),
        ((0.25, 0.0, 0.5), "mmpl", "mmpl trains volat, so its weight must be > 0"),
        ((0.25, 0.25, 0.0), "trend+multi", "trains multi"),
        ((0.0, 0.25, 0.5), "trend+multi", "trains trend"),
    ],
)
def test_bad_task_weights_are_config_errors(weights, model, message):
    with pytest.raises(ConfigError, match=message):
        check_task_weights(weights, model)


def test_task_weights_from_the_command_line():
    assert parse_task_weights("0.2, 0.3,0.5") == (0.2, 0.3, 0.5)
    for text in ("0.2,0.3", "a,b,c", ""):
        with pytest.raises(ConfigError, match="three comma-separated numbers"):
            parse_task_weights(text)


def _snapshot(model):
    return {name: p.detach().clone() for name, p in model.named_parameters()}


@pytest.mark.parametrize("task", ["trend", "volat", "multi"])
def test_a_step_of_one_task_moves_its_parameters_only_and_clips(task):
    model = _model()
    optimizers = TaskOptimizers(model, lr=1e-2)
    x, labels, targets = _batch(n=32)
    one_step = EpochPlan(
        model.tasks,
        torch.tensor([model.tasks.index(task)]),
        torch.tensor([0]),
        dict.fromkeys(model.tasks, torch.arange(32)),
        batch_size=32,
    )
    before = _snapshot(model)
    result = train_epoch(
        model, optimizers, lambda s: (x[s], labels[s]), targets, one_step, 1e-3, _NeverStop()
    )
    mine = {id(p) for p in model.task_parameters(task)}
    for name, p in model.named_parameters():
        assert (id(p) in mine) == (not torch.equal(p, before[name])), name
    grads = [p.grad.norm() for p in optimizers.parameters[task] if p.grad is not None]
    norm = torch.linalg.vector_norm(torch.stack(grads))
    assert norm <= 1e-3 * (1 + 1e-4)  # clipped at grad_clip before the step
    assert result.extra[f"steps_{task}"] == 1


def test_one_optimiser_per_task_and_its_state_round_trips():
    model = _model()
    optimizers = TaskOptimizers(model, lr=1e-3)
    assert set(optimizers.optimizers) == {"trend", "volat", "multi"}
    for task, optimizer in optimizers.optimizers.items():
        params = [p for group in optimizer.param_groups for p in group["params"]]
        assert {id(p) for p in params} == {id(p) for p in model.task_parameters(task)}
    other = TaskOptimizers(_model("trend+multi"), lr=1e-3)
    with pytest.raises(KeyError, match="optimiser states"):
        other.load_state_dict(optimizers.state_dict())
    optimizers.load_state_dict(optimizers.state_dict())
    assert np.isclose(optimizers["multi"].param_groups[0]["lr"], 1e-3)
