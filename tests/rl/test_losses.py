import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from seqpgm.rl.losses import gae, normalize_advantages, ppo_clip_loss


def reference_gae(rewards, values, dones, last, gamma, lam):
    """Textbook backward recursion with python floats, one env at a time."""
    steps, envs = rewards.shape
    out = np.zeros((steps, envs))
    for n in range(envs):
        running, next_value = 0.0, float(last[n])
        for t in reversed(range(steps)):
            not_done = 1.0 - float(dones[t, n])
            delta = float(rewards[t, n]) + gamma * next_value * not_done - float(values[t, n])
            running = delta + gamma * lam * not_done * running
            out[t, n] = running
            next_value = float(values[t, n])
    return out


@given(
    st.integers(1, 30),
    st.integers(1, 4),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
    st.integers(0, 2**31 - 1),
)
@settings(max_examples=100, deadline=None)
def test_gae_matches_the_recursion(steps, envs, gamma, lam, seed):
    rng = np.random.default_rng(seed)
    rewards = torch.tensor(rng.normal(size=(steps, envs)), dtype=torch.float32)
    values = torch.tensor(rng.normal(size=(steps, envs)), dtype=torch.float32)
    dones = torch.tensor(rng.random((steps, envs)) < 0.2, dtype=torch.float32)
    last = torch.tensor(rng.normal(size=envs), dtype=torch.float32)
    advantages, returns = gae(rewards, values, dones, last, gamma, lam)
    expected = reference_gae(
        rewards.numpy(), values.numpy(), dones.numpy(), last.numpy(), gamma, lam
    )
    np.testing.assert_allclose(advantages.numpy(), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(returns.numpy(), expected + values.numpy(), rtol=1e-5, atol=1e-5)


def test_gae_streams_are_independent():
    rng = np.random.default_rng(0)
    rewards = torch.tensor(rng.normal(size=(20, 2)), dtype=torch.float32)
    dones = torch.zeros(20, 2)
    dones[7, 1] = 1.0
    values = torch.tensor(rng.normal(size=(20, 2, 2)), dtype=torch.float32)
    last = torch.tensor(rng.normal(size=(2, 2)), dtype=torch.float32)
    both, _ = gae(rewards, values, dones, last, 0.99, 0.95)
    for k in range(2):
        single, _ = gae(rewards, values[..., k], dones, last[:, k], 0.99, 0.95)
        torch.testing.assert_close(both[..., k], single)


def test_done_cuts_the_bootstrap():
    rewards = torch.tensor([[1.0], [1.0]])
    values = torch.zeros(2, 1)
    dones = torch.tensor([[1.0], [0.0]])
    advantages, _ = gae(rewards, values, dones, torch.tensor([10.0]), gamma=0.5, lam=1.0)
    # step 0 ends its episode: nothing flows back from step 1
    assert advantages[0, 0] == pytest.approx(1.0)
    assert advantages[1, 0] == pytest.approx(1.0 + 0.5 * 10.0)


def test_ppo_clip_loss_values():
    advantages = torch.tensor([1.0, -1.0, 1.0, -1.0])
    old = torch.zeros(4)
    new = torch.log(torch.tensor([1.5, 1.5, 0.5, 0.5]))
    loss, kl, clipped = ppo_clip_loss(new, old, advantages, clip=0.2)
    # min(r·A, clip(r)·A): 1.2, -1.5, 0.5, -0.8
    assert loss.item() == pytest.approx(-(1.2 - 1.5 + 0.5 - 0.8) / 4)
    assert clipped.item() == 1.0
    assert kl.item() > 0
    same, kl0, clip0 = ppo_clip_loss(old, old, advantages, clip=0.2)
    assert same.item() == pytest.approx(0.0) and kl0.item() == 0.0 and clip0.item() == 0.0


def test_ppo_clip_loss_gradient_vanishes_outside_the_trust_region():
    log_prob = torch.log(torch.tensor([1.5])).requires_grad_(True)
    loss, _, _ = ppo_clip_loss(log_prob, torch.zeros(1), torch.tensor([1.0]), clip=0.2)
    loss.backward()
    assert log_prob.grad.item() == 0.0


def test_normalize_advantages():
    out = normalize_advantages(torch.tensor([1.0, 2.0, 3.0, 4.0]))
    assert out.mean().abs() < 1e-6 and abs(out.std().item() - 1.0) < 1e-4


def test_gae_exact_values_by_hand():
    """Two steps, no episode end: δ_1 = r_1 + γ·last − V_1, δ_0 = r_0 + γ V_1 − V_0,
    A_1 = δ_1, A_0 = δ_0 + γλ A_1."""
    rewards = torch.tensor([[1.0], [2.0]])
    values = torch.tensor([[0.5], [1.5]])
    last = torch.tensor([4.0])
    advantages, returns = gae(rewards, values, torch.zeros(2, 1), last, gamma=0.5, lam=0.5)
    delta1 = 2.0 + 0.5 * 4.0 - 1.5
    delta0 = 1.0 + 0.5 * 1.5 - 0.5
    assert advantages[:, 0].tolist() == [delta0 + 0.25 * delta1, delta1]
    assert returns[:, 0].tolist() == [delta0 + 0.25 * delta1 + 0.5, delta1 + 1.5]
    assert advantages.dtype == returns.dtype == torch.float32
    assert advantages.shape == returns.shape == (2, 1)


def test_gae_lambda_zero_is_the_td_error_and_gamma_zero_the_reward():
    rewards = torch.tensor([[1.0], [2.0], [3.0]])
    values = torch.tensor([[1.0], [2.0], [4.0]])
    last = torch.tensor([8.0])
    dones = torch.zeros(3, 1)
    td, _ = gae(rewards, values, dones, last, gamma=0.5, lam=0.0)
    assert td[:, 0].tolist() == [1 + 1 - 1, 2 + 2 - 2, 3 + 4 - 4]
    myopic, _ = gae(rewards, values, dones, last, gamma=0.0, lam=0.9)
    assert myopic[:, 0].tolist() == [0.0, 0.0, -1.0]


def test_gae_keeps_float64():
    advantages, returns = gae(
        torch.ones(2, 1, dtype=torch.float64),
        torch.zeros(2, 1, dtype=torch.float64),
        torch.zeros(2, 1),
        torch.zeros(1, dtype=torch.float64),
        0.9,
        0.9,
    )
    assert advantages.dtype == returns.dtype == torch.float64
    assert advantages[:, 0].tolist() == [1 + 0.81, 1.0]


def test_gae_streams_share_rewards_and_dones():
    rewards = torch.tensor([[1.0], [1.0]])
    values = torch.tensor([[[0.0, 1.0]], [[0.0, 2.0]]])  # (T, N, K = 2)
    dones = torch.tensor([[1.0], [0.0]])
    last = torch.tensor([[10.0, 20.0]])
    advantages, returns = gae(rewards, values, dones, last, gamma=0.5, lam=1.0)
    assert advantages.shape == (2, 1, 2)
    assert advantages[0, 0].tolist() == [1.0, 0.0]  # done: no bootstrap from step 1
    assert advantages[1, 0].tolist() == [1 + 5.0, 1 + 10.0 - 2.0]
    assert returns[1, 0].tolist() == [6.0, 11.0]


def test_normalize_advantages_exact():
    values = torch.tensor([1.0, 2.0, 4.0, 9.0])
    expected = (values - 4.0) / (values.std() + 1e-8)  # sample std (ddof 1)
    torch.testing.assert_close(normalize_advantages(values), expected, rtol=0, atol=0)
    pair = normalize_advantages(torch.tensor([1.0, 3.0]))  # two samples are scaled, too
    torch.testing.assert_close(pair, torch.tensor([-1.0, 1.0]) / (2**0.5 + 1e-8))
    assert normalize_advantages(torch.tensor([5.0])).tolist() == [0.0]  # one sample: centred
    assert normalize_advantages(torch.full((3,), 2.0)).tolist() == [0.0, 0.0, 0.0]
    tiny = normalize_advantages(torch.tensor([0.0, 2e-8]), eps=1e-8)
    torch.testing.assert_close(tiny, torch.tensor([-1e-8, 1e-8]) / (2**0.5 * 1e-8 + 1e-8))


def test_ppo_clip_loss_statistics_exact():
    old = torch.zeros(4)
    new = torch.log(torch.tensor([1.1, 1.3, 0.7, 0.9]))
    advantages = torch.tensor([2.0, 1.0, -1.0, 3.0])
    loss, kl, clipped = ppo_clip_loss(new, old, advantages, clip=0.2)
    ratio = torch.tensor([1.1, 1.3, 0.7, 0.9])
    surrogate = torch.minimum(ratio * advantages, ratio.clamp(0.8, 1.2) * advantages)
    assert loss.item() == pytest.approx(-surrogate.mean().item(), rel=1e-6)
    assert loss.item() == pytest.approx(-(2.2 + 1.2 - 0.8 + 2.7) / 4, rel=1e-6)
    assert kl.item() == pytest.approx(((ratio - 1) - ratio.log()).mean().item(), rel=1e-5)
    assert clipped.item() == 0.5  # 1.3 and 0.7 lie outside [0.8, 1.2]


def test_ppo_clip_loss_gradient_inside_the_trust_region():
    """Where the unclipped term is the smaller, d loss / d log π = −r·A / n."""
    log_prob = torch.log(torch.tensor([1.1, 0.9])).requires_grad_(True)
    loss, _, _ = ppo_clip_loss(log_prob, torch.zeros(2), torch.tensor([2.0, -1.0]), clip=0.2)
    loss.backward()
    torch.testing.assert_close(log_prob.grad, torch.tensor([-1.1 * 2.0 / 2, 0.9 / 2]))


def test_ppo_clip_fraction_counts_strictly_outside():
    """A ratio of exactly 1 ± clip is inside: with clip 0 and equal log-probabilities, none."""
    same = torch.zeros(3)
    _, kl, clipped = ppo_clip_loss(same, same, torch.ones(3), clip=0.0)
    assert clipped.item() == 0.0 and kl.item() == 0.0
