"""The hand-written SA gradient against autograd on the same loss."""

import pytest
import torch

from seqpgm.rl.algos import SkillAction
from seqpgm.rl.algos._sa_gradients import (
    STAT_NAMES,
    GradientPlan,
    Minibatch,
    loss_and_gradients,
)
from seqpgm.rl.nets import SkillActionNet, gaussian_log_prob


def _minibatch(obs_dim: int, action_dim: int, skills: int, size: int, seed: int) -> Minibatch:
    g = torch.Generator().manual_seed(seed)

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=g, dtype=torch.float64)

    return Minibatch(
        obs=randn(size, obs_dim),
        prev_skill=torch.randint(0, skills + 1, (size,), generator=g),  # M = episode start
        skill=torch.randint(0, skills, (size,), generator=g),
        action=randn(size, action_dim),
        old_skill_log_prob=randn(size),  # replaced by the test
        old_action_log_prob=randn(size),
        skill_advantage=randn(size),
        action_advantage=randn(size),
        action_return=randn(size),
    )


def _agent_with(net: SkillActionNet, **config: float) -> SkillAction:
    """An SA agent object whose network is ``net`` (no environment needed for the loss)."""
    agent = SkillAction.__new__(SkillAction)
    agent.net = net
    agent.config = SkillAction.config_class.from_dict(config)
    return agent


@pytest.mark.parametrize(
    ("obs_dim", "action_dim", "skills", "embed", "hidden", "coefs", "activation"),
    [
        (7, 3, 4, 40, (64, 64), (0.5, 0.0, 0.0), "relu"),
        (5, 1, 3, 8, (16,), (0.7, 0.01, 0.05), "relu"),
        (11, 6, 2, 12, (8, 8, 8), (1.0, 0.1, 0.2), "relu"),
        (7, 3, 4, 40, (64, 64), (0.5, 0.01, 0.05), "tanh"),
        (11, 6, 2, 12, (8, 8, 8), (1.0, 0.1, 0.2), "tanh"),
    ],
)
def test_gradient_equals_autograd(obs_dim, action_dim, skills, embed, hidden, coefs, activation):
    torch.manual_seed(0)
    net = SkillActionNet(
        obs_dim, action_dim, skills, embed, 1, hidden, activation=activation
    ).double()
    assert isinstance(net.critic_body[1], torch.nn.Tanh if activation == "tanh" else torch.nn.ReLU)
    with torch.no_grad():  # away from the small initial output layers, so every term matters
        for p in net.parameters():
            p.add_(0.3 * torch.randn_like(p))
    batch = _minibatch(obs_dim, action_dim, skills, 48, seed=1)
    with torch.no_grad():  # old log-probabilities near the current: ratios on both sides of 1 ± ε
        log_probs = net.skill_logits_of(batch.obs, batch.prev_skill).log_softmax(-1)
        mean, std = net.action_of(batch.obs, batch.skill)
        spread = torch.randn(2, 48, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
        batch.old_skill_log_prob = log_probs.gather(1, batch.skill[:, None])[:, 0] + 0.3 * spread[0]
        batch.old_action_log_prob = gaussian_log_prob(batch.action, mean, std) + 0.3 * spread[1]
    value_coef, entropy_coef, skill_entropy_coef = coefs
    agent = _agent_with(
        net,
        clip_range=0.2,
        value_coef=value_coef,
        entropy_coef=entropy_coef,
        skill_entropy_coef=skill_entropy_coef,
    )
    loss, stats = agent._minibatch_loss(batch)
    loss.backward()
    expected = {name: p.grad.clone() for name, p in net.named_parameters()}
    clipped = stats[STAT_NAMES.index("clip_fraction")].item()
    assert 0.2 < clipped < 0.8  # both branches of the clipped surrogate are exercised

    for p in net.parameters():  # every gradient must be written, none left over
        p.grad = torch.full_like(p, float("nan"))
    hand_loss, hand_stats = loss_and_gradients(GradientPlan(net), batch, 0.2, *coefs)
    torch.testing.assert_close(hand_loss, loss.detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(hand_stats, stats, rtol=1e-12, atol=1e-12)
    for name, p in net.named_parameters():
        torch.testing.assert_close(p.grad, expected[name], rtol=1e-9, atol=1e-11, msg=name)


def test_other_forms_fall_back_to_autograd():
    assert SkillActionNet(3, 1).is_thesis_form
    for net in (
        SkillActionNet(3, 1, query="two_token"),
        SkillActionNet(3, 1, num_heads=2),
        SkillActionNet(3, 1, state_dependent_std=True),
    ):
        assert not net.is_thesis_form
        with pytest.raises(ValueError, match="thesis form"):
            GradientPlan(net)


def test_update_matches_the_autograd_update():
    """One full update (10 epochs of minibatches) along either path ends at the same θ."""
    agents = []
    for analytic in (True, False):
        agent = SkillAction("InvertedPendulum-v5", seed=3, rollout_length=128, minibatch_size=32)
        agent.analytic_gradients = analytic
        agent.learn(128)
        agents.append(agent)
    fast, reference = agents
    for (name, p), q in zip(fast.net.named_parameters(), reference.net.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5, msg=name)
    for agent in agents:
        agent.close()
