"""Edge cases of rollout collection: several envs out of step, actions outside the box, an
episode that terminates exactly at its time limit."""

import numpy as np
import pytest
import torch

from seqpgm.rl.algos import PPO, SkillAction
from seqpgm.rl.losses import ppo_clip_loss
from tests.rl.chain import CHAIN, CHAIN_ENDS_AT_LIMIT, CHAIN_STAGGERED

TINY = {"rollout_length": 6, "epochs": 1, "minibatch_size": 6, "gamma": 0.5}


class EpisodeLog:
    def __init__(self):
        self.episodes = []

    def episode(self, step, env_index, episode_return, length):
        self.episodes.append((step, env_index, episode_return, length))

    def update(self, step, stats):
        pass

    def skills(self, env_index, episode, t, skill):
        pass


def test_only_the_envs_that_start_an_episode_are_reset_and_logged_at_their_step():
    """Sub-env 0 (seed 0) ends every 2 steps, sub-env 1 (seed 1) every 3: the previous skill is
    reset for exactly the envs whose episode starts, and each episode is logged at the global
    step count (2 envs: 2 steps per rollout step)."""
    agent = SkillAction(CHAIN_STAGGERED, seed=0, num_envs=2, **TINY)
    starts = []
    original = agent._on_episode_start

    def spy(env_index):
        starts.append((len(starts), np.asarray(env_index).tolist()))
        original(env_index)

    agent._on_episode_start = spy
    log = EpisodeLog()
    try:
        agent._start_episodes()
        agent._collect(6, log)
    finally:
        agent.close()
    assert [index for _, index in starts] == [[0, 1], [0], [1], [0]]  # t = 0, 2, 3, 4
    # env 0 ends after rollout steps 1, 3, 5 (t + 1 = 2, 4, 6); env 1 after t + 1 = 3, 6
    assert sorted((step, env) for step, env, _, _ in log.episodes) == [
        (4, 0), (6, 1), (8, 0), (12, 0), (12, 1)
    ]  # fmt: skip
    assert {(env, ret, length) for _, env, ret, length in log.episodes} == {
        (0, 3.0, 2),
        (1, 6.0, 3),
    }


def test_the_previous_skill_of_a_continuing_env_is_kept():
    agent = SkillAction(CHAIN_STAGGERED, seed=0, num_envs=2, **TINY)
    try:
        agent._start_episodes()
        batch = agent._collect(6, None)
    finally:
        agent.close()
    prev, skill = batch["prev_skill"], batch["skill"]
    start = agent.config.num_skills  # the start token ô_{-1}
    # env 1 starts episodes at t = 0 and 3 only; at every other step its ô_{t-1} is its o_{t-1}
    for t in range(6):
        expected = start if t in (0, 3) else int(skill[t - 1, 1])
        assert int(prev[t, 1]) == expected, t


def test_actions_are_clipped_to_the_box_on_both_sides():
    agent = PPO(CHAIN, seed=0, **TINY)
    sent = []
    step = agent.envs.step

    def record(action):
        sent.append(np.array(action))
        return step(action)

    agent.envs.step = record
    planned = iter([5.0, -5.0, 0.25, -0.5, 1.5, -1.5])

    def act(obs, noise):
        return np.full((1, 1), next(planned), np.float32), {
            name: np.zeros((1, *shape), dtype) for name, (shape, dtype) in fields.items()
        }

    fields = agent._rollout_fields()
    agent._act = act
    try:
        agent._start_episodes()
        batch = agent._collect(6, None)
    finally:
        agent.close()
    assert [float(a[0, 0]) for a in sent] == [1.0, -1.0, 0.25, -0.5, 1.0, -1.0]
    assert batch["reward"].shape == (6, 1)


def test_an_episode_that_terminates_at_its_time_limit_is_not_bootstrapped():
    """terminated and truncated at once: the task ended, so the reward stays r (no γ·V)."""
    agent = PPO(CHAIN_ENDS_AT_LIMIT, seed=0, **TINY)
    with torch.no_grad():
        for p in agent.net.parameters():
            p.add_(1.0)  # values far from zero, so a bootstrap would show
    try:
        agent._start_episodes()
        batch = agent._collect(6, None)
    finally:
        agent.close()
    assert batch["reward"][:, 0].tolist() == [1.0, 2.0, 3.0, 1.0, 2.0, 3.0]
    assert batch["done"][:, 0].tolist() == [0, 0, 1, 0, 0, 1]
    # what the update reads: float32 rewards and done flags, like every other stored field
    assert batch["reward"].dtype == batch["done"].dtype == torch.float32


def test_ppo_ratio_is_new_over_old():
    """r = exp(log π − log π_old): with old ≠ 0 a sum instead of the difference shows."""
    old = torch.log(torch.tensor([0.5, 2.0, 1.0]))
    new = torch.log(torch.tensor([0.55, 1.0, 1.3]))
    advantages = torch.tensor([1.0, 1.0, -2.0])
    loss, kl, clipped = ppo_clip_loss(new, old, advantages, clip=0.2)
    ratio = torch.tensor([1.1, 0.5, 1.3])
    # min(r·A, clip(r)·A) = 1.1, 0.5, min(-2.6, -2.4) = -2.6
    assert loss.item() == pytest.approx(-(1.1 + 0.5 - 2.6) / 3, rel=1e-6)
    assert kl.item() == pytest.approx(((ratio - 1) - ratio.log()).mean().item(), rel=1e-5)
    assert clipped.item() == pytest.approx(2 / 3)
