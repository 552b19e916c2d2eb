"""The DeepMind Control transfer suite (thesis §3.2): custom tasks, switch_task, transfer runs."""

import csv
import json
import shutil

import numpy as np
import pytest
import torch

from seqpgm.errors import DataError, InputError
from seqpgm.rl.algos import DAC, PPO, SkillAction
from seqpgm.rl.envs import make_env
from seqpgm.rl.envs.dmc import DMCEnv
from seqpgm.rl.envs.transfer import TRANSFER_PAIRS, switch_step, transfer_pair
from seqpgm.rl.training import train

SMALL = {"rollout_length": 128, "epochs": 2, "minibatch_size": 64}


def _reward(domain: str, task: str, set_state) -> float:
    """The task's reward in a physics state that ``set_state(physics)`` arranges."""
    env = DMCEnv(domain, task, seed=0)
    env.reset(seed=0)
    physics = env.dm_env.physics
    with physics.reset_context():
        set_state(physics)
    reward = float(env.dm_env.task.get_reward(physics))
    env.close()
    return reward


def _cheetah_speed(speed):
    def set_state(physics):
        physics.named.data.qvel["rootx"] = speed

    return set_state


@pytest.mark.parametrize("speed", [-12.0, -6.0, 0.0, 6.0, 12.0])
def test_cheetah_backward_rewards_running_backwards_as_run_rewards_running_forwards(speed):
    backward = _reward("cheetah", "backward", _cheetah_speed(speed))
    forward = _reward("cheetah", "run", _cheetah_speed(speed))
    mirrored = _reward("cheetah", "run", _cheetah_speed(-speed))
    assert backward == pytest.approx(mirrored, abs=0.02)  # sensor speed ≈ rootx velocity
    if speed < 0:
        assert backward > 0.5 and forward == 0.0
    if speed > 0:
        assert backward == 0.0 and forward > 0.5


def _fish_upside_down(down: bool):
    def set_state(physics):
        # rotation by π about x: the torso's z-axis points down (zz = −1)
        physics.named.data.qpos["root"][3:] = [0.0, 1.0, 0.0, 0.0] if down else [1, 0, 0, 0]

    return set_state


def test_fish_downleft_rewards_the_torso_upside_down():
    assert _reward("fish", "downleft", _fish_upside_down(True)) == pytest.approx(1.0)
    assert _reward("fish", "upright", _fish_upside_down(True)) < 0.05
    assert _reward("fish", "upright", _fish_upside_down(False)) == pytest.approx(1.0)
    assert _reward("fish", "downleft", _fish_upside_down(False)) < 0.05


def _walker_height(rootz):
    def set_state(physics):
        physics.named.data.qpos["rootz"] = rootz

    return set_state


def test_walker_squat_is_stand_with_half_the_height():
    # the torso 0.6 lower than at rest (≈ 1.3): squat's standing term is full, stand's is not
    low = _walker_height(-0.6)
    assert _reward("walker", "squat", low) == pytest.approx(1.0, abs=1e-3)
    assert _reward("walker", "stand", low) < 0.9
    # at the rest height both are fully standing (upright too)
    assert _reward("walker", "squat", _walker_height(0.0)) == pytest.approx(1.0, abs=1e-3)
    assert _reward("walker", "stand", _walker_height(0.0)) == pytest.approx(1.0, abs=1e-3)


def _walker_speed(speed):
    def set_state(physics):
        physics.named.data.qvel["rootx"] = speed

    return set_state


def test_walker_backward_rewards_walking_backwards():
    back = _reward("walker", "backward", _walker_speed(-2.0))
    assert back == pytest.approx(_reward("walker", "walk", _walker_speed(2.0)), abs=0.02)
    assert back > 0.9
    assert _reward("walker", "backward", _walker_speed(2.0)) < 0.25  # only the stand term


def test_custom_tasks_are_dmc_ids_with_the_suite_spaces():
    for first, second in TRANSFER_PAIRS.values():
        envs = [make_env(task, 0, 1) for task in (first, second)]
        assert envs[0].single_observation_space == envs[1].single_observation_space
        assert envs[0].single_action_space == envs[1].single_action_space
        for env in envs:
            env.close()
    with pytest.raises(InputError, match=r"valid tasks: .*backward"):
        make_env("dmc:cheetah/sideways", 0)


def test_transfer_ids_are_checked():
    assert transfer_pair("dmc-transfer:walker1") == ("dmc:walker/squat", "dmc:walker/stand")
    with pytest.raises(InputError, match="did you mean 'dmc-transfer:cheetah'"):
        transfer_pair("dmc-transfer:cheeta")
    with pytest.raises(InputError, match=r"transfer run, not one environment.*switch_task"):
        make_env("dmc-transfer:cartpole", 0)
    assert switch_step(2_000_000) == 1_000_000 and switch_step(7) == 3


def _skill_rows(agent):
    return agent.net.skills.detach().clone()


@pytest.mark.parametrize("analytic", [True, False], ids=["hand-written", "autograd"])
def test_sa_switch_keeps_everything_and_freezes_w_s(analytic):
    agent = SkillAction("dmc:cartpole/balance", seed=0, **SMALL)
    agent.analytic_gradients = analytic
    agent.learn(256)
    before = {k: v.clone() for k, v in agent.net.state_dict().items()}
    mean = agent.normalizer.state_dict()["mean"].clone()
    steps, updates = agent.num_timesteps, agent.num_updates
    agent.switch_task("dmc:cartpole/balance_sparse")
    assert agent.env_id == "dmc:cartpole/balance_sparse" and agent.frozen == ("skills",)
    assert agent.num_timesteps == steps and agent.num_updates == updates
    for key, value in agent.net.state_dict().items():
        assert torch.equal(value, before[key]), key
    assert torch.equal(agent.normalizer.state_dict()["mean"], mean)
    assert agent.recent_returns == [] and agent._episode_start.all()
    rows = agent._params.groups["skills"]
    moments = {
        k: agent.optimizer.state[agent._params.flat][k][rows].clone()
        for k in ("exp_avg", "exp_avg_sq")
    }
    skills = _skill_rows(agent)
    agent.learn(256, reset_num_timesteps=False)
    assert torch.equal(_skill_rows(agent), skills)  # not moved at all
    for key, value in moments.items():
        assert torch.equal(agent.optimizer.state[agent._params.flat][key][rows], value)
    start = agent.net.contexts[agent.config.num_skills]
    assert not torch.equal(start, before["contexts"][agent.config.num_skills])  # not frozen
    agent.close()


def test_sa_can_keep_training_w_s_after_the_switch():
    agent = SkillAction("dmc:cartpole/balance", seed=0, freeze_skills_on_transfer=False, **SMALL)
    agent.learn(128)
    agent.switch_task("dmc:cartpole/balance_sparse")
    skills = _skill_rows(agent)
    agent.learn(128, reset_num_timesteps=False)
    assert agent.frozen == () and not torch.equal(_skill_rows(agent), skills)
    agent.close()


@pytest.mark.parametrize("algo_cls", [PPO, DAC], ids=["ppo", "dac"])
def test_other_algorithms_keep_training_every_network(algo_cls):
    agent = algo_cls("dmc:cartpole/balance", seed=0, **SMALL).learn(128)
    agent.switch_task("dmc:cartpole/balance_sparse")
    before = [p.detach().clone() for p in agent.net.parameters()]
    agent.learn(128, reset_num_timesteps=False)
    assert agent.frozen == ()
    assert all(not torch.equal(p, b) for p, b in zip(agent.net.parameters(), before, strict=True))
    agent.close()


def test_switch_refuses_other_spaces_and_keeps_the_agent():
    agent = PPO("dmc:cartpole/balance", seed=0, **SMALL).learn(128)
    with pytest.raises(InputError, match="observation shapes differ"):
        agent.switch_task("dmc:cheetah/run")
    assert agent.env_id == "dmc:cartpole/balance"
    agent.learn(128, reset_num_timesteps=False)  # its envs still work
    agent.close()


def _rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _transfer_run(out, steps=1024, algo="sa"):
    return train(
        algo,
        "dmc-transfer:cartpole",
        steps,
        0,
        out,
        hparams={"rollout_length": 256, "epochs": 2, "minibatch_size": 64},
        snapshot_every=256,
        checkpoint_every=1,
        progress=False,
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("transfer") / "run"
    _transfer_run(out)
    return out


def test_a_transfer_run_trains_half_on_each_task(reference):
    rows = _rows(reference / "progress.csv")
    for row in rows:
        expected = "dmc:cartpole/balance" if int(row["step"]) <= 512 else "balance_sparse"
        assert row["task"].endswith(expected), row
    assert {row["task"] for row in rows if row["kind"] == "update"} == {
        "dmc:cartpole/balance",
        "dmc:cartpole/balance_sparse",
    }
    final = torch.load(reference / "final.pt", weights_only=True)
    assert final["env_id"] == "dmc:cartpole/balance_sparse" and final["frozen"] == ["skills"]
    assert final["num_timesteps"] == 1024
    at_switch = torch.load(reference / "checkpoints" / "step_512.pt", weights_only=True)
    assert at_switch["env_id"] == "dmc:cartpole/balance" and at_switch["frozen"] == []
    # W_S is the same at the end as at the switch; the rest trained on
    rows = slice(0, SkillAction.config_class().num_skills)
    assert torch.equal(final["model"]["contexts"][rows], at_switch["model"]["contexts"][rows])
    assert not torch.equal(
        final["model"]["critic_head.weight"], at_switch["model"]["critic_head.weight"]
    )


@pytest.mark.parametrize("snapshot", [256, 512, 768], ids=["task 1", "at switch", "task 2"])
def test_resume_across_the_switch_is_bit_identical(reference, tmp_path, snapshot):
    """A run stopped at the snapshot (its checkpoint then that snapshot) and resumed ends as
    the run that was never stopped."""
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    (run / "final.pt").unlink()
    shutil.copy(run / "checkpoints" / f"step_{snapshot}.pt", run / "checkpoint.pt")
    train(out=run, resume=True, progress=False)
    a = torch.load(reference / "final.pt", weights_only=True)
    b = torch.load(run / "final.pt", weights_only=True)
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    assert a["env_id"] == b["env_id"] and a["frozen"] == b["frozen"]
    timing = ("steps_per_second", "rollout_seconds", "update_seconds")  # wall-clock
    strip = [{k: v for k, v in r.items() if k not in timing} for r in _rows(run / "progress.csv")]
    ref = [
        {k: v for k, v in r.items() if k not in timing} for r in _rows(reference / "progress.csv")
    ]
    assert strip == ref
    assert (reference / "skills.csv").read_bytes() == (run / "skills.csv").read_bytes()


def test_transfer_runs_refuse_another_length_and_foreign_checkpoints(reference, tmp_path):
    with pytest.raises(InputError, match="transfer run's length cannot change"):
        train(out=reference, resume=True, steps=2048, progress=False)
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    (run / "final.pt").unlink()
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    state["env_id"] = "dmc:cheetah/run"
    torch.save(state, run / "checkpoint.pt")
    with pytest.raises(DataError, match="not a task of dmc-transfer:cartpole"):
        train(out=run, resume=True, progress=False)
    with pytest.raises(InputError, match="unknown transfer pair"):
        train("sa", "dmc-transfer:nope", 512, 0, tmp_path / "new", progress=False)
    assert not (tmp_path / "new").exists()


def test_observations_of_the_second_task_follow_the_kept_normaliser():
    """The normaliser is kept, not reset: its count goes on growing across the switch."""
    agent = PPO("dmc:cartpole/balance", seed=0, **SMALL).learn(128)
    count = float(agent.normalizer.state_dict()["count"])
    agent.switch_task("dmc:cartpole/balance_sparse").learn(128, reset_num_timesteps=False)
    assert float(agent.normalizer.state_dict()["count"]) == pytest.approx(count + 128)
    assert np.isfinite(agent.recent_returns).all()
    agent.close()


def _hand_made_transfer_run(path):
    """A transfer run of 200 steps (switch at 100) with episodes of known returns."""
    path.mkdir()
    config = {"algo": "sa", "env": "dmc-transfer:cartpole", "seed": 0, "steps": 200}
    (path / "config.json").write_text(json.dumps({**config, "num_envs": 1, "hparams": {}}))
    first, second = "dmc:cartpole/balance", "dmc:cartpole/balance_sparse"
    lines = ["step,task,kind,episode_return,episode_length"]
    lines += [f"{step},{first},episode,{step / 10},10" for step in range(10, 101, 10)]
    lines += [f"100,{first},update,,"]
    lines += [f"{step},{second},episode,{-step},10" for step in range(110, 201, 10)]
    lines += [f"200,{second},update,,"]
    (path / "progress.csv").write_text("\n".join(lines) + "\n")
    return path


def test_tables_and_curves_read_each_task_of_a_transfer_run(tmp_path):
    from seqpgm.rl.analysis import final_returns, learning_curves

    run = _hand_made_transfer_run(tmp_path / "run")
    final = final_returns([run], at=200, window=3).set_index("env")
    first = final.loc["dmc-transfer:cartpole [1: cartpole/balance]"]
    second = final.loc["dmc-transfer:cartpole [2: cartpole/balance_sparse]"]
    assert first["at"] == 100 and first["reached"] and second["at"] == 200 and second["reached"]
    assert first["final_return"] == pytest.approx((8 + 9 + 10) / 3)  # the end of task 1
    assert second["final_return"] == pytest.approx(-(180 + 190 + 200) / 3)
    early = final_returns([run], at=150, window=3).set_index("env")
    assert early.loc["dmc-transfer:cartpole [1: cartpole/balance]", "at"] == 100
    early_second = early.loc["dmc-transfer:cartpole [2: cartpole/balance_sparse]", "final_return"]
    assert early_second == pytest.approx(-(130 + 140 + 150) / 3)
    curves = learning_curves([run], window=1, points=11)
    by_env = dict(tuple(curves.groupby("env")))
    second_curve = by_env["dmc-transfer:cartpole [2: cartpole/balance_sparse]"]
    assert second_curve["step"].min() == 110 and second_curve["mean"].max() == -110
    assert by_env["dmc-transfer:cartpole [1: cartpole/balance]"]["step"].max() == 100


def test_the_table_of_transfer_runs_has_a_column_per_task(tmp_path):
    import pandas as pd

    from seqpgm.rl.analysis import final_returns, results_table

    runs = [_hand_made_transfer_run(tmp_path / "a"), _hand_made_transfer_run(tmp_path / "b")]
    text = results_table(final_returns(runs, at=200, window=3))
    header = text.splitlines()[0]
    assert "[1: cartpole/balance]" in header and "[2: cartpole/balance_sparse]" in header
    assert "| sa | **9.0 ± 0.0 (2)** | **-190.0 ± 0.0 (2)** |" in text
    # within one column the steps must agree: task 2 at 150 beside task 2 at 200 is refused
    mixed = pd.concat([final_returns(runs[:1], at=200), final_returns(runs[1:], at=150)])
    with pytest.raises(InputError, match=r"balance_sparse\] are at different steps"):
        results_table(mixed)
