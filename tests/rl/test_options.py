"""The per-env option state of hierarchical agents: start token, resets, predict's state,
checkpoints (format 2), and the refusal of format-1 checkpoints."""

import numpy as np
import pytest
import torch

from seqpgm.errors import DataError
from seqpgm.rl.algos import PPO, SkillAction
from seqpgm.rl.algos.options import OptionState
from tests.rl.chain import CHAIN


def test_start_token_is_the_number_of_options_unless_given():
    assert OptionState(3, num_options=4).previous.tolist() == [4, 4, 4]
    custom = OptionState(2, num_options=4, start_token=-1)
    assert custom.previous.tolist() == [-1, -1] and custom.start_token == -1
    assert custom.previous.dtype == custom.steps.dtype == np.int64


def test_reset_touches_only_the_envs_that_start_and_advance_counts_steps():
    state = OptionState(3, num_options=4)
    state.advance(np.array([0, 1, 2]))
    state.advance(np.array([3, 2, 1]))
    assert state.previous.tolist() == [3, 2, 1] and state.steps.tolist() == [2, 2, 2]
    state.reset(np.array([1]))
    assert state.previous.tolist() == [3, 4, 1] and state.steps.tolist() == [2, 0, 2]


def test_predict_state_round_trip():
    state = OptionState(1, num_options=4, start_token=9)
    assert state.for_predict(None, None, 3).tolist() == [9, 9, 9]
    given = np.array([1, 2, 3])
    previous = state.for_predict(given, np.array([False, True, False]), 3)
    assert previous.tolist() == [1, 9, 3] and previous.dtype == torch.long
    assert given.tolist() == [1, 2, 3]  # the caller's array is not modified


def test_state_dict_round_trip_and_size_check():
    state = OptionState(2, num_options=4)
    state.advance(np.array([2, 0]))
    other = OptionState(2, num_options=4)
    other.load_state_dict(state.state_dict())
    assert other.previous.tolist() == [2, 0] and other.steps.tolist() == [1, 1]
    state.previous[0] = 3  # the checkpoint holds copies
    assert other.previous.tolist() == [2, 0]
    with pytest.raises(ValueError, match="2 envs"):
        OptionState(3, num_options=4).load_state_dict(state.state_dict())


def test_a_skill_action_agent_resets_its_options_at_episode_starts():
    agent = SkillAction(CHAIN, seed=0, rollout_length=4, epochs=1, minibatch_size=4)
    try:
        agent._start_episodes()
        batch = agent._collect(4, None)  # CHAIN episodes last 3 steps
        skills = batch["skill"][:, 0].tolist()
        assert batch["prev_skill"][:, 0].tolist() == [4, skills[0], skills[1], 4]
        assert agent.options.previous.tolist() == [skills[3]]
        assert agent.options.steps.tolist() == [1]
    finally:
        agent.close()


def test_format_1_checkpoints_are_a_clean_data_error(tmp_path):
    agent = PPO(CHAIN, seed=0, rollout_length=4, epochs=1, minibatch_size=4)
    state = agent.checkpoint()
    agent.close()
    assert state["format"] == 2
    torch.save({**state, "format": 1}, tmp_path / "old.pt")
    with pytest.raises(DataError, match="format 1; this version of seqpgm reads format 2"):
        PPO.load(tmp_path / "old.pt")


def test_the_number_of_options_is_kept_beside_the_start_token():
    state = OptionState(2, num_options=4, start_token=7)
    assert state.num_options == 4 and state.start_token == 7


def test_a_state_whose_step_counts_do_not_fit_is_refused():
    state = OptionState(2, num_options=4).state_dict()
    state["steps"] = torch.zeros(3, dtype=torch.int64)  # previous options fit, steps do not
    with pytest.raises(ValueError, match="envs"):
        OptionState(2, num_options=4).load_state_dict(state)


def test_predict_accepts_int32_states_and_0_1_episode_starts():
    """A state from another array library and episode starts as 0/1 integers (as vector envs
    report them): the starts are a mask, not row numbers."""
    state = OptionState(1, num_options=4, start_token=9)
    previous = state.for_predict(np.array([1, 2, 3], dtype=np.int32), [0, 1, 0], 3)
    assert previous.tolist() == [1, 9, 3] and previous.dtype == torch.long
    assert state.for_predict(None, None, 2).dtype == torch.long


class _ProbeOptions(SkillAction):
    """The hooks of HierarchicalAlgorithm reach its OptionState (SA's own values coincide:
    M options and start token M)."""

    def _num_options(self):
        return 3

    def _start_token(self):
        return 9


def test_the_hooks_define_the_option_state():
    agent = _ProbeOptions(CHAIN, seed=0)
    try:
        assert agent.options.num_options == 3 and agent.options.start_token == 9
        assert agent.options.previous.tolist() == [9]
    finally:
        agent.close()
