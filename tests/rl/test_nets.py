import numpy as np
import pytest
import torch

from seqpgm.rl.nets import (
    ActorCritic,
    SkillActionNet,
    SkillAttention,
    actor_sampler,
    skill_action_sampler,
)


def test_attention_matches_its_equation():
    torch.manual_seed(0)
    att = SkillAttention(8, num_heads=1)
    q, skills = torch.randn(5, 8), torch.randn(4, 8)
    k, v = att.key_value(skills).split(8, -1)
    expected = att.out(torch.softmax(att.query(q) @ k.T / 8**0.5, -1) @ v)  # eq. 2.33-2.34
    torch.testing.assert_close(att(q, skills), expected)
    two = SkillAttention(8, num_heads=2)
    assert two(q, skills).shape == (5, 8)


def test_multi_head_attention_agrees_with_torch():
    torch.manual_seed(1)
    ours = SkillAttention(8, num_heads=2)
    theirs = torch.nn.MultiheadAttention(8, 2, batch_first=True, bias=True)
    with torch.no_grad():
        theirs.in_proj_weight.copy_(torch.cat([ours.query.weight, ours.key_value.weight]))
        theirs.in_proj_bias.copy_(torch.cat([ours.query.bias, ours.key_value.bias]))
        theirs.out_proj.weight.copy_(ours.out.weight)
        theirs.out_proj.bias.copy_(ours.out.bias)
    q, skills = torch.randn(3, 8), torch.randn(4, 8)
    expected, _ = theirs(q[:, None], skills[None].expand(3, 4, 8), skills[None].expand(3, 4, 8))
    torch.testing.assert_close(ours(q, skills), expected[:, 0], rtol=1e-5, atol=1e-6)


def test_skill_action_shapes_and_arrival_value():
    torch.manual_seed(0)
    net = SkillActionNet(obs_dim=6, action_dim=2)
    obs = torch.randn(7, 6)
    prev = torch.tensor([0, 1, 2, 3, 4, 4, 0])  # 4 = the episode-start context
    logits = net.skill_logits_of(obs, prev)
    assert logits.shape == (7, 4)
    assert net.skills.shape == (4, 40) and net.contexts.shape == (5, 40)
    q = net.q_all(obs)
    assert q.shape == (7, 4)
    expected = (logits.softmax(-1) * q).sum(-1)  # eq. 2.28
    torch.testing.assert_close(net.arrival_value(obs, prev), expected)
    for skill in range(4):
        idx = torch.full((7,), skill)
        torch.testing.assert_close(net.q_of(obs, idx), q[:, skill])
    mean, std = net.action_of(obs, torch.zeros(7, dtype=torch.long))
    assert mean.shape == std.shape == (7, 2) and torch.all(mean.abs() <= 1)


def test_previous_skill_changes_the_skill_policy():
    torch.manual_seed(0)
    net = SkillActionNet(obs_dim=3, action_dim=1)
    obs = torch.randn(1, 3).expand(5, 3)
    logits = net.skill_logits_of(obs, torch.arange(5))
    assert not torch.allclose(logits[0], logits[1])


@pytest.mark.parametrize("activation", ["relu", "tanh"])
@pytest.mark.parametrize("form", [{}, {"num_heads": 2}, {"query": "two_token"}])
def test_fast_sampler_agrees_with_the_modules(form, activation):
    torch.manual_seed(2)
    net = SkillActionNet(obs_dim=5, action_dim=3, activation=activation, **form)
    kind = torch.nn.Tanh if activation == "tanh" else torch.nn.ReLU
    bodies = (net.skill_body, net.action_body, net.critic_body)
    assert all(isinstance(body[1], kind) for body in bodies)
    with torch.no_grad():
        net.skill_logits.weight.mul_(300.0)  # skills that matter
    obs, prev = torch.randn(64, 5), torch.randint(0, 5, (64,))
    gumbel, noise = -(-torch.rand(64, 4).log()).log(), torch.randn(64, 3)
    skill, action = skill_action_sampler(net)(
        obs.numpy(), prev.numpy(), gumbel.numpy(), noise.numpy()
    )
    with torch.no_grad():
        expected_skill = (net.skill_logits_of(obs, prev) + gumbel).argmax(-1)
        mean, std = net.action_of(obs, expected_skill)
    assert skill.dtype == np.int64 and action.dtype == np.float32
    assert len(set(skill.tolist())) > 1
    np.testing.assert_array_equal(skill, expected_skill.numpy())
    torch.testing.assert_close(torch.from_numpy(action), mean + std * noise, rtol=1e-5, atol=1e-6)


def test_gumbel_skills_follow_the_skill_policy():
    """argmax(logits + Gumbel) draws o with probability softmax(logits)_o (eq. 2.37)."""
    torch.manual_seed(4)
    net = SkillActionNet(obs_dim=3, action_dim=1)
    with torch.no_grad():
        net.skill_logits.weight.mul_(800.0)  # a skill policy far from uniform
        obs, prev = torch.randn(1, 3).expand(40_000, 3), torch.full((40_000,), 4)
        gumbel = -(-torch.rand(40_000, 4, generator=torch.Generator().manual_seed(5)).log()).log()
        skill, _ = skill_action_sampler(net)(
            obs.numpy(), prev.numpy(), gumbel.numpy(), np.zeros((40_000, 1), np.float32)
        )
        probs = net.skill_logits_of(obs[:1], prev[:1]).softmax(-1)[0]
    assert probs.max() > 0.4 and probs.min() < 0.15
    frequencies = torch.bincount(torch.from_numpy(skill), minlength=4) / 40_000
    torch.testing.assert_close(frequencies, probs, rtol=0.0, atol=0.01)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_actor_sampler_agrees_with_the_module(activation):
    torch.manual_seed(3)
    net = ActorCritic(6, 2, hidden=(32, 16), activation=activation)
    kind = torch.nn.Tanh if activation == "tanh" else torch.nn.ReLU
    assert isinstance(net.actor_body[1], kind) and isinstance(net.critic_body[3], kind)
    with torch.no_grad():
        net.actor_head.std_param.fill_(-0.5)
        # means away from 0, through the tanh (ReLU halves the hidden units: a larger scale)
        net.actor_head.mean.weight.mul_(300.0 if activation == "tanh" else 2000.0)
        obs, noise = torch.randn(50, 6), torch.randn(50, 2)
        mean, std = net.policy(obs)
        action = actor_sampler(net)(obs.numpy(), noise.numpy())
    assert action.dtype == np.float32 and action.shape == (50, 2)
    assert mean.abs().max() > 0.3
    torch.testing.assert_close(torch.from_numpy(action), mean + std * noise, rtol=1e-5, atol=1e-6)


def test_actor_critic_shapes():
    net = ActorCritic(4, 2)
    mean, std = net.policy(torch.randn(3, 4))
    assert mean.shape == (3, 2) and std.shape == (3, 2)
    assert net.value(torch.randn(3, 4)).shape == (3,)


def test_unknown_activation_is_refused_by_the_networks():
    with pytest.raises(ValueError, match="activation"):
        ActorCritic(3, 1, activation="sigmoid")
    with pytest.raises(ValueError, match="activation"):
        SkillActionNet(3, 1, activation="gelu")


@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize(
    ("batch", "value_outputs", "actions"), [(1, 4, 3), (3, 5, 6), (2, 4, 6), (2, 5, 3)]
)
def test_option_sampler_agrees_with_the_module(activation, batch, value_outputs, actions):
    """The heads share one product whose width is the widest head's: actions wider than the
    options (HalfCheetah's 6 against 4), or the values (AHP's M + 1 = 5 on Hopper's 3)."""
    from seqpgm.rl.option_nets import OptionNet, option_sampler

    torch.manual_seed(0)
    net = OptionNet(7, actions, 4, (16, 8), activation, value_outputs)
    with torch.no_grad():  # away from the small initial heads, so that every head matters
        for p in net.parameters():
            p.add_(0.3 * torch.randn_like(p))
    obs = torch.randn(batch, 7)
    with torch.no_grad():
        expected = net(obs)
    got = option_sampler(net)(obs.numpy())
    np.testing.assert_allclose(got.mean, expected.mean.transpose(0, 1).numpy(), atol=1e-6)
    np.testing.assert_allclose(got.std, expected.std.numpy(), atol=1e-6)
    np.testing.assert_allclose(got.beta, expected.beta.numpy(), atol=1e-6)
    np.testing.assert_allclose(got.option_logits, expected.option_logits.numpy(), atol=1e-6)
    np.testing.assert_allclose(got.values, expected.values.numpy(), atol=1e-6)
    assert got.values.shape == (batch, value_outputs) and got.beta.shape == (batch, 4)
    assert {out.dtype for out in got} == {np.dtype(np.float32)}  # as the rollout stores them
    # acting that reads no value leaves the critic out; every other output is the same
    without = option_sampler(net, values=False)(obs.numpy())
    assert without.values is None
    for name in ("mean", "std", "beta", "option_logits"):
        np.testing.assert_array_equal(getattr(without, name), getattr(got, name), err_msg=name)


def test_option_net_initialisation_is_dacs():
    """Hidden layers orthogonal with gain 1, every head with gain 1e-3, zero biases, 4
    options and tanh by default: β ≈ 0.5 and π_O ≈ uniform at the start (REFERENCE.md)."""
    from seqpgm.rl.option_nets import OptionNet, ParallelMLP

    torch.manual_seed(0)
    net = OptionNet(7, 3, hidden=(16, 8))
    assert net.num_options == 4 and net.activation == "tanh"
    assert ParallelMLP(7, (16,), 2).activation == "tanh"
    eye = torch.eye

    def orthogonal_gain(w: torch.Tensor) -> float:  # w (out, in): the smaller Gram is g² I
        w = w.detach()
        gram = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
        gain = gram.diagonal().mean().sqrt()
        torch.testing.assert_close(gram, gain**2 * eye(len(gram)), atol=1e-5, rtol=1e-4)
        return float(gain)

    for weight, bias in zip(net.bodies.weights, net.bodies.biases, strict=True):
        for block in weight:  # (in, out): the transpose of nn.Linear's
            assert orthogonal_gain(block.T) == pytest.approx(1.0, rel=1e-5)
        assert not bias.any()
    for block in net.mean_weight:
        assert orthogonal_gain(block.T) == pytest.approx(1e-3, rel=1e-4)
    for block in net.beta_weight:
        assert orthogonal_gain(block.T) == pytest.approx(1e-3, rel=1e-4)
    for head in (net.option_head, net.value_head):
        assert orthogonal_gain(head.weight) == pytest.approx(1e-3, rel=1e-4)
        assert not head.bias.any()
    assert not net.mean_bias.any() and not net.beta_bias.any() and not net.std_param.any()
