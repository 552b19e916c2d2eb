"""SA-SAC: the soft arrival value and critic target against a hand computation over the skills,
the policy and temperature losses against autograd of the written equations, the skills in
the replay buffer, W_S freezing, determinism and resume, config checks."""

import math

import numpy as np
import pytest
import torch
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from seqpgm.errors import ConfigError
from seqpgm.rl.algos import SkillActionSAC, SkillActionSACConfig
from seqpgm.rl.sac_losses import arrival_soft_value
from tests.rl.chain import CHAIN, CHAIN_TERMINATING
from tests.rl.test_sac import _assert_same, _state

TINY = {
    "hidden": [8, 8],
    "batch_size": 4,
    "buffer_size": 64,
    "learning_starts": 8,
    "num_skills": 3,
    "embed_dim": 4,
}
MUJOCO = "InvertedPendulum-v5"
M = 3


def log_pi(mean, log_std, action):
    dist = TransformedDistribution(Normal(mean, log_std.exp()), [TanhTransform()])
    return dist.log_prob(action).sum(-1)


def q_min(critic, x, detach=False):
    """min over the twins, each by explicit products (weights constant with ``detach``)."""
    outputs = []
    for k in range(critic.count):
        h = x
        for layer in range(critic.num_layers):
            w, b = getattr(critic, f"weight_{layer}")[k], getattr(critic, f"bias_{layer}")[k, 0]
            if detach:
                w, b = w.detach(), b.detach()
            h = h @ w + b
            if layer < critic.num_layers - 1:
                h = torch.relu(h)
        outputs.append(h.squeeze(-1))
    return torch.stack(outputs).min(0).values


def reference_arrival_value(agent, obs, prev, noise, target):
    """V(s, ô_prev) (eq. S.2) by a loop over the skills, as written in docs/off-policy-sa.md."""
    net = agent.net
    alpha_a, alpha_o = net.log_alpha.detach().exp()
    log_p = net.skill_logits_of(obs, prev).log_softmax(-1)
    critic = agent.target.critic if target else net.critic
    critic_w = agent.target.contexts if target else net.contexts.detach()
    total = torch.zeros(obs.shape[0])
    for o in range(M):
        context = net.contexts[o].expand(obs.shape[0], -1)
        mean, log_std = net.decoder(torch.cat([obs, context], -1))
        action = torch.tanh(mean + log_std.exp() * noise[:, o])
        critic_in = torch.cat([obs, critic_w[o].expand(obs.shape[0], -1), action], -1)
        v_a = q_min(critic, critic_in, detach=True) - alpha_a * log_pi(mean, log_std, action)
        total = total + log_p[:, o].exp() * (v_a - alpha_o * log_p[:, o])
    return total


def batch_of(agent, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(4, agent.obs_dim, generator=g),
        "action": torch.rand(4, agent.action_dim, generator=g) * 2 - 1,
        "reward": torch.tensor([1.0, -2.0, 0.5, 3.0]),
        "next_obs": torch.randn(4, agent.obs_dim, generator=g),
        "bootstrap": torch.tensor([1.0, 0.0, 1.0, 1.0]),
        "prev_skill": torch.tensor([M, 0, 2, 1]),  # the start token, then skills
        "skill": torch.tensor([1, 0, 0, 2]),  # o_t ≠ o_{t−1} in most rows
    }


def perturb(agent, names, scale=0.3, seed=5):
    """Move some parameters (e.g. the online critics away from their targets)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in agent.net.named_parameters():
            if any(name.startswith(n) for n in names):
                p.add_(scale * torch.randn(p.shape, generator=g))


def test_arrival_soft_value_is_the_expectation_over_skills():
    log_p = torch.tensor([[math.log(0.2), math.log(0.8)]])
    v_a = torch.tensor([[1.0, 3.0]])
    expected = 0.2 * (1.0 - 0.5 * math.log(0.2)) + 0.8 * (3.0 - 0.5 * math.log(0.8))
    assert arrival_soft_value(log_p, v_a, 0.5).item() == pytest.approx(expected)


def test_critic_target_against_a_hand_computation_over_the_skills():
    agent = SkillActionSAC(CHAIN, seed=0, **TINY, gamma=0.9, init_alpha=0.4)
    perturb(agent, ["critic", "skill_logits", "log_alpha"])
    with torch.no_grad():  # distinct temperatures: a swapped α shows
        agent.net.log_alpha[1] = math.log(0.7)
    batch = batch_of(agent)
    noise = torch.randn(2, 4, M, agent.action_dim, generator=torch.Generator().manual_seed(1))
    target = agent.losses(batch, noise)["target"]
    with torch.no_grad():
        # the next augmented state is (s', o_t): its skill policy is conditioned on o_t
        v = reference_arrival_value(agent, batch["next_obs"], batch["skill"], noise[0], True)
    expected = batch["reward"] + 0.9 * batch["bootstrap"] * v
    assert torch.allclose(target, expected, atol=1e-5)
    assert target[1] == batch["reward"][1]  # terminated: no bootstrap


def test_the_losses_have_the_gradients_of_the_written_equations():
    """Critic loss ½Σ_i(Q_i(s, ô_t, a) − y)² reaches the critics and W_S (their input); the
    policy loss −V(s, ô_{t−1}) (eq. S.7) reaches π_O, π_A and W_S, never the critics; each
    temperature gets −(E log π + H̄) of its own policy."""
    agent = SkillActionSAC(CHAIN, seed=0, **TINY, init_alpha=0.6, target_entropy=-0.3)
    perturb(agent, ["critic", "skill_logits", "contexts"])
    batch = batch_of(agent, seed=2)
    noise = torch.randn(2, 4, M, agent.action_dim, generator=torch.Generator().manual_seed(3))
    terms = agent.losses(batch, noise)
    agent._params.grads.zero_()
    (terms["critic_loss"] + terms["policy_loss"] + terms["alpha_loss"]).backward()
    net = agent.net
    grads = {n: p.grad.clone() for n, p in net.named_parameters()}

    y = terms["target"].detach()
    critic_in = torch.cat([batch["obs"], net.contexts[batch["skill"]], batch["action"]], -1)
    qs = [_one_q(net.critic, critic_in, k) for k in range(2)]  # the twins, each a plain MLP
    critic_loss = 0.5 * sum(((q - y) ** 2).mean() for q in qs)
    policy_loss = -reference_arrival_value(
        agent, batch["obs"], batch["prev_skill"], noise[1], False
    ).mean()
    params = dict(net.named_parameters())
    names = [n for n in params if n != "log_alpha"]
    ref = dict(
        zip(
            names,
            torch.autograd.grad(
                critic_loss + policy_loss,
                [params[n] for n in names],
                allow_unused=True,
                retain_graph=True,
            ),
            strict=True,
        )
    )
    for name in names:
        expected = ref[name] if ref[name] is not None else torch.zeros_like(params[name])
        assert torch.allclose(grads[name], expected, atol=1e-5), name
    # the critics get the critic loss' gradient only
    critic_only = torch.autograd.grad(critic_loss, list(net.critic.parameters()))
    for (name, _), g in zip(net.critic.named_parameters(), critic_only, strict=True):
        assert torch.allclose(grads[f"critic.{name}"], g, atol=1e-5)
    # W_S learns from both losses
    assert grads["contexts"][:M].abs().sum() > 0

    with torch.no_grad():
        log_p = net.skill_logits_of(batch["obs"], batch["prev_skill"]).log_softmax(-1)
        means, log_stds = net.decoder_all(batch["obs"])
        actions = torch.tanh(means + log_stds.exp() * noise[1])
        action_lp = (log_p.exp() * log_pi(means, log_stds, actions)).sum(-1)
        skill_lp = (log_p.exp() * log_p).sum(-1)
    h_skill = 0.2 * math.log(M)
    assert torch.allclose(
        grads["log_alpha"],
        torch.stack([-(action_lp - 0.3).mean(), -(skill_lp + h_skill).mean()]),
        atol=1e-5,
    )


def _one_q(critic, x, k):
    for layer in range(critic.num_layers):
        x = x @ getattr(critic, f"weight_{layer}")[k] + getattr(critic, f"bias_{layer}")[k, 0]
        if layer < critic.num_layers - 1:
            x = torch.relu(x)
    return x.squeeze(-1)


@pytest.mark.parametrize(
    ("hparams", "index", "rises"),
    [
        ({"target_entropy": 50.0}, 0, True),
        ({"target_entropy": -50.0}, 0, False),
        ({"skill_entropy_fraction": 0.0}, 1, False),  # any entropy is above 0
    ],
)
def test_each_temperature_moves_towards_its_target_entropy(hparams, index, rises):
    agent = SkillActionSAC(CHAIN, seed=0, **{**TINY, "learning_starts": 0}, **hparams)
    agent.learn(8)
    before = agent.net.log_alpha[index].item()
    agent._gradient_step()
    assert (agent.net.log_alpha[index].item() > before) == rises


def test_the_buffer_stores_previous_and_current_skills():
    agent = SkillActionSAC(CHAIN_TERMINATING, seed=0, **{**TINY, "learning_starts": 3})
    agent.learn(9)  # three episodes of three steps; the first acts uniformly
    prev, skill = agent.replay.arrays["prev_skill"][:9], agent.replay.arrays["skill"][:9]
    assert prev[[0, 3, 6]].tolist() == [M] * 3  # the start context at every first step
    for t in (1, 2, 4, 5, 7, 8):
        assert prev[t] == skill[t - 1]
    assert agent.replay.arrays["bootstrap"][:9].tolist() == [1, 1, 0] * 3


def test_frozen_skills_stay_exactly_and_a_task_switch_freezes_them(tmp_path):
    agent = SkillActionSAC(CHAIN, seed=0, **TINY)
    agent.freeze("skills")
    before = agent.net.skills.detach().clone()
    start = agent.net.contexts[M].detach().clone()
    agent.learn(20)
    assert agent.num_gradient_steps > 0
    assert torch.equal(agent.net.skills, before)
    assert not torch.equal(agent.net.contexts[M], start)  # the start context still learns
    other = SkillActionSAC(CHAIN, seed=0, **TINY).learn(12)
    other.switch_task(CHAIN_TERMINATING)
    assert other.frozen == ("skills",) and other.replay.size == 0


def test_learn_in_parts_and_checkpoint_restore_are_bit_identical(tmp_path):
    hp = {**TINY, "learning_starts": 20, "log_every": 16}
    whole = SkillActionSAC(MUJOCO, seed=1, **hp).learn(90)
    first = SkillActionSAC(MUJOCO, seed=1, **hp).learn(41)
    first.save(tmp_path / "agent.pt")
    first.close()
    resumed = SkillActionSAC.load(tmp_path / "agent.pt")
    assert np.array_equal(resumed.options.previous, first.options.previous)
    resumed.learn(49, reset_num_timesteps=False)
    _assert_same(_state(whole), _state(resumed))
    assert np.array_equal(whole.options.previous, resumed.options.previous)
    whole.close()
    resumed.close()


def test_predict_carries_the_skill():
    agent = SkillActionSAC(MUJOCO, seed=0, **TINY)
    obs = np.zeros((2, agent.obs_dim))
    action, skill = agent.predict(obs, deterministic=True)
    assert action.shape == (2, 1) and skill.shape == (2,) and skill.max() < M
    again, _ = agent.predict(obs, state=skill, episode_start=np.array([True, False]))
    assert again.shape == (2, 1)
    agent.close()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("num_skills", 0),
        ("embed_dim", 0),
        ("skill_entropy_fraction", 1.5),
        ("freeze_skills_on_transfer", "yes"),
        ("batch_size", 0),
    ],
)
def test_bad_configs_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        SkillActionSACConfig.from_dict({field: value})


def test_heads_must_divide_the_embedding():
    with pytest.raises(ConfigError, match="num_heads"):
        SkillActionSACConfig.from_dict({"embed_dim": 5, "num_heads": 2})


@pytest.mark.slow
def test_sa_sac_learns_pendulum():
    """As SAC (tests/rl/test_sac.py): the last 5 of 25 episodes (5000 steps) average above
    −400 (seed 0 measured −120 to −255 from step 4200 on)."""
    agent = SkillActionSAC("Pendulum-v1", seed=0, buffer_size=10_000)
    agent.learn(5000)
    assert np.mean(agent.recent_returns[-5:]) > -400
    agent.close()
