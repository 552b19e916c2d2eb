"""Short learning tests of the option baselines (kept apart from the unit tests that mutation
testing runs)."""

import numpy as np
import pytest

from seqpgm.rl.algos import AHP, DAC, PPOC, OptionCritic


@pytest.mark.parametrize(
    ("cls", "threshold"),
    [(PPOC, 150), (AHP, 150), (DAC, 150), (OptionCritic, 20)],
    ids=["ppoc", "ahp", "dac", "oc"],
)
def test_return_rises_on_inverted_pendulum(cls, threshold):
    """InvertedPendulum-v5, 30 720 steps (13-23 s each here): a random policy balances ≈ 8
    steps. Measured with seeds 0 / 1: PPOC 641 / 725, AHP 410 / 427, DAC 465 / 486, OC 184 / 83
    (OC's 5-step A2C learns slowest, as in the thesis' tables)."""
    agent = cls("InvertedPendulum-v5", seed=0).learn(30_720)
    assert len(agent.recent_returns) == 20
    assert np.mean(agent.recent_returns) > threshold
