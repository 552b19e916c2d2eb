"""Rollout collection of the shared core, checked by hand on a deterministic task.

On ``Chain`` the observations and rewards are known in advance (obs (k, k²/4, 1) after k
steps, reward k), so every stored reward, bootstrap, done flag and last value can be computed
independently of :meth:`OnPolicyAlgorithm._collect`.
"""

import numpy as np
import pytest
import torch

from seqpgm.rl.algos import PPO, SkillAction
from seqpgm.rl.losses import gae
from seqpgm.rl.normalize import RunningNormalizer
from tests.rl.chain import CHAIN, CHAIN_TERMINATING

GAMMA = 0.5
TINY = {"rollout_length": 8, "epochs": 1, "minibatch_size": 8, "gamma": GAMMA}


def chain_obs(k):
    return np.array([[k, k**2 / 4, 1.0]])


def _spread_parameters(agent, seed=0):
    """Away from the near-zero initial output layers, so values differ between states."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in agent.net.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=g))


def _normalizers_along(ks):
    """The agent's normaliser after each step of a rollout that sees obs(k) for k in ``ks``
    (every observation is merged before the agent acts on it)."""
    normalizer = RunningNormalizer((3,))
    states = []
    for k in ks:
        normalizer.update(chain_obs(k))
        states.append((normalizer.mean.copy(), normalizer.var.copy()))
    return states


def _normalized(obs, mean, var):
    return torch.from_numpy(np.clip((obs - mean) / np.sqrt(var + 1e-8), -10, 10).astype(np.float32))


def _collected(algo, env_id, length=8):
    agent = algo(env_id, seed=0, **TINY)
    _spread_parameters(agent)
    agent._start_episodes()
    batch = agent._collect(length, None)
    return agent, batch


def test_truncated_episode_is_bootstrapped_from_its_final_observation():
    """Chain ends by its time limit every 3 steps: steps 2 and 5 of the rollout are truncations
    and their reward must be r + γ·V(s_final), where s_final = obs(3) (not the reset obs(0))."""
    agent, batch = _collected(PPO, CHAIN)
    ks = [0, 1, 2, 0, 1, 2, 0, 1]  # the observation each step acts on
    normalizers = _normalizers_along(ks)
    with torch.no_grad():
        expected = []
        for t, k in enumerate(ks):
            reward = float(k + 1)
            if k == 2:  # the third step of an episode: truncated, bootstrap at obs(3)
                value = agent.net.value(_normalized(chain_obs(3), *normalizers[t]))
                reset_value = agent.net.value(_normalized(chain_obs(0), *normalizers[t]))
                assert abs(float(value - reset_value)) > 1e-2  # the test tells them apart
                reward += GAMMA * float(value)
            expected.append(reward)
    np.testing.assert_allclose(batch["reward"][:, 0].numpy(), expected, rtol=1e-6)
    assert batch["done"][:, 0].tolist() == [0, 0, 1, 0, 0, 1, 0, 0]
    with torch.no_grad():  # the rollout ends two steps into an episode: V(obs(2))
        last = agent.net.value(_normalized(chain_obs(2), *normalizers[-1]))
    torch.testing.assert_close(batch["last_value"], last, rtol=0, atol=0)
    # the episode record holds the task's return, not the bootstrapped reward
    assert agent.recent_returns == [6.0, 6.0]
    assert agent.num_timesteps == 8
    assert agent.normalizer.count == pytest.approx(8 + 1e-4)
    agent.close()


def test_the_advantage_of_a_truncated_step_includes_the_bootstrap():
    agent, batch = _collected(PPO, CHAIN)
    normalizers = _normalizers_along([0, 1, 2, 0, 1, 2, 0, 1])
    advantages, _ = gae(
        batch["reward"], batch["value"], batch["done"], batch["last_value"], GAMMA, 0.95
    )
    with torch.no_grad():
        final_value = agent.net.value(_normalized(chain_obs(3), *normalizers[2]))
    # the episode's last step: A = r + γ V(s_final) − V(s_t), nothing from the next episode
    expected = 3.0 + GAMMA * float(final_value) - float(batch["value"][2, 0])
    assert float(advantages[2, 0]) == pytest.approx(expected, rel=1e-5)
    agent.close()


def test_terminated_episode_is_not_bootstrapped():
    agent, batch = _collected(PPO, CHAIN_TERMINATING)
    assert batch["reward"][:, 0].tolist() == [1, 2, 3, 1, 2, 3, 1, 2]
    assert batch["done"][:, 0].tolist() == [0, 0, 1, 0, 0, 1, 0, 0]
    agent.close()


def test_skill_action_bootstraps_from_the_arrival_value_of_the_skill_just_used():
    """SA's bootstrap is V[s_final, ô_t] = Σ_o P(o | s_final, ô_t) Q_O[s_final, o] (eq. 2.28),
    ô_t being the skill taken at the truncated step."""
    agent, batch = _collected(SkillAction, CHAIN)
    normalizers = _normalizers_along([0, 1, 2, 0, 1, 2, 0, 1])
    skills = batch["skill"][:, 0]
    with torch.no_grad():
        for t in (2, 5):
            obs = _normalized(chain_obs(3), *normalizers[t])
            value = agent.net.arrival_value(obs, skills[t : t + 1])
            expected = 3.0 + GAMMA * float(value)
            assert float(batch["reward"][t, 0]) == pytest.approx(expected, rel=1e-6)
        last = agent.net.arrival_value(_normalized(chain_obs(2), *normalizers[-1]), skills[-1:])
    torch.testing.assert_close(batch["last_value"], last, rtol=0, atol=0)
    # ô_{t−1} of each step: the start context after an episode end, else the skill before
    assert batch["prev_skill"][:, 0].tolist() == [
        agent.start_index,
        *[int(skills[t - 1]) if t % 3 else agent.start_index for t in range(1, 8)],
    ]
    agent.close()


def test_the_skill_log_counts_steps_within_episodes():
    class Spy:
        def __init__(self):
            self.rows = []
            self.episodes = []

        def episode(self, step, env_index, episode_return, length):
            self.episodes.append((step, env_index, episode_return, length))

        def update(self, *args):
            pass

        def skills(self, env_index, episode, t, skill):
            self.rows.append((env_index.tolist(), episode.tolist(), t.tolist(), skill.tolist()))

    agent = SkillAction(CHAIN, seed=0, **TINY)
    spy = Spy()
    agent._start_episodes()
    agent._logger = spy
    batch = agent._collect(8, spy)
    [(envs, episodes, steps, skills)] = spy.rows
    assert envs == [0] * 8
    assert episodes == [0, 0, 0, 1, 1, 1, 2, 2]
    assert steps == [0, 1, 2, 0, 1, 2, 0, 1]
    assert skills == batch["skill"][:, 0].tolist()
    # (global step after the episode's last step, env, return, length)
    assert spy.episodes == [(3, 0, 6.0, 3), (6, 0, 6.0, 3)]
    agent.close()


def test_episode_record_keeps_the_last_20_returns():
    agent = PPO(CHAIN_TERMINATING, seed=0, **TINY)
    agent.learn(3 * 25)
    assert agent.recent_returns == [6.0] * 20
    assert agent._episodes_done.tolist() == [25]
    agent.close()


@pytest.mark.parametrize(("total", "updates"), [(16, 1), (17, 2), (40, 3)])
def test_learn_takes_exactly_the_steps_asked_with_two_envs(total, updates):
    """With 2 envs a rollout of 8 is 16 steps; the last one is cut to ⌈remaining / 2⌉."""
    agent = PPO(CHAIN, seed=0, num_envs=2, **TINY)
    agent.envs.close()
    from seqpgm.rl.envs import make_env

    agent.envs = make_env(CHAIN, 0, 2, asynchronous=False)  # sync: no worker processes
    lengths = []
    agent.learn(total, callback=lambda _, stats: lengths.append(stats["rollout_steps"]))
    assert len(lengths) == updates
    assert agent.num_timesteps == sum(lengths) == total + total % 2
    agent.close()


def test_each_learn_call_counts_its_own_steps_and_episodes():
    agent = PPO(CHAIN_TERMINATING, seed=0, **TINY)
    agent.learn(1)
    assert agent.num_timesteps == 1 and agent.num_updates == 1
    agent.learn(9)  # fresh episodes, a fresh record: 3 whole episodes
    assert agent.num_timesteps == 9 and agent.recent_returns == [6.0] * 3
    assert agent._episodes_done.tolist() == [3]
    agent.learn(9, reset_num_timesteps=False)
    assert agent.num_timesteps == 18 and agent.recent_returns == [6.0] * 6
    assert agent._episodes_done.tolist() == [6]
    agent.learn(4)
    assert agent.num_timesteps == 4 and agent.recent_returns == [6.0]
    assert agent._episodes_done.tolist() == [1] and agent.num_updates == 6  # 1 + 2 + 2 + 1
    agent.close()
