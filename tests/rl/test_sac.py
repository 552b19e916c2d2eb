"""Flat SAC and the off-policy core: losses against hand computations and autograd of the
written equations, the replay buffer, targets, determinism and resume, config checks."""

import math

import numpy as np
import pytest
import torch
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from seqpgm.errors import ConfigError, InputError
from seqpgm.rl.algos import SAC, OffPolicyConfig
from seqpgm.rl.algos.off_policy import ReplayBuffer
from seqpgm.rl.sac_losses import squashed_gaussian, temperature_loss
from tests.rl.chain import CHAIN, CHAIN_TERMINATING

TINY = {"hidden": [8, 8], "batch_size": 4, "buffer_size": 64, "learning_starts": 8}
MUJOCO = "InvertedPendulum-v5"


def reference_log_prob(mean, log_std, action):
    """log π(a) of tanh(N(mean, std)) by torch.distributions (an independent implementation)."""
    dist = TransformedDistribution(Normal(mean, log_std.exp()), [TanhTransform()])
    return dist.log_prob(action).sum(-1)


def twin_q_reference(critic, inputs):
    """Each twin critic by its own explicit layer products: (K, B)."""
    outputs = []
    for k in range(critic.count):
        x = inputs
        for layer in range(critic.num_layers):
            w, b = getattr(critic, f"weight_{layer}")[k], getattr(critic, f"bias_{layer}")[k, 0]
            x = x @ w + b
            if layer < critic.num_layers - 1:
                x = torch.relu(x)
        outputs.append(x.squeeze(-1))
    return torch.stack(outputs)


def batch_of(agent, rows=4, seed=0):
    """A replay batch with a continuing, a terminated and a truncated (bootstrapped) row."""
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(rows, agent.obs_dim, generator=g),
        "action": torch.rand(rows, agent.action_dim, generator=g) * 2 - 1,
        "reward": torch.tensor([1.0, -2.0, 0.5, 3.0])[:rows],
        "next_obs": torch.randn(rows, agent.obs_dim, generator=g),
        "bootstrap": torch.tensor([1.0, 0.0, 1.0, 0.0])[:rows],
    }


def test_squashed_gaussian_log_prob_and_gradients_match_torch_distributions():
    g = torch.Generator().manual_seed(1)
    mean = torch.randn(5, 3, generator=g, requires_grad=True)
    log_std = (torch.randn(5, 3, generator=g) * 0.5).requires_grad_()
    noise = torch.randn(5, 3, generator=g)
    action, log_prob = squashed_gaussian(mean, log_std, noise)
    u = mean + log_std.exp() * noise
    assert torch.allclose(action, torch.tanh(u))
    reference = reference_log_prob(mean, log_std, torch.tanh(u))
    assert torch.allclose(log_prob, reference, atol=1e-5)
    # the plain formula log N(u) − Σ log(1 − tanh² u), where it does not cancel
    plain = Normal(mean, log_std.exp()).log_prob(u).sum(-1) - torch.log1p(
        -(torch.tanh(u) ** 2)
    ).sum(-1)
    assert torch.allclose(log_prob, plain, atol=1e-4)
    # the total derivative through the reparameterised draw
    ours = torch.autograd.grad(log_prob.sum(), [mean, log_std])
    u_ref = mean + log_std.exp() * noise
    theirs = torch.autograd.grad(
        (
            Normal(mean, log_std.exp()).log_prob(u_ref) - torch.log1p(-(torch.tanh(u_ref) ** 2))
        ).sum(),
        [mean, log_std],
    )
    for a, b in zip(ours, theirs, strict=True):
        assert torch.allclose(a, b, atol=1e-4)


def test_critic_target_against_a_hand_computation():
    agent = SAC(CHAIN, seed=0, **TINY, gamma=0.9, init_alpha=0.3)
    batch = batch_of(agent)
    noise = torch.randn(2, 4, agent.action_dim, generator=torch.Generator().manual_seed(2))
    # move the online critics away from the targets, so that a swapped critic shows
    with torch.no_grad():
        for p in agent.net.critic.parameters():
            p.add_(0.3 * torch.randn_like(p))
    target = agent.losses(batch, noise)["target"]
    with torch.no_grad():
        mean, log_std = agent.net.actor(batch["next_obs"])
        a = torch.tanh(mean + log_std.exp() * noise[0])
        log_pi = reference_log_prob(mean, log_std, a)
        q = twin_q_reference(agent.target.critic, torch.cat([batch["next_obs"], a], -1))
        soft = q.min(0).values - 0.3 * log_pi
    expected = [
        1.0 + 0.9 * soft[0],  # continuing
        -2.0,  # terminated: no bootstrap
        0.5 + 0.9 * soft[2],  # truncated: bootstrapped from the final observation
        3.0,
    ]
    assert torch.allclose(target, torch.stack([torch.as_tensor(e) for e in expected]), atol=1e-5)


def test_the_losses_have_the_gradients_of_the_written_equations():
    """Each loss reaches its own parameters only: the critics' from ½Σ(Q_i − y)², the actor's
    from mean(α log π − min Q) with the critics held constant, log α's from the temperature
    loss."""
    agent = SAC(CHAIN, seed=0, **TINY, init_alpha=0.5, target_entropy=-0.7)
    batch = batch_of(agent, seed=3)
    noise = torch.randn(2, 4, agent.action_dim, generator=torch.Generator().manual_seed(4))
    terms = agent.losses(batch, noise)
    agent._params.grads.zero_()
    (terms["critic_loss"] + terms["actor_loss"] + terms["alpha_loss"]).backward()
    grads = {n: p.grad.clone() for n, p in agent.net.named_parameters()}

    net = agent.net
    critic_params = list(net.critic.parameters())
    actor_params = list(net.actor.parameters())
    y = terms["target"].detach()
    q = twin_q_reference(net.critic, torch.cat([batch["obs"], batch["action"]], -1))
    critic_loss = 0.5 * ((q[0] - y) ** 2).mean() + 0.5 * ((q[1] - y) ** 2).mean()
    critic_ref = torch.autograd.grad(critic_loss, critic_params)
    mean, log_std = net.actor(batch["obs"])
    u = mean + log_std.exp() * noise[1]
    log_pi = reference_log_prob(mean, log_std, torch.tanh(u))
    frozen = [p.detach() for p in critic_params]
    q_pi = twin_q_reference(
        _Frozen(net.critic, frozen), torch.cat([batch["obs"], torch.tanh(u)], -1)
    )
    actor_loss = (0.5 * log_pi - q_pi.min(0).values).mean()
    actor_ref = torch.autograd.grad(actor_loss, actor_params)
    alpha_ref = -(log_pi.detach() + (-0.7)).mean()  # d/dlogα of −logα·(log π + H̄)

    names = dict(net.named_parameters())
    for (name, _), ref in zip(net.critic.named_parameters(), critic_ref, strict=True):
        assert torch.allclose(grads[f"critic.{name}"], ref, atol=1e-5), name
    for (name, _), ref in zip(net.actor.named_parameters(), actor_ref, strict=True):
        assert torch.allclose(grads[f"actor.{name}"], ref, atol=1e-4), name
    assert torch.allclose(grads["log_alpha"], alpha_ref, atol=1e-5)
    assert set(names) == {f"critic.{n}" for n, _ in net.critic.named_parameters()} | {
        f"actor.{n}" for n, _ in net.actor.named_parameters()
    } | {"log_alpha"}


class _Frozen:
    """A TwinQ's shape with other weight tensors (for :func:`twin_q_reference`)."""

    def __init__(self, critic, weights):
        self.count, self.num_layers = critic.count, critic.num_layers
        names = [n for n, _ in critic.named_parameters()]
        for name, weight in zip(names, weights, strict=True):
            setattr(self, name, weight)


def test_temperature_loss_gradient_sign():
    log_alpha = torch.tensor(0.0, requires_grad=True)
    log_prob = torch.tensor([0.5, 1.5])  # entropy −1 below a target of 0: α must grow
    (grad,) = torch.autograd.grad(temperature_loss(log_alpha, log_prob, 0.0), [log_alpha])
    assert grad.item() == pytest.approx(1.0 * -1)  # H − H̄ = −1 − 0
    assert grad < 0  # gradient descent raises log α


@pytest.mark.parametrize(("target_entropy", "rises"), [(50.0, True), (-50.0, False)])
def test_a_gradient_step_moves_alpha_towards_the_target_entropy(target_entropy, rises):
    agent = SAC(CHAIN, seed=0, **{**TINY, "learning_starts": 0}, target_entropy=target_entropy)
    agent.learn(8)
    before = agent.net.log_alpha.item()
    agent._gradient_step()
    assert (agent.net.log_alpha.item() > before) == rises


def test_targets_start_as_copies_and_follow_by_polyak_averaging():
    agent = SAC(CHAIN, seed=0, **TINY, tau=0.25)
    for target, online in agent.target.pairs:
        assert torch.equal(target, online)
        assert target.data_ptr() != online.data_ptr()
    agent.learn(8)
    old = [t.clone() for t, _ in agent.target.pairs]
    agent._gradient_step()
    for (target, online), before in zip(agent.target.pairs, old, strict=True):
        assert torch.allclose(target, 0.75 * before + 0.25 * online.detach(), atol=1e-7)
        assert not torch.equal(target, before)


def test_replay_buffer_wraps_around_and_round_trips():
    buffer = ReplayBuffer(5, {"x": ((2,), np.float32), "k": ((), np.int64)})
    buffer.add({"x": np.arange(6, dtype=np.float32).reshape(3, 2), "k": np.array([0, 1, 2])})
    assert (buffer.size, buffer.position) == (3, 3)
    g = torch.Generator().manual_seed(0)
    assert set(buffer.sample(200, g)["k"].tolist()) == {0, 1, 2}  # only filled rows
    buffer.add({"x": -np.ones((4, 2), np.float32), "k": np.array([3, 4, 5, 6])})
    assert (buffer.size, buffer.position) == (5, 2)
    assert buffer.arrays["k"].tolist() == [5, 6, 2, 3, 4]  # 5 and 6 overwrote the oldest
    copy = ReplayBuffer(5, {"x": ((2,), np.float32), "k": ((), np.int64)})
    copy.load_state_dict(buffer.state_dict())
    assert (copy.size, copy.position) == (5, 2)
    assert all(np.array_equal(copy.arrays[n], buffer.arrays[n]) for n in buffer.arrays)


def test_transitions_store_final_observations_and_bootstrap_flags():
    # Chain: obs after k steps (k, k²/4, 1), reward k; truncated after 3 steps
    agent = SAC(CHAIN, seed=0, **{**TINY, "learning_starts": 100})
    agent.learn(6)
    r = agent.replay
    assert r.arrays["reward"][:6].tolist() == [1, 2, 3, 1, 2, 3]
    assert r.arrays["next_obs"][2].tolist() == [3, 2.25, 1]  # the final obs, not the reset one
    assert r.arrays["obs"][3].tolist() == [0, 0, 1]
    assert r.arrays["bootstrap"][:6].tolist() == [1] * 6  # a time limit is no end of the task
    terminal = SAC(CHAIN, seed=0, **{**TINY, "learning_starts": 100}, time_limit="terminal")
    assert terminal.learn(6).replay.arrays["bootstrap"][:6].tolist() == [1, 1, 0, 1, 1, 0]
    terminating = SAC(CHAIN_TERMINATING, seed=0, **{**TINY, "learning_starts": 100})
    assert terminating.learn(6).replay.arrays["bootstrap"][:6].tolist() == [1, 1, 0, 1, 1, 0]
    assert agent.num_gradient_steps == 0  # learning starts after 100 steps


def test_gradient_steps_start_after_learning_starts():
    agent = SAC(CHAIN, seed=0, **{**TINY, "learning_starts": 10})
    agent.learn(12)
    assert agent.num_gradient_steps == 2  # after steps 11 and 12, as Stable-Baselines3


def _state(agent):
    return (
        [p.detach().clone() for p in agent.net.parameters()],
        [t.clone() for t, _ in agent.target.pairs],
        {n: a[: agent.replay.size].copy() for n, a in agent.replay.arrays.items()},
        list(agent.recent_returns),
        agent.generator.get_state(),
    )


def _assert_same(a, b):
    for x, y in zip(a[0] + a[1], b[0] + b[1], strict=True):
        assert torch.equal(x, y)
    assert all(np.array_equal(a[2][n], b[2][n]) for n in a[2])
    assert a[3] == b[3] and torch.equal(a[4], b[4])


def test_learn_in_parts_and_checkpoint_restore_are_bit_identical(tmp_path):
    hp = {**TINY, "learning_starts": 30, "log_every": 25}
    whole = SAC(MUJOCO, seed=3, **hp).learn(130)
    parts = SAC(MUJOCO, seed=3, **hp).learn(57)  # not a multiple of log_every
    parts.learn(73, reset_num_timesteps=False)
    _assert_same(_state(whole), _state(parts))
    first = SAC(MUJOCO, seed=3, **hp).learn(57)
    first.save(tmp_path / "agent.pt")
    first.close()
    resumed = SAC.load(tmp_path / "agent.pt")
    assert resumed.replay.size == 57 and resumed.num_gradient_steps == 27
    resumed.learn(73, reset_num_timesteps=False)
    _assert_same(_state(whole), _state(resumed))
    for agent in (whole, parts, resumed):
        agent.close()


def test_predict_is_within_bounds_and_does_not_touch_training_draws():
    agent = SAC(MUJOCO, seed=0, **TINY)
    state = agent.generator.get_state()
    obs = np.zeros(agent.obs_dim)
    action, _ = agent.predict(obs)
    high = agent.envs.single_action_space.high
    assert action.shape == (1,) and np.all(np.abs(action) <= high)
    deterministic = [agent.predict(obs, deterministic=True)[0] for _ in range(2)]
    assert np.array_equal(*deterministic)
    assert agent.predict(np.zeros((3, agent.obs_dim)))[0].shape == (3, 1)
    assert torch.equal(agent.generator.get_state(), state)
    with pytest.raises(InputError, match="obs must have 4 values"):
        agent.predict(np.zeros(5))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("batch_size", 0),
        ("buffer_size", -1),
        ("tau", 1.5),
        ("gamma", -0.1),
        ("learning_rate", 0.0),
        ("learning_starts", -1),
        ("gradient_steps", 0),
        ("hidden", []),
        ("activation", "gelu"),
        ("time_limit", "ignore"),
        ("target_entropy", "auto"),
        ("max_grad_norm", 0.0),
        ("init_alpha", -1.0),
        ("log_every", 1.5),
    ],
)
def test_bad_configs_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        OffPolicyConfig.from_dict({field: value})


def test_unknown_config_keys_are_refused():
    with pytest.raises(ConfigError, match="rollout_length"):
        SAC(CHAIN, seed=0, rollout_length=2048)


def test_defaults_are_stable_baselines3s():
    c = OffPolicyConfig()
    assert (c.buffer_size, c.batch_size, c.learning_rate, c.gamma, c.tau) == (
        1_000_000,
        256,
        3e-4,
        0.99,
        0.005,
    )
    assert (c.hidden, c.activation, c.learning_starts, c.gradient_steps) == (
        (256, 256),
        "relu",
        100,
        1,
    )
    agent = SAC(MUJOCO, seed=0, batch_size=4)
    assert agent.target_entropy == -1.0 and math.isclose(agent.net.log_alpha.exp().item(), 1.0)


@pytest.mark.slow
def test_sac_learns_pendulum():
    """SB3's SAC solves Pendulum-v1 in ~5k steps; here: the last 5 of 25 episodes (5000
    steps) average above −400 (seed 0 measured −150 to −260 from step 4200 on)."""
    agent = SAC("Pendulum-v1", seed=0, buffer_size=10_000)
    agent.learn(5000)
    assert np.mean(agent.recent_returns[-5:]) > -400
    agent.close()
