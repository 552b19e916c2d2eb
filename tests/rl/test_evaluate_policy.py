"""seqpgm.rl.evaluate_policy (SB3's signature and return) and learn(progress_bar=True)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from seqpgm.errors import InputError
from seqpgm.rl import PPO, SkillAction, evaluate_policy

ENV = "InvertedPendulum-v5"
SMALL = {"rollout_length": 64, "epochs": 1, "minibatch_size": 32}


class _Corridor(gym.Env):
    """Episodes of ``length`` steps, reward = the action (a Box(1) env)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def __init__(self, length=3):
        self.length, self.t = length, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, dtype=np.float32), float(action[0]), self.t == self.length, False, {}


class _Recorder:
    """A model whose state counts the steps of the episode: tells whether it is passed back
    and reset at every episode's start."""

    def __init__(self):
        self.calls = []

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        self.calls.append((state, bool(episode_start[0]), deterministic))
        step = 0 if state is None else state + 1
        return np.array([0.5]), step


def test_returns_and_state_as_sb3():
    model = _Recorder()
    returns, lengths = evaluate_policy(
        model, _Corridor(3), n_eval_episodes=2, return_episode_rewards=True
    )
    assert returns == [1.5, 1.5] and lengths == [3, 3]
    # state None and episode_start at each episode's first step, passed back after it
    assert model.calls == [(None, True, True), (0, False, True), (1, False, True)] * 2
    assert evaluate_policy(_Recorder(), _Corridor(4), 3, False) == (2.0, 0.0)


def test_a_trained_agent_on_an_instance_and_an_id():
    agent = PPO(ENV, seed=0, **SMALL).learn(128)
    env = gym.make(ENV)
    mean, std = evaluate_policy(agent, env, n_eval_episodes=3, seed=5)
    assert isinstance(mean, float) and isinstance(std, float)
    returns, lengths = evaluate_policy(agent, env, 3, return_episode_rewards=True, seed=5)
    assert mean == pytest.approx(np.mean(returns)) and std == pytest.approx(np.std(returns))
    # InvertedPendulum-v5: +1 per step, 0 at the step that ends an episode by falling
    assert all(n - 1 <= r <= n for r, n in zip(returns, lengths, strict=True))
    assert evaluate_policy(agent, ENV, 3, seed=5) == (mean, std)  # the id, made and seeded


def test_a_hierarchical_agent_gets_its_skill_back():
    agent = SkillAction(ENV, seed=0, **SMALL)
    returns, lengths = evaluate_policy(
        agent, ENV, 2, deterministic=False, seed=0, return_episode_rewards=True
    )
    assert len(returns) == 2 and all(n >= 1 for n in lengths)


def test_bad_arguments_are_refused():
    with pytest.raises(InputError, match="n_eval_episodes must be a positive integer"):
        evaluate_policy(_Recorder(), _Corridor(), 0)
    with pytest.raises(InputError, match="model must have a predict"):
        evaluate_policy(object(), _Corridor())
    vector = gym.vector.SyncVectorEnv([_Corridor, _Corridor])
    with pytest.raises(InputError, match="not a vector env"):
        evaluate_policy(_Recorder(), vector)
    with pytest.raises(InputError, match="below reward_threshold 2"):
        evaluate_policy(_Recorder(), _Corridor(3), 1, reward_threshold=2.0)


def test_learn_shows_a_progress_bar_and_trains_the_same(capsys):
    plain = PPO(ENV, seed=0, **SMALL).learn(128)
    capsys.readouterr()
    shown = PPO(ENV, seed=0, **SMALL).learn(128, progress_bar=True)
    err = capsys.readouterr().err
    assert "128/128" in err and "steps/s" in err
    for a, b in zip(plain.net.parameters(), shown.net.parameters(), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(InputError, match="progress_bar must be True or False"):
        shown.learn(64, progress_bar="yes")
