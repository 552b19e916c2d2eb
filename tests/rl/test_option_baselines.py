"""The option machinery of OC, PPOC, AHP+PPO and DAC+PPO: terminations, the mixture, the
stored options, each loss against a reference written from REFERENCE.md, DAC's two MDPs and
OC's target network."""

import math
import re
import time

import numpy as np
import pytest
import torch

from seqpgm.errors import ConfigError
from seqpgm.rl.algos import (
    AHP,
    DAC,
    PPOC,
    DACConfig,
    OptionCritic,
    OptionCriticConfig,
    PPOCConfig,
)
from seqpgm.rl.algos.base import read_checkpoint
from seqpgm.rl.losses import gae, normalize_advantages
from seqpgm.rl.nets import gaussian_log_prob
from seqpgm.rl.option_losses import two_stream_gae
from seqpgm.rl.option_nets import NumpyOptionOutputs
from tests.rl.chain import CHAIN, CHAIN_TERMINATING

BASELINES = [OptionCritic, PPOC, AHP, DAC]
IDS = [cls.algo_name for cls in BASELINES]
K = 4  # options; the start token is K
# option values far apart: the returns of Q_O(s, o) and of Σ π̂ Q_O then differ clearly (the
# initial heads give values ≈ 1e-3, where swapped targets would go unnoticed)
Q_DISTINCT = [1.0, -2.0, 3.0, 0.5]


def _agent(cls, env=CHAIN, num_envs=1, **hparams):
    settings = {"rollout_length": 8, "epochs": 1, "minibatch_size": 8, **hparams}
    return cls(env, seed=0, num_envs=num_envs, **settings)


def _set(agent, beta=None, option_probs=None, q=None, means=None):
    """Make the networks' outputs constant in the state: β(s, o) = beta[o], π_O = option_probs,
    Q_O = q, each option's mean action = means[o] with a negligible std."""
    net = agent.net
    with torch.no_grad():
        if beta is not None:
            net.beta_weight.zero_()
            logits = torch.logit(torch.as_tensor(beta, dtype=torch.float32).expand(K))
            net.beta_bias.copy_(logits.reshape(K, 1, 1))
        if option_probs is not None:
            net.option_head.weight.zero_()
            net.option_head.bias.copy_(torch.tensor(option_probs).log())
        if q is not None:
            net.value_head.weight.zero_()
            values = torch.zeros(net.value_outputs)  # AHP's U_O has the start value last
            values[: len(q)] = torch.tensor(q)
            net.value_head.bias.copy_(values)
        if means is not None:
            net.mean_weight.zero_()
            net.mean_bias.copy_(torch.atanh(torch.tensor(means)).reshape(K, 1, -1))
            net.std_param.fill_(-30.0)


class SpyLogger:
    """Keeps what a run reports: its episodes and the rows of skills.csv."""

    def __init__(self):
        self.episodes, self.rows = [], []

    def episode(self, step, env_index, episode_return, length):
        self.episodes.append((step, env_index, episode_return, length))

    def update(self, step, stats):
        pass

    def skills(self, env_index, episode, t, skill, termination):
        columns = (env_index, episode, t, skill, termination)
        self.rows.extend(zip(*(c.tolist() for c in columns), strict=True))


def _rollout(agent, length):
    agent._start_episodes()
    return agent._collect(length, None)


# -- acting ------------------------------------------------------------------------------------
@pytest.mark.parametrize("env", [CHAIN, CHAIN_TERMINATING])
@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_an_episode_start_always_chooses_a_new_option(cls, env):
    """With β ≈ 0 an option ends only where an episode starts (Chain: every 3 steps)."""
    agent = _agent(cls, env)
    _set(agent, beta=1e-6)
    store = _rollout(agent, 12)
    prev, option = store["prev_option"][:, 0], store["option"][:, 0]
    ended = store["termination"][:, 0]
    starts = torch.tensor([t % 3 == 0 for t in range(12)])
    assert torch.equal(prev == K, starts)  # the start token exactly at episode starts
    assert torch.equal(ended == 1, starts)
    assert torch.equal(option[~starts], prev[~starts])  # kept within the episode
    assert (option < K).all()
    agent.close()


@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_beta_one_chooses_anew_at_every_step(cls):
    """Every step draws a new option: from π_O (OC: ε-greedy over Q_O)."""
    agent = _agent(cls)
    pi = torch.tensor([0.1, 0.2, 0.3, 0.4])
    _set(agent, beta=1 - 1e-6, option_probs=pi.tolist(), q=[0.0, 3.0, 1.0, 2.0])
    store = _rollout(agent, 6000)
    assert (store["termination"] == 1).all()
    frequencies = torch.bincount(store["option"].reshape(-1), minlength=K) / 6000
    if cls is OptionCritic:
        pi = 0.1 / K + 0.9 * torch.eye(K)[1]
    assert ((frequencies - pi).abs() <= 4.5 * (pi * (1 - pi) / 6000).sqrt() + 1e-3).all()
    agent.close()


def _assert_transitions_follow(store, expected):
    """The observed P(o | o⁻) after steps that continue an episode agree with ``expected``
    (K, K) within 4.5 standard errors of each row's count."""
    prev, option = store["prev_option"].reshape(-1), store["option"].reshape(-1)
    continuing = prev < K
    counts = torch.zeros(K, K)
    for p, o in zip(prev[continuing].tolist(), option[continuing].tolist(), strict=True):
        counts[p, o] += 1
    n = counts.sum(1, keepdim=True)
    assert (n >= 30).all(), n
    error = 4.5 * (expected * (1 - expected) / n).sqrt() + 1e-3
    assert ((counts / n - expected).abs() <= error).all(), (counts / n, expected)


@pytest.mark.parametrize("cls", [PPOC, AHP, DAC], ids=["ppoc", "ahp", "dac"])
def test_options_follow_the_mixture_of_eq_2_6(cls):
    """P(o | o⁻) = (1 − β(o⁻))·1[o = o⁻] + β(o⁻)·π_O(o), estimated from 6000 steps."""
    agent = _agent(cls)
    beta, pi = torch.tensor([0.2, 0.3, 0.6, 0.1]), torch.tensor([0.1, 0.2, 0.3, 0.4])
    _set(agent, beta=beta.tolist(), option_probs=pi.tolist())
    expected = (1 - beta[:, None]) * torch.eye(K) + beta[:, None] * pi.expand(K, K)
    _assert_transitions_follow(_rollout(agent, 6000), expected)
    agent.close()


def test_option_critic_chooses_epsilon_greedily_over_q():
    agent = _agent(OptionCritic)
    beta, epsilon = 0.5, 0.1
    _set(agent, beta=beta, q=[0.0, 3.0, 1.0, 2.0], option_probs=[0.7, 0.1, 0.1, 0.1])
    greedy = torch.tensor([0.0, 1.0, 0.0, 0.0])  # π_O is not used: Q_O's argmax is option 1
    choice = epsilon / K + (1 - epsilon) * greedy
    expected = (1 - beta) * torch.eye(K) + beta * choice.expand(K, K)
    _assert_transitions_follow(_rollout(agent, 6000), expected)
    agent.close()


@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_actions_come_from_the_stored_option(cls):
    agent = _agent(cls)
    means = [[-0.6], [-0.2], [0.2], [0.6]]
    _set(agent, beta=0.5, option_probs=[0.25] * 4, means=means)
    store = _rollout(agent, 40)
    assert len(store["option"].unique()) > 1
    expected = torch.tensor(means)[store["option"]]
    torch.testing.assert_close(store["action"], expected, atol=1e-5, rtol=0)
    agent.close()


@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_predict_carries_the_option_and_restarts_it_at_episode_starts(cls):
    agent = _agent(cls)
    _set(agent, beta=1e-6, option_probs=[0.25] * 4)
    obs = np.zeros((6, 3))
    _, state = agent.predict(obs)
    assert state.shape == (6,) and (state < K).all()
    for _ in range(5):  # β ≈ 0: the options are kept
        _, kept = agent.predict(obs, state)
        np.testing.assert_array_equal(kept, state)
    _set(agent, option_probs=[1e-6, 1e-6, 1e-6, 1 - 3e-6], q=[0.0, 0.0, 0.0, 1.0])
    start = np.array([True, False, True, False, False, False])
    _, restarted = agent.predict(obs, state, episode_start=start, deterministic=True)
    assert (restarted[start] == 3).all()  # chosen anew (π_O and Q_O both favour option 3)
    np.testing.assert_array_equal(restarted[~start], state[~start])
    agent.close()


@pytest.mark.parametrize("cls", [PPOC, OptionCritic], ids=["ppoc", "oc"])
def test_predict_chooses_new_options_as_acting_does(cls):
    """Where an option ends, predict draws from π_O (OC: ε-greedy over Q_O); deterministic
    predict takes the best option of each row."""
    agent = _agent(cls)
    pi = [0.1, 0.2, 0.3, 0.4]
    _set(agent, beta=1 - 1e-6, option_probs=pi, q=[0.0, 3.0, 1.0, 2.0])
    _, options = agent.predict(np.zeros((4000, 3)))
    frequencies = np.bincount(options, minlength=K) / 4000
    greedy = np.full(K, 0.1 / K) + 0.9 * np.eye(K)[1]  # OC: ε = 0.1, Q_O's best is 1
    expected = greedy if cls is OptionCritic else np.array(pi)
    np.testing.assert_allclose(frequencies, expected, atol=0.03)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():  # the best option now depends on the state
        head = agent.net.value_head if cls is OptionCritic else agent.net.option_head
        head.weight.copy_(20 * torch.randn(head.weight.shape, generator=generator))
    obs = torch.randn(20, 3, generator=generator).numpy()
    with torch.no_grad():
        out = agent.net(torch.from_numpy(agent.normalizer.normalize(obs.astype(np.float64))))
    scores = out.values if cls is OptionCritic else out.option_logits
    best = scores.argmax(-1).numpy()
    assert len(set(best.tolist())) > 1
    np.testing.assert_array_equal(agent.predict(obs, deterministic=True)[1], best)
    agent.close()


@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_deterministic_predict_ends_the_options_whose_beta_is_above_one_half(cls):
    agent = _agent(cls)
    _set(agent, beta=[0.9, 0.1, 0.5, 0.7], option_probs=[1e-6, 1 - 2e-6, 1e-6, 1e-6])
    _set(agent, q=[0.0, 1.0, 0.0, 0.0])  # option 1 is the best for π_O and for Q_O
    previous = np.array([0, 1, 2, 3])
    _, options = agent.predict(np.zeros((4, 3)), previous, deterministic=True)
    # 0 and 3 end (β > ½) and restart at option 1; 1 continues; 2 ties at β = ½ and continues
    np.testing.assert_array_equal(options, [1, 1, 2, 1])
    _, kept = agent.predict(np.zeros((4, 3)), np.array([1, 1, 2, 2]), deterministic=True)
    np.testing.assert_array_equal(kept, [1, 1, 2, 2])
    agent.close()


@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_predict_samples_from_its_own_generator(cls):
    agent = _agent(cls)
    _set(agent, beta=[0.9, 0.1, 0.5, 0.7], option_probs=[0.25] * 4)
    obs, previous = np.zeros((300, 3)), np.tile([0, 1, 2, 3], 75)
    draws = []
    for global_seed in (1, 2):
        agent.predict_generator.manual_seed(7)
        torch.manual_seed(global_seed)  # the global stream plays no part
        draws.append(agent.predict(obs, previous))
    np.testing.assert_array_equal(draws[0][1], draws[1][1])
    np.testing.assert_array_equal(draws[0][0], draws[1][0])
    ended = draws[0][1] != previous
    assert 0.2 < ended.mean() < 0.8  # options did end and continue: the draws mattered
    # actions are sampled around the option's mean, not the mean itself
    kept_options = np.full(300, 1)
    _set(agent, beta=1e-6)
    first, _ = agent.predict(obs, kept_options)
    second, _ = agent.predict(obs, kept_options)
    assert not np.array_equal(first, second)
    agent.close()


@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_the_termination_rate_counts_ends_among_steps_that_continue_an_episode(cls):
    agent = (
        _agent(cls, rollout_length=30, iteration_rollouts=1)
        if cls is OptionCritic
        else (_agent(cls, rollout_length=30))
    )
    _set(agent, beta=0.5)
    stats = []
    batches = []
    original = agent._collect

    def collect(length, logger):
        batch = original(length, logger)
        batches.append(batch)
        return batch

    agent._collect = collect
    agent.learn(30, callback=lambda _, s: stats.append(s))
    (batch,) = batches
    continuing = batch["prev_option"] != K
    expected = float(batch["termination"][continuing].mean())
    assert 0.2 < expected < 0.8
    assert stats[0]["termination_rate"] == pytest.approx(expected)


# -- what the rollout stores --------------------------------------------------------------------
def _outputs(agent, store):
    obs = store["obs"].reshape(-1, agent.obs_dim)
    with torch.no_grad():
        return agent.net(obs)


def _gaussian_at(out, option, action):
    rows = torch.arange(option.numel())
    return gaussian_log_prob(action, out.mean[rows, option], out.std[option])


def _reference_mixture(out, prev):
    """π̂ row by row, written out from eq. 2.6."""
    pi = out.option_logits.softmax(-1)
    rows = []
    for i, p in enumerate(prev.tolist()):
        if p == K:
            rows.append(pi[i])
        else:
            b = out.beta[i, p]
            rows.append((1 - b) * torch.eye(K)[p] + b * pi[i])
    return torch.stack(rows)


@pytest.mark.parametrize("env", [CHAIN, CHAIN_TERMINATING])
def test_ppoc_stores_the_log_prob_and_q_of_the_stored_option(env):
    agent = _agent(PPOC, env)
    store = _rollout(agent, 24)
    out, option = _outputs(agent, store), store["option"].reshape(-1)
    action = store["action"].reshape(-1, 1)
    torch.testing.assert_close(store["log_prob"].reshape(-1), _gaussian_at(out, option, action))
    rows = torch.arange(option.numel())
    torch.testing.assert_close(store["value"].reshape(-1), out.values[rows, option])


def test_ahp_stores_the_joint_log_prob_and_u_of_the_previous_option():
    agent = _agent(AHP)
    _set(agent, beta=0.4)
    store = _rollout(agent, 24)
    out = _outputs(agent, store)
    prev, option = store["prev_option"].reshape(-1), store["option"].reshape(-1)
    ended = store["termination"].reshape(-1)
    gaussian = _gaussian_at(out, option, store["action"].reshape(-1, 1))
    log_pi = out.option_logits.log_softmax(-1)
    expected = []
    for i in range(option.numel()):
        if prev[i] == K:
            expected.append(log_pi[i, option[i]] + gaussian[i])
        elif ended[i] == 1:
            b = out.beta[i, prev[i]]
            expected.append(b.log() + log_pi[i, option[i]] + gaussian[i])
        else:
            assert option[i] == prev[i]
            expected.append((1 - out.beta[i, prev[i]]).log() + gaussian[i])
    torch.testing.assert_close(store["log_prob"].reshape(-1), torch.stack(expected))
    assert out.values.shape[1] == K + 1  # U_O(s, o⁻) and U_O(s, start)
    rows = torch.arange(prev.numel())
    torch.testing.assert_close(store["value"].reshape(-1), out.values[rows, prev])


def test_dac_stores_both_mdps_log_probs_and_values():
    agent = _agent(DAC)
    _set(agent, beta=0.4)
    store = _rollout(agent, 24)
    out = _outputs(agent, store)
    prev, option = store["prev_option"].reshape(-1), store["option"].reshape(-1)
    rows = torch.arange(option.numel())
    mixture = _reference_mixture(out, prev)
    torch.testing.assert_close(store["high_log_prob"].reshape(-1), mixture[rows, option].log())
    torch.testing.assert_close(store["high_value"].reshape(-1), (mixture * out.values).sum(-1))
    gaussian = _gaussian_at(out, option, store["action"].reshape(-1, 1))
    torch.testing.assert_close(store["low_log_prob"].reshape(-1), gaussian)
    torch.testing.assert_close(store["low_value"].reshape(-1), out.values[rows, option])


@pytest.mark.parametrize("cls", [PPOC, DAC], ids=["ppoc", "dac"])
def test_truncations_and_rollout_ends_bootstrap_from_the_mixture_value(cls):
    """V(s, o) = Σ π̂(o' | s, o) Q_O(s, o') with o the option just used."""
    agent = _agent(cls)
    _set(agent, beta=0.3, option_probs=[0.1, 0.2, 0.3, 0.4], q=[1.0, 2.0, 3.0, 4.0])
    agent._start_episodes()
    store = agent._collect(2, None)  # the Chain episode (3 steps) goes on
    last = store["option"][-1]
    pi = torch.tensor([0.1, 0.2, 0.3, 0.4])
    mixture = 0.7 * torch.eye(K)[last] + 0.3 * pi
    expected = (mixture * torch.tensor([1.0, 2.0, 3.0, 4.0])).sum(-1)
    torch.testing.assert_close(store["last_value"], expected)


def test_ahp_bootstraps_from_u_of_the_option_just_used():
    agent = _agent(AHP)
    _set(agent, q=[1.0, 2.0, 3.0, 4.0, 5.0])
    agent._start_episodes()
    store = agent._collect(2, None)
    expected = torch.tensor([1.0, 2.0, 3.0, 4.0])[store["option"][-1]]
    torch.testing.assert_close(store["last_value"], expected)


# -- the losses against references --------------------------------------------------------------
def _captured_batches(agent, length=24):
    """Collect a rollout and run its update, keeping what the update handed each epochs loop.

    The update runs through autograd here, so that the captured loss functions return the loss
    itself (tests/rl/test_option_gradients.py checks the hand-written path against them)."""
    agent.analytic_gradients = False
    store = _rollout(agent, length)
    calls = []
    original = agent._train_epochs

    def capture(batch, loss, names, epochs=None):
        calls.append((batch, loss, names, epochs))
        return original(batch, loss, names, epochs)

    agent._train_epochs = capture
    agent._last_stats = agent._update(store)
    return store, calls


def _clip_objective(log_prob, old, advantage, clip=0.2):
    ratio = (log_prob - old).exp()
    return -torch.minimum(ratio * advantage, ratio.clamp(1 - clip, 1 + clip) * advantage).mean()


def _loss_of(agent, loss_fn, batch):
    with torch.no_grad():
        loss, _ = loss_fn(batch)
    return loss


def _perturbed(agent):
    """Move every parameter a little, so that ratios differ from 1 in the losses."""
    generator = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for p in agent.net.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=generator))


def test_ppoc_loss_matches_its_reference():
    agent = _agent(PPOC, CHAIN_TERMINATING, entropy_coef=0.05)
    _set(agent, beta=0.4, q=Q_DISTINCT)
    store, calls = _captured_batches(agent)
    ((batch, loss_fn, _, _),) = calls
    advantages, returns = gae(
        store["reward"], store["value"], store["done"], store["last_value"], 0.99, 0.95
    )
    torch.testing.assert_close(batch["advantage"], normalize_advantages(advantages.reshape(-1)))
    torch.testing.assert_close(batch["return"], returns.reshape(-1))
    _perturbed(agent)
    with torch.no_grad():
        out = agent.net(batch["obs"])
    option, prev, adv = batch["option"], batch["prev_option"], batch["advantage"]
    rows = torch.arange(option.numel())
    policy = _clip_objective(_gaussian_at(out, option, batch["action"]), batch["old_log_prob"], adv)
    log_pi = out.option_logits.log_softmax(-1)
    option_pg = -(log_pi[rows, option] * adv).mean()
    option_entropy = -(log_pi.exp() * log_pi).sum(-1).mean()
    q = out.values
    v = (log_pi.exp() * q).sum(-1)
    term = []
    for i, p in enumerate(prev.tolist()):
        term.append(0.0 if p == K else out.beta[i, p] * (q[i, p] - v[i] + 0.01))
    termination = torch.stack([torch.as_tensor(t) for t in term]).mean()
    value = (q[rows, option] - batch["return"]).pow(2).mean()
    gaussian_entropy = (0.5 + 0.5 * math.log(2 * math.pi) + out.std[option].log()).sum(-1)
    expected = (
        policy
        + option_pg
        + termination
        + 0.5 * value
        - 0.01 * option_entropy
        - 0.05 * gaussian_entropy.mean()
    )
    torch.testing.assert_close(_loss_of(agent, loss_fn, batch), expected)


def test_ahp_loss_matches_its_reference():
    agent = _agent(AHP, CHAIN_TERMINATING, entropy_coef=0.05)
    _set(agent, beta=0.4, q=Q_DISTINCT)
    store, calls = _captured_batches(agent)
    ((batch, loss_fn, _, _),) = calls
    _, returns = gae(
        store["reward"], store["value"], store["done"], store["last_value"], 0.99, 0.95
    )
    torch.testing.assert_close(batch["return"], returns.reshape(-1))
    _perturbed(agent)
    with torch.no_grad():
        out = agent.net(batch["obs"])
    prev, option, ended = batch["prev_option"], batch["option"], batch["termination"]
    gaussian = _gaussian_at(out, option, batch["action"])
    log_pi = out.option_logits.log_softmax(-1)
    joint = []
    for i in range(option.numel()):
        if prev[i] == K:
            joint.append(log_pi[i, option[i]] + gaussian[i])
        elif ended[i] == 1:
            joint.append(out.beta[i, prev[i]].log() + log_pi[i, option[i]] + gaussian[i])
        else:
            joint.append((1 - out.beta[i, prev[i]]).log() + gaussian[i])
    policy = _clip_objective(torch.stack(joint), batch["old_log_prob"], batch["advantage"])
    rows = torch.arange(prev.numel())
    value = (out.values[rows, prev] - batch["return"]).pow(2).mean()
    entropy = (0.5 + 0.5 * math.log(2 * math.pi) + out.std[option].log()).sum(-1).mean()
    expected = policy + 0.5 * value - 0.05 * entropy
    torch.testing.assert_close(_loss_of(agent, loss_fn, batch), expected)


def test_dac_runs_both_mdps_five_epochs_each_in_random_order_with_their_own_targets():
    agent = _agent(DAC, CHAIN_TERMINATING, epochs=5)
    _set(agent, beta=0.4, q=Q_DISTINCT)
    orders = []
    for _ in range(8):
        store, calls = _captured_batches(agent)
        assert [epochs for *_, epochs in calls] == [5, 5]
        names = [names for _, _, names, _ in calls]
        orders.append("high" if "high_policy_loss" in names[0] else "low")
        assert agent._last_stats["high_first"] == float(orders[-1] == "high")
        batches = {("high" if "high_policy_loss" in n else "low"): b for b, _, n, _ in calls}
        high_adv, high_ret, low_adv, low_ret = two_stream_gae(
            store["reward"],
            store["done"],
            store["high_value"],
            store["low_value"],
            store["last_value"],
            0.99,
            0.95,
        )
        assert (high_ret - low_ret).abs().max() > 0.1  # the two targets are told apart
        torch.testing.assert_close(batches["high"]["return"], high_ret.reshape(-1))
        torch.testing.assert_close(batches["low"]["return"], low_ret.reshape(-1))
        torch.testing.assert_close(
            batches["high"]["advantage"], normalize_advantages(high_adv.reshape(-1))
        )
        torch.testing.assert_close(
            batches["low"]["advantage"], normalize_advantages(low_adv.reshape(-1))
        )
    assert set(orders) == {"high", "low"}  # the order is drawn, not fixed


def test_dac_losses_match_their_references():
    agent = _agent(DAC, CHAIN_TERMINATING, entropy_coef=0.05)
    _set(agent, beta=0.4, q=Q_DISTINCT)
    _, calls = _captured_batches(agent)
    batches = {("high" if "high_policy_loss" in n else "low"): (b, f) for b, f, n, _ in calls}
    _perturbed(agent)
    high, high_loss = batches["high"]
    with torch.no_grad():
        out = agent.net(high["obs"])
    rows = torch.arange(high["option"].numel())
    mixture = _reference_mixture(out, high["prev_option"])
    log_prob = mixture[rows, high["option"]].log()
    policy = _clip_objective(log_prob, high["old_log_prob"], high["advantage"])
    entropy = -(mixture * mixture.log()).sum(-1).mean()
    # V(s, o⁻) weighs the current Q_O with the rollout's mixture, regressed on the high return
    value = ((high["old_mixture"] * out.values).sum(-1) - high["return"]).pow(2).mean()
    expected = policy + 0.5 * value - 0.01 * entropy
    torch.testing.assert_close(_loss_of(agent, high_loss, high), expected)

    low, low_loss = batches["low"]
    with torch.no_grad():
        out = agent.net(low["obs"])
    option = low["option"]
    gaussian = _gaussian_at(out, option, low["action"])
    policy = _clip_objective(gaussian, low["old_log_prob"], low["advantage"])
    value = (out.values[rows, option] - low["return"]).pow(2).mean()
    entropy = (0.5 + 0.5 * math.log(2 * math.pi) + out.std[option].log()).sum(-1).mean()
    expected = policy + 0.5 * value - 0.05 * entropy
    torch.testing.assert_close(_loss_of(agent, low_loss, low), expected)


def test_option_critic_update_matches_its_reference():
    """Loss and gradient of one A2C step: n-step returns, the intra-option policy gradient
    with a fixed advantage, the entropy bonus, the termination loss, the critic."""
    agent = _agent(OptionCritic, CHAIN_TERMINATING, rollout_length=5)
    _set(agent, beta=0.4, q=[1.0, -1.0, 0.5, 2.0])
    _perturbed(agent)  # Q_O then differs from row to row
    store = _rollout(agent, 5)
    out = agent.net(store["obs"].reshape(5, -1))
    returns = torch.zeros(5)
    running = store["last_value"][0]
    for t in range(4, -1, -1):
        running = store["reward"][t, 0] + 0.99 * (1 - store["done"][t, 0]) * running
        returns[t] = running
    option, prev = store["option"][:, 0], store["prev_option"][:, 0]
    rows = torch.arange(5)
    q = out.values
    gaussian = _gaussian_at(out, option, store["action"][:, 0])
    advantage = (returns - q[rows, option]).detach()
    std = out.std[option]
    entropy = (0.5 + 0.5 * math.log(2 * math.pi) + std.log()).sum(-1).mean()
    v = 0.9 * q.max(-1).values + 0.1 * q.mean(-1)
    term = torch.stack(
        [
            torch.zeros(()) if p == K else out.beta[i, p] * (q[i, p] - v[i] + 0.01).detach()
            for i, p in enumerate(prev.tolist())
        ]
    ).mean()
    expected = (
        -(gaussian * advantage).mean()
        - 0.01 * entropy
        + term
        + 0.5 * (q[rows, option] - returns).pow(2).mean()
    )
    captured = []
    agent._clip_and_step = captured.append  # keep the loss, take no step
    agent._update_once(store, agent._minibatch_loss)  # the autograd step
    (loss,) = captured
    torch.testing.assert_close(loss, expected)
    params = list(agent.net.parameters())
    for got, want in zip(
        torch.autograd.grad(loss, params, allow_unused=True, retain_graph=True),
        torch.autograd.grad(expected, params, allow_unused=True),
        strict=True,
    ):
        if want is None:
            assert got is None or not got.any()
        else:
            torch.testing.assert_close(got, want)


def test_option_critic_bootstraps_from_the_target_network_and_syncs_it():
    agent = _agent(OptionCritic, rollout_length=4, target_sync_steps=8, iteration_rollouts=1)
    initial = {k: v.clone() for k, v in agent.net.state_dict().items()}
    agent.learn(4)  # one update: no sync yet
    assert all(torch.equal(v, initial[k]) for k, v in agent.target_net.state_dict().items())
    assert not all(torch.equal(v, initial[k]) for k, v in agent.net.state_dict().items())
    # the bootstrap is U = (1 − β) Q(s, o) + β max Q of the target network
    with torch.no_grad():
        agent.target_net.value_head.weight.zero_()
        agent.target_net.value_head.bias.copy_(torch.tensor([1.0, 2.0, 3.0, 4.0]))
        agent.target_net.beta_weight.zero_()
        agent.target_net.beta_bias.fill_(0.0)  # β = 0.5
    agent._target_sampler = None  # its numpy copy is made at a sync: edited by hand here
    obs = torch.zeros(1, agent.obs_dim)
    for option in range(K):
        agent.options.previous[0] = option
        expected = 0.5 * (option + 1.0) + 0.5 * 4.0
        value = agent._state_value(obs, np.arange(1))
        torch.testing.assert_close(value, torch.tensor([expected]))
    agent.learn(4, reset_num_timesteps=False)  # 8 vector steps: synced after this update
    synced = {k: v.clone() for k, v in agent.net.state_dict().items()}
    for name, value in synced.items():
        assert torch.equal(agent.target_net.state_dict()[name], value), name
    agent.learn(4, reset_num_timesteps=False)  # 12: the target waits for step 16
    for name, value in agent.target_net.state_dict().items():
        assert torch.equal(value, synced[name]), name
    agent.learn(4, reset_num_timesteps=False)
    for name, value in agent.net.state_dict().items():
        assert torch.equal(agent.target_net.state_dict()[name], value), name


def _target_u(agent, obs, env_index=None):
    """U(s, o) of the torch target network, o the current options of the envs ``env_index``
    (default: all)."""
    with torch.no_grad():
        out = agent.target_net(obs)
    previous = agent.options.previous
    option = torch.from_numpy(previous if env_index is None else previous[env_index])
    rows = torch.arange(option.numel())
    beta = out.beta[rows, option]
    return (1 - beta) * out.values[rows, option] + beta * out.values.max(-1).values


def test_option_critic_bootstrap_follows_every_sync_and_a_load(tmp_path):
    """The bootstrap's numpy copy of the target network is remade at each sync and on load:
    never a stale target."""
    agent = _agent(OptionCritic, rollout_length=4, target_sync_steps=8, iteration_rollouts=1)
    obs = torch.randn(1, agent.obs_dim, generator=torch.Generator().manual_seed(0))
    agent.learn(4)
    agent.options.previous[0] = 2
    before = agent._state_value(obs, np.arange(1))
    torch.testing.assert_close(before, _target_u(agent, obs))
    both = torch.cat([obs, -3 * obs])  # two states (of one env): each row's own max over Q_O
    index = np.zeros(2, dtype=np.int64)
    torch.testing.assert_close(agent._state_value(both, index), _target_u(agent, both, index))
    agent.learn(4, reset_num_timesteps=False)  # synced
    agent.options.previous[0] = 2
    after = agent._state_value(obs, np.arange(1))
    torch.testing.assert_close(after, _target_u(agent, obs))
    assert not torch.equal(after, before)
    agent.learn(8, reset_num_timesteps=False)  # synced again, then saved
    agent.save(tmp_path / "oc")
    other = _agent(OptionCritic, rollout_length=4, target_sync_steps=8, iteration_rollouts=1)
    other.options.previous[0] = 1
    other._state_value(obs, np.arange(1))  # its own target's copy, made before the restore
    other.restore(read_checkpoint(tmp_path / "oc"))
    other.options.previous[0] = 1
    torch.testing.assert_close(other._state_value(obs, np.arange(1)), _target_u(other, obs))
    agent.close()
    other.close()


@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_several_envs_keep_and_log_their_own_options(cls):
    settings = {"rollout_length": 4, "iteration_rollouts": 2} if cls is OptionCritic else {}
    agent = _agent(cls, CHAIN_TERMINATING, num_envs=2, **settings)
    log = SpyLogger()
    stats = []
    try:  # two envs run in worker processes: close them even when a check fails
        agent.learn(16, logger=log, callback=lambda _, s: stats.append(s))
    finally:
        agent.close()
    assert agent.options.previous.shape == (2,) and agent.num_timesteps == 16
    assert sum(s["rollout_steps"] for s in stats) == 16
    for s in stats:  # steps per second count the steps of both envs
        spent = s["rollout_seconds"] + s["update_seconds"]
        assert s["rollout_steps"] / s["steps_per_second"] == pytest.approx(spent, rel=0.05)
    assert len(log.rows) == 16  # 8 steps of each env, 3 per episode
    for env in (0, 1):
        mine = [(episode, t) for e, episode, t, *_ in log.rows if e == env]
        assert mine == [(i // 3, i % 3) for i in range(8)]


def test_option_critic_chooses_per_env():
    """ε-greedy per row: the greedy option of each env's Q_O, or its own uniform draw."""
    agent = _agent(OptionCritic)
    values = np.array([[0.0, 3.0, 1.0, 2.0], [5.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 9.0]])
    gumbel = np.array([[0.0, 0.0, 7.0, 0.0], [0.0, 0.0, 0.0, 7.0], [7.0, 0.0, 0.0, 0.0]])
    out = NumpyOptionOutputs(None, None, None, None, values.astype(np.float32))
    greedy = agent._choose(out, {"epsilon": np.full(3, 0.5), "option": gumbel})
    np.testing.assert_array_equal(greedy, [1, 0, 3])
    explore = agent._choose(out, {"epsilon": np.array([0.05, 0.5, 0.0]), "option": gumbel})
    np.testing.assert_array_equal(explore, [2, 0, 0])
    agent.close()


def test_option_critic_iterations_average_their_rollouts_and_end_on_the_step(monkeypatch):
    agent = _agent(OptionCritic, rollout_length=4, iteration_rollouts=3)
    calls = []

    def fake_update(batch, step):
        calls.append(batch["reward"].shape[0])
        return torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=torch.float64) * len(calls)

    agent._update_once = fake_update  # instant: the iterations' time is the rollouts'
    collect = agent._collect
    # a clock that only a rollout moves (one second each): the timings are exact, whatever
    # else the machine is doing
    clock = [0.0]
    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])

    def slow_collect(length, logger):
        clock[0] += 1.0
        return collect(length, logger)

    agent._collect = slow_collect
    stats = []
    agent.learn(18, callback=lambda _, s: stats.append(s))
    assert calls == [4, 4, 4, 4, 2]  # iterations of 12 steps, then 6: its last rollout is short
    assert agent.num_timesteps == 18 and agent.num_updates == 2
    assert [s["rollout_steps"] for s in stats] == [12, 6]
    assert [s["gradient_steps"] for s in stats] == [3, 2]
    assert stats[0]["policy_loss"] == 2.0 and stats[0]["entropy"] == 8.0  # mean of 1, 2, 3
    assert stats[1]["termination_loss"] == 9.0  # 2 × mean of 4, 5
    for s in stats:  # every rollout's time counted, and only theirs
        assert s["rollout_seconds"] == s["gradient_steps"] and s["update_seconds"] == 0.0
        assert s["steps_per_second"] == s["rollout_steps"] / s["rollout_seconds"]


def test_option_critic_logs_every_step_of_its_short_rollouts():
    agent = _agent(OptionCritic, rollout_length=5, iteration_rollouts=4)
    log = SpyLogger()
    agent.learn(40, logger=log)
    episodes = [(step, ret, length) for step, _, ret, length in log.episodes]
    rows = [(t, skill, ended) for _, _, t, skill, ended in log.rows]
    assert episodes == [(3 * (i + 1), 6.0, 3) for i in range(13)]  # Chain: rewards 1 + 2 + 3
    assert len(rows) == 40
    assert [t for t, *_ in rows] == [i % 3 for i in range(40)]  # Chain: 3-step episodes
    assert all(ended == 1 for t, _, ended in rows if t == 0)


def test_an_option_critic_iteration_of_episode_starts_has_no_termination_rate():
    agent = _agent(OptionCritic, rollout_length=4, iteration_rollouts=2)
    agent._termination_counts = lambda batch: (0, 0)  # every step starts an episode
    stats = []
    agent.learn(8, callback=lambda _, s: stats.append(s))
    assert math.isnan(stats[0]["termination_rate"])


@pytest.mark.parametrize("cls", BASELINES, ids=IDS)
def test_constructor_defaults(cls):
    agent = cls(CHAIN)
    assert (agent.seed, agent.num_envs, agent.options.previous.shape) == (0, 1, (1,))
    agent.close()


def test_the_termination_rate_of_a_rollout_of_episode_starts_is_nan():
    agent = _agent(PPOC)
    batch = {"prev_option": torch.full((3, 1), K), "termination": torch.ones(3, 1)}
    assert math.isnan(agent._termination_rate(batch))


# -- configuration -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("cls", "key", "value", "fragment"),
    [
        (PPOC, "num_options", 0, "num_options must be a positive integer"),
        (AHP, "num_options", True, "num_options must be a positive integer"),
        (PPOC, "option_entropy_coef", -0.1, "option_entropy_coef must be a number ≥ 0"),
        (PPOC, "termination_reg", float("nan"), "termination_reg must be a number ≥ 0"),
        (DAC, "option_entropy_coef", "0.01", "option_entropy_coef must be a number ≥ 0"),
        (OptionCritic, "epsilon", 1.5, "epsilon must be in [0, 1]"),
        (OptionCritic, "epsilon", -0.1, "epsilon must be in [0, 1]"),
        (OptionCritic, "termination_reg", -1, "termination_reg must be a number ≥ 0"),
        (OptionCritic, "target_sync_steps", 0, "target_sync_steps must be a positive integer"),
        (OptionCritic, "iteration_rollouts", 2.5, "iteration_rollouts must be a positive"),
    ],
)
def test_bad_option_configs_are_config_errors(cls, key, value, fragment):
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        cls(CHAIN, seed=0, **{key: value})


def test_option_defaults_are_dacs():
    assert PPOCConfig().option_entropy_coef == 0.01 and PPOCConfig().termination_reg == 0.01
    assert DACConfig().epochs == 5 and DACConfig().option_entropy_coef == 0.01
    oc = OptionCriticConfig()
    assert (oc.rollout_length, oc.epsilon, oc.termination_reg) == (5, 0.1, 0.01)
    assert (oc.entropy_coef, oc.target_sync_steps, oc.iteration_rollouts) == (0.01, 1000, 400)
    for config in (PPOCConfig(), DACConfig(), oc):
        assert config.num_options == 4 and config.activation == "tanh"
    assert OptionCritic(CHAIN, seed=0, epsilon=0, termination_reg=0).config.epsilon == 0
    assert OptionCritic(CHAIN, seed=0, epsilon=1).config.epsilon == 1  # uniform choices
    single = PPOC(CHAIN, seed=0, num_options=1)
    assert single.options.start_token == 1 and single.net.num_options == 1
