"""RunningNormalizer: merged statistics, normalisation, clipping, state."""

import numpy as np
import pytest
import torch

from seqpgm.rl.normalize import RunningNormalizer

PRIOR = 1e-4  # the initial count: a pseudo-sample of mean 0 and variance 1


def _batches(seed=0):
    rng = np.random.default_rng(seed)
    scale = np.array([1.0, 10.0, 0.1])
    offset = np.array([5.0, -3.0, 0.0])
    return [rng.normal(size=(n, 3)) * scale + offset for n in (1, 7, 64, 2, 129)]


def test_statistics_are_those_of_all_batches_merged():
    normalizer = RunningNormalizer((3,))
    batches = _batches()
    for batch in batches:
        normalizer.update(batch)
    data = np.concatenate(batches)
    n = data.shape[0]
    # exact: the data merged with the prior pseudo-sample (count 1e-4, mean 0, var 1)
    total = PRIOR + n
    mean = data.sum(0) / total
    m2 = PRIOR * 1.0 + ((data - data.mean(0)) ** 2).sum(0) + data.mean(0) ** 2 * PRIOR * n / total
    np.testing.assert_allclose(normalizer.mean, mean, rtol=1e-12)
    np.testing.assert_allclose(normalizer.var, m2 / total, rtol=1e-12)
    assert normalizer.count == pytest.approx(total, rel=1e-15)
    # and, the prior being tiny, numpy's own statistics of the data
    np.testing.assert_allclose(normalizer.mean, data.mean(0), rtol=1e-4)
    np.testing.assert_allclose(normalizer.var, data.var(0), rtol=1e-4)
    assert normalizer.mean.dtype == normalizer.var.dtype == np.float64


def test_batch_sizes_do_not_matter():
    data = np.concatenate(_batches(1))
    whole, one_by_one = RunningNormalizer((3,)), RunningNormalizer((3,))
    whole.update(data)
    for row in data:
        one_by_one.update(row[None])
    np.testing.assert_allclose(one_by_one.mean, whole.mean, rtol=1e-10)
    np.testing.assert_allclose(one_by_one.var, whole.var, rtol=1e-9)
    assert one_by_one.count == pytest.approx(whole.count)


def test_normalize_uses_mean_var_and_epsilon():
    normalizer = RunningNormalizer((2,))
    normalizer.mean = np.array([1.0, -2.0])
    normalizer.var = np.array([4.0, 0.0])  # a constant feature: only ε keeps it finite
    out = normalizer.normalize(np.array([[3.0, -2.0 + 1e-4], [-1.0, -2.0]]))
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, [[(3 - 1) / np.sqrt(4 + 1e-8), 1.0], [-1.0, 0.0]], rtol=1e-6)
    custom = RunningNormalizer((1,), epsilon=0.25)
    custom.var = np.array([0.0])
    assert custom.normalize(np.array([[1.0]]))[0, 0] == pytest.approx(2.0)


def test_normalize_clips_at_clip():
    normalizer = RunningNormalizer((3,), clip=5.0)
    out = normalizer.normalize(np.array([[5.0, -7.0, 4.5]]))
    np.testing.assert_allclose(out, [[5.0, -5.0, 4.5]], rtol=1e-6)
    default = RunningNormalizer((2,))
    assert default.clip == 10.0
    np.testing.assert_allclose(default.normalize(np.array([[10.5, -9.5]])), [[10.0, -9.5]])


def test_normalize_does_not_change_the_statistics():
    normalizer = RunningNormalizer((3,))
    normalizer.update(_batches()[2])
    before = (normalizer.mean.copy(), normalizer.var.copy(), normalizer.count)
    normalizer.normalize(np.full((4, 3), 100.0))
    assert np.array_equal(normalizer.mean, before[0]) and np.array_equal(normalizer.var, before[1])
    assert normalizer.count == before[2]


def test_update_false_leaves_the_agent_normalizer_alone():
    from seqpgm.rl.algos import PPO

    agent = PPO("InvertedPendulum-v5", seed=0, rollout_length=8)
    agent.normalizer.update(np.ones((3, agent.obs_dim)))
    before = agent.normalizer.state_dict()
    obs = np.arange(2 * agent.obs_dim, dtype=np.float64).reshape(2, -1)
    expected = agent.normalizer.normalize(obs)
    np.testing.assert_array_equal(agent._normalized_array(obs, update=False), expected)
    after = agent.normalizer.state_dict()
    assert torch.equal(before["mean"], after["mean"]) and torch.equal(before["var"], after["var"])
    assert before["count"] == after["count"]
    agent._normalized_array(obs, update=True)
    assert agent.normalizer.count == before["count"] + 2
    agent.close()


def test_state_round_trip():
    normalizer = RunningNormalizer((3,), clip=4.0, epsilon=1e-6)
    for batch in _batches(2):
        normalizer.update(batch)
    state = normalizer.state_dict()
    assert set(state) == {"mean", "var", "count", "clip", "epsilon"}
    assert all(isinstance(state[k], float) for k in ("count", "clip", "epsilon"))
    restored = RunningNormalizer((3,))
    restored.load_state_dict(state)
    assert np.array_equal(restored.mean, normalizer.mean)
    assert np.array_equal(restored.var, normalizer.var)
    assert (restored.count, restored.clip, restored.epsilon) == (
        normalizer.count,
        4.0,
        1e-6,
    )
    probe = np.array([[1.0, 2.0, 3.0], [50.0, -50.0, 0.0]])
    np.testing.assert_array_equal(restored.normalize(probe), normalizer.normalize(probe))
    # the state is a copy: later updates of either side do not reach the other
    normalizer.update(np.ones((5, 3)))
    assert torch.equal(state["mean"], torch.from_numpy(restored.mean))
    restored.update(np.zeros((5, 3)))
    assert not np.array_equal(restored.mean, normalizer.mean)
