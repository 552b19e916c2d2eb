"""The option baselines' pure losses, on hand-checked numbers."""

import pytest
import torch

from seqpgm.rl.option_losses import (
    ahp_log_prob,
    discounted_returns,
    mixture_probabilities,
    termination_loss,
    two_stream_gae,
)

PI = torch.tensor([[0.1, 0.2, 0.3, 0.4], [0.25, 0.25, 0.25, 0.25], [0.7, 0.1, 0.1, 0.1]])


def test_the_mixture_is_eq_2_6_and_its_rows_sum_to_one():
    beta = torch.tensor([0.3, 0.8, 0.5])
    previous = torch.tensor([2, 0, 4])  # row 2 starts an episode (start token 4)
    at_start = torch.tensor([False, False, True])
    probs = mixture_probabilities(beta, PI, previous, at_start)
    expected = torch.tensor(
        [
            [0.3 * 0.1, 0.3 * 0.2, 0.7 + 0.3 * 0.3, 0.3 * 0.4],
            [0.2 + 0.8 * 0.25, 0.8 * 0.25, 0.8 * 0.25, 0.8 * 0.25],
            [0.7, 0.1, 0.1, 0.1],  # π_O at an episode's start, whatever β says
        ]
    )
    torch.testing.assert_close(probs, expected)
    torch.testing.assert_close(probs.sum(-1), torch.ones(3))


def test_the_mixture_is_pi_o_when_beta_is_one_and_keeps_the_option_when_beta_is_zero():
    previous = torch.tensor([1, 3, 0])
    at_start = torch.zeros(3, dtype=torch.bool)
    torch.testing.assert_close(mixture_probabilities(torch.ones(3), PI, previous, at_start), PI)
    kept = mixture_probabilities(torch.zeros(3), PI, previous, at_start)
    torch.testing.assert_close(kept, torch.eye(4)[previous])


def test_random_mixtures_sum_to_one_and_are_probabilities():
    generator = torch.Generator().manual_seed(0)
    beta = torch.rand(500, generator=generator)
    pi = torch.randn(500, 6, generator=generator).softmax(-1)
    previous = torch.randint(0, 7, (500,), generator=generator)  # 6 is the start token
    probs = mixture_probabilities(beta, pi, previous, previous == 6)
    torch.testing.assert_close(probs.sum(-1), torch.ones(500))
    assert (probs >= 0).all()


def _beta_gradient(advantage, at_start):
    logit = torch.zeros(len(advantage), requires_grad=True)
    loss = termination_loss(torch.sigmoid(logit), torch.tensor(advantage), torch.tensor(at_start))
    loss.backward()
    return logit.grad


def test_the_termination_gradient_raises_beta_where_the_option_advantage_is_negative():
    """Eq. 2.21: descent on β·A moves β up where A = Q(s, o⁻) − V(s) + ξ < 0, down where
    A > 0, and an episode's first step has no previous option to end."""
    grad = _beta_gradient([-1.0, 2.0, -3.0], [False, False, True])
    assert grad[0] < 0  # a descent step raises β(s, o⁻): the worse option ends more often
    assert grad[1] > 0
    assert grad[2] == 0
    # d/dθ mean(σ(θ)·A) at θ = 0 is σ'(0)·A / B = A / 12
    torch.testing.assert_close(grad[:2], torch.tensor([-1.0, 2.0]) / 12)


def test_the_termination_advantage_is_held_fixed():
    q = torch.tensor([1.0, -1.0], requires_grad=True)
    beta = torch.tensor([0.5, 0.5], requires_grad=True)
    termination_loss(beta, q * 2, torch.tensor([False, False])).backward()
    assert q.grad is None
    torch.testing.assert_close(beta.grad, torch.tensor([1.0, -1.0]))


def test_the_ahp_joint_log_probability():
    beta = torch.tensor([0.2, 0.2, 0.9])
    log_pi = PI.log()
    option = torch.tensor([3, 1, 0])
    termination = torch.tensor([1.0, 0.0, 1.0])  # row 1 keeps o⁻ = 1
    at_start = torch.tensor([False, False, True])
    action_log_prob = torch.tensor([-1.0, -2.0, -3.0])
    joint = ahp_log_prob(beta, log_pi, option, termination, at_start, action_log_prob)
    expected = torch.tensor(
        [
            torch.log(torch.tensor(0.2)) + torch.log(torch.tensor(0.4)) - 1.0,
            torch.log(torch.tensor(0.8)) - 2.0,  # p(b = 0) = 1 − β; o = o⁻ surely
            torch.log(torch.tensor(0.7)) - 3.0,  # b forced at the start: no p(b)
        ]
    )
    torch.testing.assert_close(joint, expected)


def test_the_ahp_probabilities_of_every_outcome_sum_to_one():
    """Over b ∈ {0, 1} and o (o = o⁻ when b = 0), p(b)·p(o | b) sums to 1."""
    beta, log_pi = torch.tensor([0.35]), PI[:1].log()
    zero = torch.zeros(1)
    total = ahp_log_prob(beta, log_pi, torch.tensor([2]), zero, torch.tensor([False]), zero).exp()
    for o in range(4):
        total = (
            total
            + ahp_log_prob(
                beta, log_pi, torch.tensor([o]), torch.ones(1), torch.tensor([False]), zero
            ).exp()
        )
    torch.testing.assert_close(total, torch.ones(1))


def test_discounted_returns_stop_at_episode_ends_and_bootstrap_at_the_rollout_end():
    rewards = torch.tensor([[1.0], [2.0], [3.0], [4.0]])
    dones = torch.tensor([[0.0], [1.0], [0.0], [0.0]])
    returns = discounted_returns(rewards, dones, torch.tensor([10.0]), 0.5)
    expected = torch.tensor([[1 + 0.5 * 2], [2.0], [3 + 0.5 * (4 + 0.5 * 10)], [4 + 0.5 * 10]])
    torch.testing.assert_close(returns, expected)


@pytest.mark.parametrize("lam", [0.0, 0.95])
def test_the_two_mdps_take_gae_on_their_own_values(lam):
    rewards = torch.tensor([[1.0], [0.5], [2.0]])
    dones = torch.tensor([[0.0], [0.0], [0.0]])
    high = torch.tensor([[3.0], [1.0], [4.0]])
    low = torch.tensor([[-2.0], [5.0], [0.0]])
    last = torch.tensor([7.0])
    gamma = 0.9
    high_adv, high_ret, low_adv, low_ret = two_stream_gae(
        rewards, dones, high, low, last, gamma, lam
    )

    def reference(values):
        nxt = torch.cat([values[1:], last[None]])
        delta = rewards + gamma * nxt - values
        adv = torch.zeros_like(delta)
        running = torch.zeros(1)
        for t in range(2, -1, -1):
            running = delta[t] + gamma * lam * running
            adv[t] = running
        return adv, adv + values

    torch.testing.assert_close((high_adv, high_ret), reference(high))
    torch.testing.assert_close((low_adv, low_ret), reference(low))
    # each MDP's return is the target of its own value, never the other's
    assert not torch.allclose(high_ret, low_ret)


def test_the_two_streams_bootstrap_each_env_from_its_own_last_value():
    rewards = torch.tensor([[1.0, 2.0]])
    dones = torch.zeros(1, 2)
    zero = torch.zeros(1, 2)
    high_adv, _, low_adv, _ = two_stream_gae(
        rewards, dones, zero, zero, torch.tensor([10.0, 20.0]), 0.5, 0.9
    )
    torch.testing.assert_close(high_adv, torch.tensor([[6.0, 12.0]]))
    torch.testing.assert_close(low_adv, torch.tensor([[6.0, 12.0]]))
