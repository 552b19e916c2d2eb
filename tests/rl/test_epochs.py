"""The shared epochs × minibatches loop: order, count, gathering, averaging, and two calls per
update (as DAC's two augmented MDPs) drawing from one generator in sequence."""

import pytest
import torch

from seqpgm.rl.algos import PPO
from seqpgm.rl.algos._epochs import run_epochs
from tests.rl.chain import CHAIN


def _replay(generator: torch.Generator) -> torch.Generator:
    replay = torch.Generator()
    replay.set_state(generator.get_state())
    return replay


def _recording_step(seen):
    def step(minibatch):
        seen.append({name: value.clone() for name, value in minibatch.items()})
        rows = minibatch["row"]
        return torch.tensor([float(rows.numel()), float(rows.sum()), float(rows.max())])

    return step


def test_each_epoch_visits_every_row_once_in_the_generators_order():
    generator = torch.Generator().manual_seed(7)
    replay = _replay(generator)
    batch = {"row": torch.arange(10), "twice": 2.0 * torch.arange(10)}
    seen = []
    means = run_epochs(batch, 2, 4, generator, _recording_step(seen))
    assert [len(m["row"]) for m in seen] == [4, 4, 2, 4, 4, 2]
    orders = [torch.randperm(10, generator=replay) for _ in range(2)]
    assert torch.equal(torch.cat([m["row"] for m in seen[:3]]), orders[0])
    assert torch.equal(torch.cat([m["row"] for m in seen[3:]]), orders[1])
    assert orders[0].tolist() != orders[1].tolist()  # a new order per epoch
    for m in seen:  # every field gathered at the same rows
        torch.testing.assert_close(m["twice"], 2.0 * m["row"])
    # the mean over the 6 minibatches, not over rows: sizes (4+4+2)·2 / 6
    assert means.dtype == torch.float64
    expected_max = sum(float(m["row"].max()) for m in seen) / 6
    assert means.tolist() == pytest.approx([20 / 6, 2 * 45 / 6, expected_max], rel=1e-12)
    assert torch.equal(generator.get_state(), replay.get_state())  # nothing else drawn


def test_two_calls_consume_the_generator_in_sequence():
    """A high-MDP batch (10 rows, 2 epochs) then a low-MDP batch (7 rows, 3 epochs): the orders
    are those of one stream of 2 + 3 permutations, and each call averages its own steps."""
    generator = torch.Generator().manual_seed(3)
    replay = _replay(generator)
    high, low = [], []
    means_high = run_epochs({"row": torch.arange(10)}, 2, 5, generator, _recording_step(high))
    means_low = run_epochs({"row": 100 + torch.arange(7)}, 3, 5, generator, _recording_step(low))
    assert (len(high), len(low)) == (4, 6)
    expected = [torch.randperm(10, generator=replay) for _ in range(2)]
    expected += [100 + torch.randperm(7, generator=replay) for _ in range(3)]
    got = [torch.cat([m["row"] for m in high[i : i + 2]]) for i in (0, 2)]
    got += [torch.cat([m["row"] for m in low[i : i + 2]]) for i in (0, 2, 4)]
    for order, want in zip(got, expected, strict=True):
        assert torch.equal(order, want)
    assert torch.equal(generator.get_state(), replay.get_state())
    assert means_high[0].item() == 5.0 and means_low[0].item() == pytest.approx(7 / 2)
    assert means_low[1].item() == pytest.approx(3 * (7 * 100 + 21) / 6)


def test_no_minibatch_is_an_error():
    with pytest.raises(ValueError, match="at least one epoch"):
        run_epochs({"row": torch.arange(4)}, 0, 2, torch.Generator(), lambda m: torch.zeros(1))


def test_the_agents_loop_steps_on_a_loss_or_on_gradients_already_written():
    """A returned loss is back-propagated and stepped; None steps on the gradient the callable
    wrote itself (SA's hand-written path). One clipped Adam step per minibatch either way."""
    agent = PPO(CHAIN, seed=0, rollout_length=8, epochs=3, minibatch_size=3)
    batch = {"row": torch.arange(8)}
    try:
        before = agent._params.flat.detach().clone()

        def written(minibatch):
            agent._params.grads.fill_(1.0)  # the same sign everywhere: Adam moves every entry
            return None, torch.tensor([float(minibatch["row"].numel())])

        stats = agent._train_epochs(batch, written, ("rows",), epochs=1)
        assert stats == {"rows": pytest.approx(8 / 3)}
        state = agent.optimizer.state[agent._params.flat]
        assert int(state["step"]) == 3  # ⌈8 / 3⌉ minibatches, one epoch (the override)
        moved = agent._params.flat.detach() - before
        # each step ≈ −lr per entry (Adam with eps 1e-5 against a clipped gradient of ≈ 5e-3)
        torch.testing.assert_close(moved, torch.full_like(moved, -3 * 3e-4), rtol=5e-3, atol=0)

        target = agent.net.critic_head.bias

        def loss(minibatch):
            return (target - 1.0).pow(2).sum(), torch.tensor([1.0, 2.0])

        value = float(target.detach())
        stats = agent._train_epochs(batch, loss, ("one", "two"))
        assert stats == {"one": 1.0, "two": 2.0}
        assert int(state["step"]) == 3 + 3 * 3  # config.epochs = 3
        assert float(target.detach()) > value  # moved towards 1 by the loss's gradient
    finally:
        agent.close()
