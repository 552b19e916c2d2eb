"""The skill interpretation tools (thesis §3.1.2-3.1.3, figs. 3.2-3.6): durations and option
usage on hand-written skills.csv logs with known answers, and sequences, W_S and the
perturbation decoding on tiny real runs, checked against the agents' own networks."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from seqpgm.cli import app
from seqpgm.errors import DataError, InputError
from seqpgm.rl.algos import OnPolicyAlgorithm
from seqpgm.rl.analysis import (
    option_usage,
    perturb_skill_context,
    perturbations,
    skill_context_matrix,
    skill_durations,
    skill_model,
    skill_sequences,
)
from seqpgm.rl.nets import SkillActionNet

runner = CliRunner()


def write_log(path, rows, algo="sa", hparams=None, header="env,episode,t,skill"):
    """A run directory by hand: config.json and skills.csv with these rows (file order)."""
    path.mkdir(parents=True)
    config = {"algo": algo, "env": "Pendulum-v1", "seed": 0, "steps": 100, "num_envs": 2}
    config["hparams"] = hparams or {}
    (path / "config.json").write_text(json.dumps(config))
    lines = [header, *(",".join(map(str, row)) for row in rows)]
    (path / "skills.csv").write_text("\n".join(lines) + "\n")
    return path


# Two envs logged step by step (env 0's row, then env 1's). Env 1's episode 0 ends first
# (t = 3), then env 0's episode 0 (t = 5); both then start episode 1 with the skill they ended
# on, so a run that crossed an episode or env boundary would change the answers.
TWO_ENVS = [
    (0, 0, 0, 0), (1, 0, 0, 0),
    (0, 0, 1, 0), (1, 0, 1, 0),
    (0, 0, 2, 1), (1, 0, 2, 0),
    (0, 0, 3, 1), (1, 0, 3, 0),
    (0, 0, 4, 1), (1, 1, 0, 0),
    (0, 0, 5, 0), (1, 1, 1, 2),
    (0, 1, 0, 0), (1, 1, 2, 2),
    (0, 1, 1, 0), (1, 1, 3, 0),
]  # fmt: skip


def test_durations_never_cross_episodes_or_envs(tmp_path):
    run = write_log(tmp_path / "run", TWO_ENVS, hparams={"num_skills": 3})
    durations = skill_durations(run)
    assert list(durations.columns) == [
        "training_episode", "env", "episode", "step", "episode_length",
        "skill", "mean_duration", "runs", "steps_active",
    ]  # fmt: skip
    assert len(durations) == 4 * 3  # every skill in every episode
    table = durations.set_index(["training_episode", "skill"])
    # episodes in the order they end: env 1 ep 0 (row 8), env 0 ep 0 (row 11), env 0 ep 1,
    # env 1 ep 1
    episodes = durations.drop_duplicates("training_episode")
    assert episodes[["env", "episode", "step", "episode_length"]].values.tolist() == [
        [1, 0, 8, 4],
        [0, 0, 11, 6],
        [0, 1, 15, 2],
        [1, 1, 16, 4],
    ]
    expected = {
        # (training episode, skill): (mean duration, runs, steps active)
        (0, 0): (4.0, 1, 4),  # env 1: 0 0 0 0
        (1, 0): (1.5, 2, 3),  # env 0: 0 0 | 1 1 1 | 0
        (1, 1): (3.0, 1, 3),
        (2, 0): (2.0, 1, 2),  # env 0 ep 1: 0 0 (not 3: ep 0 ended on skill 0)
        (3, 0): (1.0, 2, 2),  # env 1 ep 1: 0 | 2 2 | 0 (not 5 for its first 0)
        (3, 2): (2.0, 1, 2),
    }
    for key, (mean, runs, active) in expected.items():
        assert table.loc[key, ["mean_duration", "runs", "steps_active"]].tolist() == [
            mean,
            runs,
            active,
        ], key
    unused = table.drop(index=list(expected))
    assert (unused["mean_duration"] == 0).all() and (unused["runs"] == 0).all()


def test_a_restarted_episode_is_a_new_episode(tmp_path):
    # a resume without the env state starts a fresh episode under the same number at t = 0
    rows = [(0, 0, 0, 1), (0, 0, 1, 1), (0, 0, 2, 1), (0, 0, 0, 1), (0, 0, 1, 0)]
    durations = skill_durations(write_log(tmp_path / "run", rows))
    assert durations.query("skill == 1")["mean_duration"].tolist() == [3.0, 1.0]
    assert durations.query("skill == 0")["runs"].tolist() == [0, 1]


@pytest.mark.parametrize(
    ("rows", "header", "message"),
    [
        (None, None, "skills.csv is missing"),
        ([], "", "is empty: it lacks even the header row"),
        ([], "env,episode,t,skill", "holds the header only"),
        ([(0, 0, 0)], "env,episode,t", r"lacks the column\(s\) skill"),
        ([(0, 0, 0, 1), (0, 0, 1, "x")], "env,episode,t,skill", r"line 3: skill must be a"),
        ([(0, 0, 0, 1), (0, 0, 1, -1)], "env,episode,t,skill", r"line 3: skill must be a"),
        ([(0, 0, 0, 1), (0, 0, 1, 4)], "env,episode,t,skill", r"line 3: skill must be below 4"),
        ([(0, 0, 0, 1), (0, 0, 2, 1)], "env,episode,t,skill", r"line 3: env 0 episode 0 t = 2"),
        ([(0, 0, 0, 1), (0, 1, 1, 1)], "env,episode,t,skill", r"line 3: .*t = 1 after episode"),
        ([(0, 1, 0, 1), (0, 0, 0, 1)], "env,episode,t,skill", r"line 3: env 0 episode 0"),
        ([(0, 0, 1, 1)], "env,episode,t,skill", r"line 2: .* as the env's first row"),
        ([(0, 0, 0, 1, 2)], "env,episode,t,skill,termination", r"termination must be below 2"),
    ],
)
def test_a_bad_skill_log_is_refused_naming_the_problem(tmp_path, rows, header, message):
    run = write_log(tmp_path / "run", rows or [], header=header or "")
    if rows is None:
        (run / "skills.csv").unlink()
    with pytest.raises(DataError, match=message):
        skill_durations(run)


def test_runs_without_skills_are_refused(tmp_path):
    ppo = write_log(tmp_path / "ppo", [], algo="ppo")
    with pytest.raises(InputError, match=r"is a ppo run: ppo chooses no skills.*sa, wsa, oc"):
        skill_durations(ppo)
    with pytest.raises(InputError, match="chooses no skills"):
        skill_sequences(ppo)
    with pytest.raises(InputError, match="chooses no skills"):
        skill_context_matrix(ppo)
    unknown = write_log(tmp_path / "mine", [(0, 0, 0, 0)], algo="mine")
    with pytest.raises(DataError, match="names the algorithm 'mine'"):
        option_usage(unknown)
    with pytest.raises(InputError, match=r"holds no config\.json"):
        skill_durations(tmp_path)


def test_option_usage_counts_steps_runs_and_terminations(tmp_path):
    # termination 1 at t > 0 ends the option of t − 1 (even when the same one is chosen
    # again); at an episode's first step it ends nothing
    rows = [
        (0, 0, 0, 0, 1), (0, 0, 1, 0, 0), (0, 0, 2, 1, 1), (0, 0, 3, 1, 0), (0, 0, 4, 0, 1),
        (0, 1, 0, 0, 1), (0, 1, 1, 0, 1), (0, 1, 2, 0, 0),
    ]  # fmt: skip
    run = write_log(
        tmp_path / "dac",
        rows,
        algo="dac",
        hparams={"num_options": 3},
        header="env,episode,t,skill,termination",
    )
    usage = option_usage(run)
    assert usage["option"].tolist() == [0, 1, 2]
    assert usage["steps"].tolist() == [6, 2, 0]
    assert usage["share"].tolist() == [0.75, 0.25, 0.0]
    assert usage["runs"].tolist() == [3, 1, 0]
    assert usage["mean_duration"].tolist() == [2.0, 2.0, 0.0]
    assert usage["terminations"].tolist() == [2.0, 1.0, 0.0]  # t=2 and ep 1 t=1; t=4
    assert usage["termination_rate"].tolist()[:2] == [2 / 6, 1 / 2]
    assert np.isnan(usage["termination_rate"].iloc[2])
    last = option_usage(run, last_episodes=1)  # episode 1 only: 0 0 0, one re-choice
    assert last["steps"].tolist() == [3, 0, 0] and last["terminations"].tolist() == [1, 0, 0]
    sa = option_usage(write_log(tmp_path / "sa", TWO_ENVS, hparams={"num_skills": 3}))
    assert sa["steps"].tolist() == [11, 3, 2] and sa["terminations"].isna().all()
    with pytest.raises(InputError, match="last_episodes must be a positive"):
        option_usage(run, last_episodes=0)


def test_perturbations_are_the_thesis_range():
    values = perturbations()
    assert values.size == 20 and values[0] == -0.1 and values[-1] == 0.09
    assert np.allclose(np.diff(values), 0.01) and 0.0 in values
    assert np.allclose(perturbations(0.05), values * 5)
    with pytest.raises(InputError, match="step must be a positive number"):
        perturbations(0)


# -- tiny real runs ---------------------------------------------------------------------------

TINY = {"rollout_length": 64, "epochs": 1, "minibatch_size": 64}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Pendulum runs of a few hundred steps: sa (5 skills × 12 context dimensions, sizes
    that no default shares), dac and ppo."""
    from seqpgm.rl.training import train

    root = tmp_path_factory.mktemp("skill-runs")
    runs = {}
    for name, algo, steps, extra in [
        ("sa", "sa", 448, {"num_skills": 5, "embed_dim": 12}),
        ("dac", "dac", 256, {}),
        ("ppo", "ppo", 128, {}),
    ]:
        runs[name] = root / name
        train(algo, "Pendulum-v1", steps, 0, runs[name], hparams={**TINY, **extra},
              progress=False, echo=lambda _: None)  # fmt: skip
    return runs


def _net(run) -> SkillActionNet:
    agent = OnPolicyAlgorithm.load(run / "final.pt")
    agent.close()
    return agent.net


def test_durations_of_a_real_run_cover_every_logged_step(trained):
    durations = skill_durations(trained["sa"])
    assert durations["steps_active"].sum() == 448
    assert durations["training_episode"].nunique() == 3  # two 200-step episodes and 48 steps
    assert durations.drop_duplicates("training_episode")["episode_length"].tolist() == [
        200,
        200,
        48,
    ]
    assert set(durations["skill"]) == set(range(5))


def test_heatmap_values_are_w_s(trained, tmp_path):
    matrix = skill_context_matrix(trained["sa"])
    net = _net(trained["sa"])
    assert matrix.shape == (5, 12)
    assert np.array_equal(matrix.to_numpy(), net.contexts[:5].detach().double().numpy())
    png, csv = tmp_path / "w.png", tmp_path / "w.csv"
    result = runner.invoke(
        app, ["rl", "skills", "heatmap", str(trained["sa"]), "--out", str(png), "--csv", str(csv)]
    )
    assert result.exit_code == 0, result.output
    assert "5 skills × 12 dimensions" in result.output and png.stat().st_size > 0
    written = pd.read_csv(csv, index_col="skill")
    assert np.allclose(written.to_numpy(), matrix.to_numpy())


def test_a_baseline_heatmap_says_there_is_no_w_s_and_usage_is_offered(trained, tmp_path):
    png = tmp_path / "h.png"
    result = runner.invoke(app, ["rl", "skills", "heatmap", str(trained["dac"]), "--out", str(png)])
    assert isinstance(result.exception, InputError)
    message = str(result.exception)
    assert "dac run" in message and "no skill context matrix W_S" in message
    assert "--usage" in message and "skills duration" in message
    assert not png.exists()
    csv = tmp_path / "usage.csv"
    args = ["rl", "skills", "heatmap", str(trained["dac"]), "--usage", "--out", str(png)]
    result = runner.invoke(app, [*args, "--csv", str(csv)])
    assert result.exit_code == 0, result.output
    usage = pd.read_csv(csv)
    assert usage["steps"].sum() == 256 and usage["terminations"].notna().all()
    assert png.stat().st_size > 0
    # durations and sequences work for the baselines' options as for SA's skills
    assert skill_durations(trained["dac"])["steps_active"].sum() == 256
    sequences = skill_sequences(trained["dac"], 1, max_steps=25)
    assert len(sequences) == 25 and sequences["skill"].between(0, 3).all()
    with pytest.raises(InputError, match="no skill context matrix"):
        perturb_skill_context(trained["dac"], 0, [0])


def test_deterministic_sequences_are_the_skill_policy_s_argmax(trained):
    agent = skill_model.load_hierarchical_agent(trained["sa"])
    try:
        recording = skill_model.record_episodes(agent, 2, deterministic=True, max_steps=30)
    finally:
        agent.close()
    steps = recording.steps
    assert steps["episode"].tolist() == [0] * 30 + [1] * 30
    assert steps["t"].tolist() == list(range(30)) * 2
    # each recorded state and its previous skill (the start token at t = 0) give the skill
    skills = torch.as_tensor(steps["skill"].to_numpy().copy())
    previous = torch.cat([torch.tensor([5]), skills[:-1]])
    previous[torch.as_tensor(steps["t"].to_numpy() == 0)] = 5
    with torch.no_grad():
        logits = agent.net.skill_logits_of(torch.from_numpy(recording.states), previous)
    assert torch.equal(logits.argmax(-1), skills)
    # the states are the observations each skill was chosen on: replay the episode
    from seqpgm.rl.envs import make_env

    env = make_env("Pendulum-v1", 10_000, 1)
    obs, _ = env.reset(seed=10_000)
    state = None
    for t in range(30):
        assert np.array_equal(agent.normalizer.normalize(obs)[0], recording.states[t]), t
        action, state = agent.predict(obs, state, deterministic=True)
        assert state[0] == steps["skill"].iloc[t]
        obs, *_ = env.step(action)
    env.close()
    # the same call gives the same episodes; the stochastic ones are seeded too
    assert skill_sequences(trained["sa"], 2, True, max_steps=30).equals(steps)
    stochastic = skill_sequences(trained["sa"], 2, max_steps=30)
    assert stochastic.equals(skill_sequences(trained["sa"], 2, max_steps=30))


def test_sequence_command_writes_png_and_csv(trained, tmp_path):
    png, csv = tmp_path / "s.png", tmp_path / "s.csv"
    args = ["rl", "skills", "sequence", str(trained["sa"]), "--episodes", "3", "--out", str(png)]
    result = runner.invoke(app, [*args, "--max-steps", "20", "--deterministic", "--csv", str(csv)])
    assert result.exit_code == 0, result.output
    assert "3 deterministic episodes, 60 steps" in result.output
    table = pd.read_csv(csv)
    assert list(table.columns) == ["episode", "t", "skill", "reward"] and len(table) == 60
    assert png.stat().st_size > 0


def test_perturbation_changes_only_the_asked_entry_and_decodes_with_the_model(trained, monkeypatch):
    net = _net(trained["sa"])
    original = net.contexts.detach().clone()
    seen = []
    real_action_of = SkillActionNet.action_of

    def spy(self, obs, skill):
        if obs.shape[0] > 1:  # the decoding calls (acting predicts one state at a time)
            seen.append((self.contexts.detach().clone(), obs.clone(), skill.clone()))
        return real_action_of(self, obs, skill)

    monkeypatch.setattr(SkillActionNet, "action_of", spy)
    table = perturb_skill_context(trained["sa"], 2, [3, 7], states="all", episodes=1)
    monkeypatch.undo()
    deltas = perturbations()
    assert len(seen) == 2 * 20
    for call, ((contexts, obs, skill), (dim, delta)) in enumerate(
        zip(seen, [(d, x) for d in (3, 7) for x in deltas], strict=True)
    ):
        change = contexts - original
        expected = torch.zeros_like(change)
        expected[2, dim] = float(delta)
        assert torch.allclose(change, expected, atol=1e-7), call
        assert (skill == 2).all() and obs.shape[0] == 200
    # the numbers: the model's own decoder on the perturbed context, averaged over states
    obs = seen[0][1]
    for dim in (3, 7):
        for delta in (-0.1, 0.0, 0.05):
            context = original[2].clone()
            context[dim] += delta
            with torch.no_grad():
                mean, _ = net.action_head(
                    net.action_body(torch.cat([obs, context.expand(len(obs), -1)], -1))
                )
            rows = table[(table["dim"] == dim) & np.isclose(table["perturbation"], delta)]
            assert np.allclose(rows["mean_action"], mean.mean(0).numpy(), atol=1e-6)
    at_zero = table[table["perturbation"] == 0.0]
    with torch.no_grad():
        unperturbed, _ = net.action_of(obs, torch.full((len(obs),), 2))
    assert np.allclose(at_zero["mean_action"], unperturbed.mean(0).item(), atol=1e-6)
    assert (at_zero["change"] == 0).all()
    assert np.allclose(
        table["context_value"], original[2, table["dim"]].numpy() + table["perturbation"]
    )
    # a perturbation that did nothing would leave every dim's actions flat
    spread = table.groupby("dim")["mean_action"].agg(np.ptp)
    assert (spread > 0).all()
    assert table["action_name"].unique().tolist() == ["action 0"]  # Pendulum is not MuJoCo


def test_perturb_states_where_the_skill_is_active(trained, monkeypatch):
    recording = skill_model.Recording(
        pd.DataFrame({"episode": [0] * 4, "t": range(4), "skill": [1, 0, 1, 1], "reward": 0.0}),
        np.arange(12, dtype=np.float32).reshape(4, 3) / 10,
    )
    monkeypatch.setattr(skill_model, "record_episodes", lambda *args, **kwargs: recording)
    table = perturb_skill_context(trained["sa"], 1, [0])
    assert (table["states"] == 3).all()
    net = _net(trained["sa"])
    with torch.no_grad():
        mean, _ = net.action_of(torch.from_numpy(recording.states[[0, 2, 3]]), torch.ones(3).long())
    assert np.isclose(table.query("perturbation == 0")["mean_action"].item(), mean.mean().item())
    with pytest.raises(InputError, match=r"never chose skill 4 .* it chose \[0, 1\]"):
        perturb_skill_context(trained["sa"], 4, [0])
    assert (perturb_skill_context(trained["sa"], 4, [0], states="all")["states"] == 4).all()


@pytest.mark.parametrize(
    ("skill", "dims", "states", "message"),
    [
        (5, [0], "active", r"skill 5 is out of range: the agent has 5 skills, 0 … 4"),
        (-1, [0], "active", r"skill -1 is out of range"),
        (0, [12], "active", r"dim 12 is out of range: the agent has 12 context dimensions"),
        (0, [], "active", r"dims is empty"),
        (0, [1, 1], "active", r"dims repeats a dimension"),
        (0, [1], "some", r"states must be one of active, all"),
    ],
)
def test_perturb_refuses_bad_arguments(trained, skill, dims, states, message):
    with pytest.raises(InputError, match=message):
        perturb_skill_context(trained["sa"], skill, dims, states=states)


def test_perturb_command_takes_dims_in_every_form(trained, tmp_path):
    png, csv = tmp_path / "p.png", tmp_path / "p.csv"
    base = ["rl", "skills", "perturb", str(trained["sa"]), "--skill", "0", "--out", str(png)]
    result = runner.invoke(app, [*base, "--dims", "1", "4", "--states", "all", "--csv", str(csv)])
    assert result.exit_code == 0, result.output
    assert "dims 1, 4" in result.output and "(all) of 4 stochastic episode(s)" in result.output
    table = pd.read_csv(csv)
    assert table["dim"].unique().tolist() == [1, 4] and len(table) == 2 * 20
    for dims in (["--dims", "1,4"], ["--dims", "1", "--dims", "4"]):
        result = runner.invoke(
            app, [*base, *dims, "--states", "all", "--change", "--episodes", "1"]
        )
        assert result.exit_code == 0, result.output
        assert "dims 1, 4" in result.output
    result = runner.invoke(app, [*base, "--dims", "a"])
    assert isinstance(result.exception, InputError) and "--dims takes integers" in str(
        result.exception
    )


def test_commands_on_a_run_without_a_model_or_without_skills(trained, tmp_path):
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("config.json", "skills.csv"):
        shutil.copy(trained["sa"] / name, bare / name)
    png = tmp_path / "x.png"
    result = runner.invoke(app, ["rl", "skills", "heatmap", str(bare), "--out", str(png)])
    assert isinstance(result.exception, DataError)
    assert "holds no final.pt or checkpoint.pt" in str(result.exception)
    shutil.copy(trained["dac"] / "final.pt", bare / "final.pt")
    result = runner.invoke(app, ["rl", "skills", "sequence", str(bare), "--out", str(png)])
    assert isinstance(result.exception, DataError)
    assert "holds a dac agent, but" in str(result.exception) and "says sa" in str(result.exception)
    (bare / "final.pt").unlink()
    # the log alone is enough for the durations
    result = runner.invoke(app, ["rl", "skills", "duration", str(bare), "--out", str(png)])
    assert result.exit_code == 0, result.output
    assert png.stat().st_size > 0
    assert "3 training episodes, 5 skills" in result.output
    proc = subprocess.run(
        [sys.executable, "-m", "seqpgm", "rl", "skills", "duration", str(trained["ppo"]),
         "--out", str(tmp_path / "d.png")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 1
    assert proc.stderr.startswith(f"seqpgm: error: {trained['ppo']} is a ppo run: ppo chooses")
    assert proc.stderr.count("\n") == 1 and not (tmp_path / "d.png").exists()
