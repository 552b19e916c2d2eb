"""Skill-Action's pieces, with exact values: the two advantage streams (Algorithm 1), what the
update hands its loss, noise, prediction, configuration and saved state."""

import math

import numpy as np
import pytest
import torch

from seqpgm.errors import ConfigError
from seqpgm.rl.algos import SkillAction, SkillActionConfig
from seqpgm.rl.algos import sa as sa_module
from seqpgm.rl.algos._noise import RolloutNoise
from seqpgm.rl.algos._sa_gradients import STAT_NAMES
from seqpgm.rl.algos.sa import skill_action_advantages
from seqpgm.rl.nets import gaussian_log_prob
from tests.rl.chain import CHAIN

TINY = {"rollout_length": 12, "epochs": 1, "minibatch_size": 12}


def _gae_by_hand(rewards, values, dones, last, gamma, lam):
    """The backward recursion for one env with python floats."""
    out, running, next_value = [], 0.0, last
    for t in reversed(range(len(rewards))):
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * not_done * next_value - values[t]
        running = delta + gamma * lam * not_done * running
        out.append(running)
        next_value = values[t]
    return out[::-1]


def test_skill_stream_uses_arrival_values_and_action_stream_uses_q_values():
    """δ^O_t = r_t + γ V[s_{t+1}, ô_t] − V[s_t, ô_{t−1}], δ^A_t = r_t + γ Q_O[s_{t+1}, ô_{t+1}]
    − Q_O[s_t, ô_t]; both bootstrap from V after the last step."""
    reward = torch.tensor([[1.0], [2.0], [4.0]])
    done = torch.tensor([[0.0], [0.0], [0.0]])
    arrival = torch.tensor([[10.0], [20.0], [30.0]])  # V[s_t, ô_{t−1}]
    q = torch.tensor([[-1.0], [-2.0], [-3.0]])  # Q_O[s_t, ô_t]
    last = torch.tensor([100.0])
    skill_adv, action_adv, action_ret = skill_action_advantages(
        reward, done, arrival, q, last, gamma=0.5, lam=1.0
    )
    # λ = 1: A_t = Σ γ^k r_{t+k} + γ^{T−t} last − value_t
    assert skill_adv[:, 0].tolist() == [1 + 1 + 1 + 12.5 - 10, 2 + 2 + 25 - 20, 4 + 50 - 30]
    assert action_adv[:, 0].tolist() == [1 + 1 + 1 + 12.5 + 1, 2 + 2 + 25 + 2, 4 + 50 + 3]
    assert action_ret[:, 0].tolist() == [15.5, 29.0, 54.0]  # advantage + Q_O


def test_skill_action_advantages_against_the_recursion_with_episode_ends():
    g = torch.Generator().manual_seed(0)
    reward, arrival, q = (torch.randn(9, 2, generator=g) for _ in range(3))
    done = torch.zeros(9, 2)
    done[3, 0] = done[6, 1] = 1.0
    last = torch.randn(2, generator=g)
    skill_adv, action_adv, action_ret = skill_action_advantages(
        reward, done, arrival, q, last, gamma=0.9, lam=0.8
    )
    for n in range(2):
        args = (reward[:, n].tolist(), done[:, n].tolist())
        skill = _gae_by_hand(args[0], arrival[:, n].tolist(), args[1], float(last[n]), 0.9, 0.8)
        action = _gae_by_hand(args[0], q[:, n].tolist(), args[1], float(last[n]), 0.9, 0.8)
        np.testing.assert_allclose(skill_adv[:, n], skill, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(action_adv[:, n], action, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(action_ret[:, n], np.add(action, q[:, n].numpy()), rtol=1e-5)


def _normalized(values):
    values = np.asarray(values, dtype=np.float64)
    centred = values - values.mean()
    return centred / (values.std(ddof=1) + 1e-8)


@pytest.mark.parametrize("analytic", [True, False], ids=["hand-written", "autograd"])
def test_update_hands_each_stream_to_its_loss(monkeypatch, analytic):
    """Every minibatch row carries the stored fields of its step and, in the right places, the
    normalised skill and action advantages and the action return of that step."""
    agent = SkillAction(CHAIN, seed=0, **TINY)
    agent.analytic_gradients = analytic
    agent._start_episodes()
    batch = agent._collect(12, None)
    seen, returned = [], []
    if analytic:
        original = sa_module.loss_and_gradients

        def spy(plan, minibatch, *args):
            seen.append(minibatch)
            returned.append(original(plan, minibatch, *args))
            return returned[-1]

        monkeypatch.setattr(sa_module, "loss_and_gradients", spy)
    else:
        original = agent._minibatch_loss

        def spy(minibatch):
            seen.append(minibatch)
            returned.append(original(minibatch))
            return returned[-1]

        monkeypatch.setattr(agent, "_minibatch_loss", spy)
    stats = agent._update(batch)
    [minibatch] = seen  # 12 rows, one minibatch of 12, one epoch
    [(_, values)] = returned
    assert stats == pytest.approx(dict(zip(STAT_NAMES, values.tolist(), strict=True)))
    rewards, dones = batch["reward"][:, 0].tolist(), batch["done"][:, 0].tolist()
    last = float(batch["last_value"][0])
    skill = _gae_by_hand(rewards, batch["arrival_value"][:, 0].tolist(), dones, last, 0.99, 0.95)
    action = _gae_by_hand(rewards, batch["q_value"][:, 0].tolist(), dones, last, 0.99, 0.95)
    expected = {
        "skill_advantage": _normalized(skill),
        "action_advantage": _normalized(action),
        "action_return": np.add(action, batch["q_value"][:, 0].numpy()),
        "old_skill_log_prob": batch["skill_log_prob"][:, 0].numpy(),
        "old_action_log_prob": batch["action_log_prob"][:, 0].numpy(),
        "prev_skill": batch["prev_skill"][:, 0].numpy(),
        "skill": batch["skill"][:, 0].numpy(),
    }
    # which stored step each row is: the rollout's observations are distinct
    obs = batch["obs"][:, 0]
    rows = [int(torch.nonzero((obs == row).all(1))[0, 0]) for row in minibatch.obs]
    assert sorted(rows) == list(range(12))
    torch.testing.assert_close(minibatch.action, batch["action"][rows, 0])
    for name, values in expected.items():
        got = getattr(minibatch, name).numpy()
        np.testing.assert_allclose(got, values[rows], rtol=1e-4, atol=1e-5, err_msg=name)
    agent.close()


def test_rollout_values_are_the_arrival_value_and_the_q_of_the_skill_taken():
    agent = SkillAction(CHAIN, seed=1, **TINY)
    agent._start_episodes()
    batch = agent._collect(12, None)
    obs, prev, skill = batch["obs"][:, 0], batch["prev_skill"][:, 0], batch["skill"][:, 0]
    with torch.no_grad():
        q_all = agent.net.q_all(obs)
        probs = agent.net.skill_logits_of(obs, prev).softmax(-1)
        mean, std = agent.net.action_of(obs, skill)
    rows = torch.arange(12)
    torch.testing.assert_close(batch["q_value"][:, 0], q_all[rows, skill])
    torch.testing.assert_close(batch["arrival_value"][:, 0], (probs * q_all).sum(-1))
    torch.testing.assert_close(
        batch["action_log_prob"][:, 0], gaussian_log_prob(batch["action"][:, 0], mean, std)
    )
    agent.close()


def test_rollout_noise_is_gumbel_then_normal_from_the_training_generator():
    """SA's streams, in the order drawn: a Gumbel draw per skill, then a normal per action
    dimension; nothing else is drawn from the generator for a rollout's noise."""
    agent = SkillAction(CHAIN, seed=2, **TINY)
    replay = torch.Generator()
    replay.set_state(agent.generator.get_state())
    assert list(agent._noise_streams()) == ["skill", "action"]
    noise = RolloutNoise(agent._noise_streams(), 5, 1, agent.generator)
    uniform = torch.rand((5, 1, 4), generator=replay)
    torch.testing.assert_close(
        torch.from_numpy(noise.arrays["skill"]), -torch.log(-torch.log(uniform)), rtol=0, atol=0
    )
    normal = torch.randn((5, 1, 1), generator=replay)
    torch.testing.assert_close(torch.from_numpy(noise.arrays["action"]), normal, rtol=0, atol=0)
    assert torch.equal(agent.generator.get_state(), replay.get_state())
    agent.close()


def test_each_step_acts_on_its_own_row_of_each_stream(monkeypatch):
    """Step t's skill comes from row t of the Gumbel stream and its action from row t of the
    normal stream (a shared index read after it was advanced would shift one of them)."""
    agent = SkillAction(CHAIN, seed=3, **TINY)
    replay = torch.Generator()
    replay.set_state(agent.generator.get_state())
    seen = []
    original = agent._act

    def spy(obs, noise):
        seen.append({name: value.copy() for name, value in noise.items()})
        return original(obs, noise)

    monkeypatch.setattr(agent, "_act", spy)
    agent._start_episodes()
    agent._collect(6, None)
    expected = RolloutNoise(agent._noise_streams(), 6, 1, replay)
    assert len(seen) == 6
    for t, rows in enumerate(seen):
        np.testing.assert_array_equal(rows["skill"], expected.arrays["skill"][t])
        np.testing.assert_array_equal(rows["action"], expected.arrays["action"][t])
    agent.close()


def test_deterministic_predict_takes_the_likeliest_skill_and_the_mean_action():
    agent = SkillAction(CHAIN, seed=0, **TINY)
    with torch.no_grad():
        for p in agent.net.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=torch.Generator().manual_seed(0)))
    obs = np.array([[0.0, 0.0, 1.0], [1.0, 0.25, 1.0], [2.0, 1.0, 1.0]])
    normalized = torch.from_numpy(agent.normalizer.normalize(obs))
    start = torch.full((3,), agent.start_index)
    with torch.no_grad():
        skill = agent.net.skill_logits_of(normalized, start).argmax(-1)
        mean, _ = agent.net.action_of(normalized, skill)
    action, state = agent.predict(obs, deterministic=True)
    assert state.tolist() == skill.tolist()
    np.testing.assert_array_equal(action, np.clip(mean.numpy().astype(np.float64), -1, 1))
    previous = np.array([1, 2, 3])
    with torch.no_grad():
        given = agent.net.skill_logits_of(normalized, torch.tensor([agent.start_index, 2, 3]))
    _, state = agent.predict(
        obs, state=previous, episode_start=np.array([True, False, False]), deterministic=True
    )
    assert state.tolist() == given.argmax(-1).tolist()
    assert previous.tolist() == [1, 2, 3]  # the caller's state is not modified
    agent.close()


def test_saved_skill_state_round_trips():
    agent = SkillAction("InvertedPendulum-v5", seed=0, **TINY).learn(30)
    agent.options.previous[:] = 2  # a state a fresh agent does not have
    agent.options.steps[:] = 7
    state = agent.checkpoint()
    assert state["format"] == 2 and set(state["extra"]["options"]) == {"previous", "steps"}
    other = SkillAction("InvertedPendulum-v5", seed=5, **TINY)
    assert other.options.previous.tolist() == [4] and other.options.steps.tolist() == [0]
    other.restore(state)
    assert other.options.previous.tolist() == [2]
    assert other.options.steps.tolist() == [7]
    assert other.options.previous.dtype == other.options.steps.dtype == np.int64
    action, skill = other.predict(np.zeros(other.obs_dim), state=np.array([1]))
    assert skill.shape == (1,) and 0 <= int(skill[0]) < 4 and action.shape == (1,)
    for a in (agent, other):
        a.close()


@pytest.mark.parametrize(
    ("values", "fragment"),
    [
        ({"num_skills": 0}, "num_skills"),
        ({"embed_dim": 0}, "embed_dim"),
        ({"num_heads": 0}, "num_heads"),
        ({"num_skills": True}, "num_skills"),
        ({"num_skills": 2.0}, "num_skills"),
        ({"embed_dim": 10, "num_heads": 3}, "divisible"),
        ({"query": "three_token"}, "query"),
        ({"state_dependent_std": 1}, "state_dependent_std"),
        ({"skill_entropy_coef": -0.01}, "skill_entropy_coef"),
        ({"skill_entropy_coef": math.nan}, "skill_entropy_coef"),
        ({"skill_entropy_coef": math.inf}, "skill_entropy_coef"),
        ({"learning_rate": 0}, "learning_rate"),
    ],
)
def test_bad_skill_action_configs(values, fragment):
    with pytest.raises(ConfigError, match=fragment):
        SkillActionConfig.from_dict(values)


def test_smallest_valid_skill_action_config():
    config = SkillActionConfig.from_dict(
        {
            "num_skills": 1,
            "embed_dim": 1,
            "num_heads": 1,
            "skill_entropy_coef": 0.0,
            "query": "two_token",
            "state_dependent_std": True,
        }
    )
    assert (config.num_skills, config.embed_dim, config.query) == (1, 1, "two_token")
    assert SkillActionConfig.from_dict({"embed_dim": 6, "num_heads": 3}).num_heads == 3


def test_thesis_defaults():
    config = SkillActionConfig()
    assert (config.num_skills, config.embed_dim, config.num_heads) == (4, 40, 1)
    assert (config.skill_entropy_coef, config.query, config.state_dependent_std) == (
        0.0,
        "thesis",
        False,
    )
    agent = SkillAction(CHAIN, seed=0)
    assert agent.start_index == 4 and agent.analytic_gradients is True
    assert agent.net.is_thesis_form and tuple(agent.net.contexts.shape) == (5, 40)
    agent.close()
