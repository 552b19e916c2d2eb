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


@pytest.fixture(scope="module")
def small_runs(tmp_path_factory):
    from seqpgm.rl.training import train

    root = tmp_path_factory.mktemp("modes")
    hparams = {"rollout_length": 64, "epochs": 1, "minibatch_size": 64}
    for algo in ("sa", "ppo"):
        train(algo, "Pendulum-v1", 128, 0, root / algo, hparams=hparams, progress=False,
              echo=lambda _: None)  # fmt: skip
    return root


def test_every_mode_of_every_run_with_its_skill_runs(small_runs):
    from seqpgm.rl.analysis.modes import evaluation_modes, modes_table
    from seqpgm.rl.training import evaluate

    frame = evaluation_modes([small_runs / "sa", small_runs / "ppo"], episodes=2)
    assert frame["mode"].tolist() == ["sampled", "mean_action", "deterministic"] * 2
    sa = frame[frame["label"] == "sa"].set_index("mode")
    for mode in ("sampled", "mean_action", "deterministic"):  # each is evaluate's
        assert sa.loc[mode, "mean"] == evaluate(small_runs / "sa", 2, mode=mode)["mean"]
    assert (sa["skill_run_mean"] >= 1).all() and (sa["skills_used"] >= 1).all()
    ppo = frame[frame["label"] == "ppo"]
    assert ppo["skill_run_mean"].isna().all() and (ppo["skills_used"] == 0).all()
    table = modes_table(frame)
    assert table.count("\n") == 4 and "skill kept" in table.splitlines()[2]


def test_rl_modes_command(small_runs, tmp_path):
    from typer.testing import CliRunner

    from seqpgm.cli import app

    out = tmp_path / "modes.csv"
    result = CliRunner().invoke(
        app, ["rl", "modes", str(small_runs), "--episodes", "1", "--csv", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert "| run | sampled | mean_action | deterministic |" in result.output
    assert len(__import__("pandas").read_csv(out)) == 6  # 2 runs × 3 modes
