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
