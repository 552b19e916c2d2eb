"""Evaluation modes: sampled, mean actions with sampled skills, deterministic."""

import numpy as np
import pytest
import torch

from seqpgm.errors import InputError
from seqpgm.rl.algos import PPOC, SkillAction
from seqpgm.rl.training import _skill_runs, eval_mode
from tests.rl.chain import CHAIN

ROWS = 400


def _spread(agent):
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # skill logits that differ, but no skill that takes everything
        for p in agent.net.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
    return agent


def test_mean_actions_with_sampled_skills():
    agent = SkillAction(CHAIN, seed=0)  # near-uniform skill logits at initialisation
    obs = np.tile(np.array([[1.0, 0.25, 1.0]]), (ROWS, 1))
    action, skill = agent.predict(obs, deterministic=True, deterministic_skills=False)
    assert len(set(skill.tolist())) > 1  # skills are drawn, not the argmax
    with torch.no_grad():
        normalized = torch.from_numpy(agent.normalizer.normalize(obs))
        mean, _ = agent.net.action_of(normalized, torch.from_numpy(skill))
    expected = np.clip(mean.double().numpy(), -1.0, 1.0)
    np.testing.assert_allclose(action, expected, rtol=1e-6)  # the drawn skill's mean action
    _, likely = agent.predict(obs, deterministic=True)  # deterministic_skills follows
    with torch.no_grad():
        argmax = agent.net.skill_logits_of(normalized, torch.full((ROWS,), 4)).argmax(-1)
    assert likely.tolist() == argmax.tolist()
    _, sampled = agent.predict(obs, deterministic=False, deterministic_skills=True)
    assert sampled.tolist() == argmax.tolist()  # likely skills, sampled actions
    agent.close()


def test_option_baselines_sample_their_options_and_terminations_in_mean_action_mode():
    agent = _spread(PPOC(CHAIN, seed=0))
    obs = np.tile(np.array([[1.0, 0.25, 1.0]]), (ROWS, 1))
    _, options = agent.predict(obs, deterministic=True, deterministic_skills=False)
    assert len(set(options.tolist())) > 1
    _, likely = agent.predict(obs, deterministic=True)
    assert len(set(likely.tolist())) == 1
    agent.close()


def test_modes_by_name_and_the_older_flag():
    assert eval_mode("sampled") == (False, False) == eval_mode(False)
    assert eval_mode("mean_action") == (True, False)
    assert eval_mode("deterministic") == (True, True) == eval_mode(True)
    with pytest.raises(InputError, match="mode must be one of sampled, mean_action, determin"):
        eval_mode("greedy")


def test_skill_runs_are_counted_within_episodes():
    states = [np.array([s]) for s in [0, 0, 1, 1, 1, 0]]
    durations, use = _skill_runs(states, [4, 2])  # episodes [0, 0, 1, 1] and [1, 0]
    assert durations == [2, 2, 1, 1]  # a skill kept across an episode's end is two runs
    assert use == [0.5, 0.5]
    assert _skill_runs([None, None], [2]) == (None, None)  # a flat agent has no skills
