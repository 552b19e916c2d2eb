"""Named streams of pre-drawn rollout noise: kinds, order of the draws, rows per step."""

import numpy as np
import pytest
import torch

from seqpgm.rl.algos import PPO
from seqpgm.rl.algos._noise import NoiseStream, RolloutNoise
from tests.rl.chain import CHAIN


def test_streams_are_drawn_in_the_order_named():
    streams = {
        "termination": NoiseStream("uniform", ()),
        "skill": NoiseStream("gumbel", (4,)),
        "action": NoiseStream("normal", (2,)),
    }
    generator = torch.Generator().manual_seed(11)
    replay = torch.Generator()
    replay.set_state(generator.get_state())
    noise = RolloutNoise(streams, 5, 3, generator)
    uniform = torch.rand((5, 3), generator=replay)
    gumbel = -torch.log(-torch.log(torch.rand((5, 3, 4), generator=replay)))
    normal = torch.randn((5, 3, 2), generator=replay)
    np.testing.assert_array_equal(noise.arrays["termination"], uniform.numpy())
    np.testing.assert_array_equal(noise.arrays["skill"], gumbel.numpy())
    np.testing.assert_array_equal(noise.arrays["action"], normal.numpy())
    assert torch.equal(generator.get_state(), replay.get_state())
    assert all(a.dtype == np.float32 for a in noise.arrays.values())
    assert np.all((noise.arrays["termination"] >= 0) & (noise.arrays["termination"] < 1))
    # another order gives other numbers to each name
    swapped = RolloutNoise(dict(reversed(streams.items())), 5, 3, torch.Generator().manual_seed(11))
    assert not np.array_equal(swapped.arrays["action"], noise.arrays["action"])


def test_step_hands_each_name_its_row():
    noise = RolloutNoise(
        {"a": NoiseStream("normal", (2,)), "b": NoiseStream("uniform", ())},
        4,
        2,
        torch.Generator().manual_seed(0),
    )
    for t in range(4):
        rows = noise.step(t)
        assert list(rows) == ["a", "b"]
        np.testing.assert_array_equal(rows["a"], noise.arrays["a"][t])
        np.testing.assert_array_equal(rows["b"], noise.arrays["b"][t])
        assert rows["a"].shape == (2, 2) and rows["b"].shape == (2,)


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="noise kind"):
        NoiseStream("poisson", (1,))


def test_ppo_draws_only_action_normals():
    agent = PPO(CHAIN, seed=0, rollout_length=4, epochs=1, minibatch_size=4)
    try:
        assert agent._noise_streams() == {"action": NoiseStream("normal", (1,))}
    finally:
        agent.close()
