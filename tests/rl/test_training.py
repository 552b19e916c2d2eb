import json
import random
import re
import signal
import subprocess
import sys
import time

import pytest
import torch

from seqpgm.rl.algos import ALGORITHMS
from seqpgm.rl.training import PROGRESS_COLUMNS

ENV = "InvertedPendulum-v5"


def run_cli(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "seqpgm", "rl", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture(scope="module")
def small_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "small.toml"
    path.write_text("rollout_length = 256\nepochs = 2\nminibatch_size = 64\n")
    return path


@pytest.mark.parametrize("algo", ["ppo", "sa", "wsa", "oc", "ppoc", "ahp", "dac"])
def test_short_run_writes_every_file(tmp_path, algo, small_config):
    out = tmp_path / "run"
    if algo == "oc":  # iterations of 64 A2C rollouts of 4 steps: 256 steps, as the others
        small_config = tmp_path / "oc.toml"
        small_config.write_text("rollout_length = 4\niteration_rollouts = 64\n")
    proc = run_cli(
        "train",
        "--algo",
        algo,
        "--env",
        ENV,
        "--steps",
        "2048",
        "--seed",
        "1",
        "--out",
        str(out),
        "--config",
        str(small_config),
        "--snapshot-every",
        "1024",
        "--no-progress",
    )
    assert proc.returncode == 0, proc.stderr
    assert "2048 steps" in proc.stdout
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == algo and config["env"] == ENV and config["steps"] == 2048
    assert config["hparams"]["rollout_length"] == (4 if algo == "oc" else 256)
    lines = (out / "progress.csv").read_text().splitlines()
    header = lines[0].split(",")
    stat_columns = ALGORITHMS[algo].progress_stats()
    assert header == [*PROGRESS_COLUMNS, *stat_columns]
    rows = [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]
    assert {r["kind"] for r in rows} == {"episode", "update"}
    # every statistic of every update is written (none blank, none lost)
    assert all(r[name] != "" for r in rows if r["kind"] == "update" for name in stat_columns)
    assert all(r["task"] == ENV for r in rows)
    assert sum(r["kind"] == "update" for r in rows) == 8
    skills = (out / "skills.csv").read_text().splitlines()
    hierarchical = algo != "ppo"
    terminations = algo not in ("ppo", "sa", "wsa")
    assert skills[0] == "env,episode,t,skill" + (",termination" if terminations else "")
    assert len(skills) == (2049 if hierarchical else 1)
    if hierarchical:  # each episode's rows count t = 0, 1, … over its whole length
        table = [tuple(int(v) for v in line.split(",")) for line in skills[1:]]
        assert {row[3] for row in table} <= {0, 1, 2, 3}
        if terminations:  # an option is chosen anew at every episode start
            assert all(row[4] == 1 for row in table if row[2] == 0)
            assert {row[4] for row in table} == {0, 1}
        lengths: dict[int, list[int]] = {}
        for _, episode, t, *_ in table:
            lengths.setdefault(episode, []).append(t)
        assert all(ts == list(range(len(ts))) for ts in lengths.values())
        finished = [int(r["episode_length"]) for r in rows if r["kind"] == "episode"]
        assert [len(lengths[e]) for e in range(len(finished))] == finished
    assert list((out / "tb").iterdir())
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "step_1024.pt",
        "step_2048.pt",
    ]
    final = torch.load(out / "final.pt", weights_only=True)
    assert isinstance(final["model"], dict) and final["num_timesteps"] == 2048
    proc = run_cli("eval", "--run", str(out), "--episodes", "3", "--deterministic")
    assert proc.returncode == 0, proc.stderr
    assert "return over 3 episodes" in proc.stdout and "±" in proc.stdout


WALL_CLOCK_COLUMNS = ("steps_per_second", "rollout_seconds", "update_seconds")


def _progress_without_timing(path):
    """progress.csv with the wall-clock columns blanked (they differ between runs)."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    timing = [header.index(name) for name in WALL_CLOCK_COLUMNS]
    out = []
    for line in lines:
        cells = line.split(",")
        for column in timing:
            cells[column] = ""
        out.append(cells)
    return out


RESUMED_STEPS = 4096  # 16 updates of 256 steps


def _resumable_args(algo, config):
    return [
        "--algo",
        algo,
        "--env",
        ENV,
        "--steps",
        str(RESUMED_STEPS),
        "--seed",
        "2",
        "--config",
        str(config),
        "--no-progress",
    ]


@pytest.fixture(scope="module")
def reference_runs(tmp_path_factory, small_config):
    """Uninterrupted runs, made once per algorithm, that interrupted ones must equal."""
    runs = {}

    def get(algo):
        if algo not in runs:
            out = tmp_path_factory.mktemp(f"reference-{algo}") / "run"
            proc = run_cli("train", *_resumable_args(algo, small_config), "--out", str(out))
            assert proc.returncode == 0, proc.stderr
            runs[algo] = out
        return runs[algo]

    return get


def _assert_same_run(reference, resumed):
    a = torch.load(reference / "final.pt", weights_only=True)
    b = torch.load(resumed / "final.pt", weights_only=True)
    assert a["num_timesteps"] == b["num_timesteps"] == RESUMED_STEPS
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    for key in ("mean", "var"):
        assert torch.equal(a["normalizer"][key], b["normalizer"][key])
    assert torch.equal(a["optimizer"]["state"][0]["exp_avg"], b["optimizer"]["state"][0]["exp_avg"])
    assert _progress_without_timing(reference / "progress.csv") == _progress_without_timing(
        resumed / "progress.csv"
    )
    assert (reference / "skills.csv").read_bytes() == (resumed / "skills.csv").read_bytes()


def _start_and_wait_for_a_checkpoint(command, run):
    """Start ``command``; return it once it has written a checkpoint newer than the one (if
    any) already in ``run``: training is then under way."""
    path = run / "checkpoint.pt"
    before = path.stat().st_mtime_ns if path.exists() else None
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if path.exists() and path.stat().st_mtime_ns != before:
            return proc
        time.sleep(0.01)
    proc.kill()
    raise AssertionError(f"no new checkpoint in {run}: {proc.communicate()[1]}")


def _unfinished(run):
    """The run stopped part way: no final.pt, its checkpoint short of the end."""
    assert not (run / "final.pt").exists()
    steps = torch.load(run / "checkpoint.pt", weights_only=True)["num_timesteps"]
    assert 0 < steps < RESUMED_STEPS
    updates = [row for row in (run / "progress.csv").read_text().splitlines() if ",update," in row]
    assert len(updates) < RESUMED_STEPS // 256
    return steps


@pytest.mark.parametrize(
    "algo",
    ["sa", "dac", *(pytest.param(a, marks=pytest.mark.slow) for a in ("ppo", "ppoc", "ahp"))],
)
def test_sigkill_and_resume_is_bit_identical(tmp_path, algo, small_config, reference_runs):
    """Killed (SIGKILL) at random moments with a checkpoint every 2 updates, then resumed:
    each resume starts from the last checkpoint and the end is the uninterrupted run."""
    args = [*_resumable_args(algo, small_config), "--checkpoint-every", "2"]
    killed = tmp_path / "killed"
    rng = random.Random(algo)
    for attempt in range(3):  # kill it at random moments, resume each time
        command = [sys.executable, "-m", "seqpgm", "rl", "train", *args, "--out", str(killed)]
        if attempt:
            command.append("--resume")
        proc = _start_and_wait_for_a_checkpoint(command, killed)
        time.sleep(rng.uniform(0.0, 0.15))
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        _unfinished(killed)
    final = run_cli("train", *args, "--out", str(killed), "--resume")
    assert final.returncode == 0, final.stderr
    _assert_same_run(reference_runs(algo), killed)


def test_sigint_and_sigterm_save_and_resume_bit_identically(tmp_path, small_config, reference_runs):
    run = tmp_path / "run"
    command = [sys.executable, "-m", "seqpgm", "rl", "train", "--out", str(run)]
    resume = [*command, "--resume", "--no-progress"]
    args = [*_resumable_args("sa", small_config), "--checkpoint-every", "2"]
    first = _start_and_wait_for_a_checkpoint([*command, *args], run)
    for proc, sig in ((first, signal.SIGINT), (None, signal.SIGTERM)):
        proc = proc or _start_and_wait_for_a_checkpoint(resume, run)
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 128 + sig, stderr
        steps = _unfinished(run)
        message = f"interrupted at step {steps} — resume with: seqpgm rl train --out {run} --resume"
        assert stderr.strip().splitlines()[-1] == f"seqpgm: {message}"
        assert "Traceback" not in stderr
    final = run_cli("train", "--out", str(run), "--resume", "--no-progress")  # only --out
    assert final.returncode == 0, final.stderr
    assert f"seqpgm: resuming {run} at step {steps} of {RESUMED_STEPS}" in final.stderr
    assert f"{RESUMED_STEPS} steps" in final.stdout
    _assert_same_run(reference_runs("sa"), run)


def _assert_one_line_error(proc, fragment):
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert fragment in proc.stderr, proc.stderr


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--env", "NoSuchEnv-v0"], "NoSuchEnv-v0"),
        (["--env", "CartPole-v1"], "Box"),
        (["--env", ENV, "--steps", "0"], "steps must be"),
        (["--env", ENV, "--steps", "-5"], "steps must be"),
        (["--env", "dmc:cartpole/fly"], "fly"),
    ],
)
def test_bad_train_input(tmp_path, args, fragment):
    proc = run_cli("train", *args, "--out", str(tmp_path / "run"), "--no-progress")
    _assert_one_line_error(proc, fragment)
    assert not (tmp_path / "run").exists()


def test_unknown_config_key(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("learning_rat = 0.1\n")
    proc = run_cli("train", "--env", ENV, "--out", str(tmp_path / "run"), "--config", str(config))
    _assert_one_line_error(proc, "learning_rat")
    assert not (tmp_path / "run").exists()


def _finished_ppo_run(out, config):
    """A short, finished PPO run in ``out``."""
    args = ["--algo", "ppo", "--env", ENV, "--steps", "256", "--config", str(config)]
    assert run_cli("train", *args, "--out", str(out), "--no-progress").returncode == 0
    return out


def _resume(out, algo="ppo", *extra):
    """``seqpgm rl train --resume`` of the run in ``out`` to 512 steps."""
    args = ["--algo", algo, "--env", ENV, "--steps", "512", *extra]
    return run_cli("train", *args, "--out", str(out), "--resume", "--no-progress")


def test_out_with_another_run_is_kept(tmp_path, small_config):
    out = _finished_ppo_run(tmp_path / "run", small_config)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    proc = run_cli(
        "train", "--algo", "ppo", "--env", ENV, "--steps", "256", "--out", str(out), "--no-progress"
    )
    _assert_one_line_error(proc, "--resume")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    _assert_one_line_error(_resume(out, "sa"), "algo")


def test_corrupt_checkpoint_is_reported_and_kept(tmp_path, small_config):
    out = _finished_ppo_run(tmp_path / "run", small_config)
    (out / "checkpoint.pt").write_bytes(b"garbage")
    _assert_one_line_error(_resume(out), "cannot be read")
    assert (out / "checkpoint.pt").read_bytes() == b"garbage"
    (out / "final.pt").write_bytes(b"garbage")
    (out / "checkpoint.pt").unlink()
    proc = run_cli("eval", "--run", str(out))
    _assert_one_line_error(proc, "cannot be read")


def test_checkpoint_that_does_not_fit_is_reported_and_kept(tmp_path, small_config):
    """A readable checkpoint from another layout (here: an optimizer with one group per
    parameter tensor, as an older seqpgm wrote) is refused with one line; nothing changes."""
    out = _finished_ppo_run(tmp_path / "run", small_config)
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    group = state["optimizer"]["param_groups"][0]
    group["params"] = list(range(8))
    torch.save(state, out / "checkpoint.pt")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    proc = _resume(out, "ppo", "--config", str(small_config))
    _assert_one_line_error(proc, "does not fit this ppo agent")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_eval_of_a_missing_run(tmp_path):
    _assert_one_line_error(run_cli("eval", "--run", str(tmp_path / "none")), "not a run directory")


def test_a_task_without_exact_state_trains_resumes_and_evaluates(tmp_path, small_config):
    """Pendulum-v1 (classic control): the run says once that a resume starts fresh episodes,
    records it in config.json, and trains, saves, resumes and evaluates."""
    run = tmp_path / "run"
    args = ["--env", "Pendulum-v1", "--steps", "1024", "--config", str(small_config)]
    proc = run_cli("train", *args, "--out", str(run), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("exact resume is not possible for 'Pendulum-v1'") == 1
    config = json.loads((run / "config.json").read_text())
    assert config["exact_resume"] is False and "fresh episodes" in config["resume_note"]
    assert torch.load(run / "final.pt", weights_only=True)["envs"] is None
    summary, notes = _quiet_train(out=run, resume=True, steps=2048)
    assert notes == [f"resuming {run} at step 1024 of 2048 with fresh episodes"]
    assert summary["steps"] == 2048 and summary["exact_resume"] is False
    assert json.loads((run / "config.json").read_text())["steps"] == 2048
    from seqpgm.rl.training import evaluate

    result = evaluate(run, episodes=2)
    assert result["lengths"] == [200, 200] and result == evaluate(run, episodes=2)


def _quiet_train(**kwargs):
    from seqpgm.rl.training import train

    notes = []
    summary = train(progress=False, echo=notes.append, **kwargs)
    return summary, notes


TINY = {"rollout_length": 64, "epochs": 1, "minibatch_size": 64}


def test_resume_takes_the_run_settings_from_config_json(tmp_path):
    run = tmp_path / "run"
    summary, notes = _quiet_train(
        algo="ppo", env=ENV, steps=128, seed=3, out=run, hparams=TINY, checkpoint_every=1
    )
    assert notes == []  # a MuJoCo task: nothing to say
    config = json.loads((run / "config.json").read_text())
    assert config["exact_resume"] is True and config["resume_note"] is None
    assert (config["checkpoint_every"], config["seed"]) == (1, 3)
    # every setting is recorded, defaults included, so the run reads the same under later code
    full = ALGORITHMS["ppo"].config_class.from_dict(TINY).to_dict()
    assert config["hparams"] == full and full["rollout_length"] == 64 and len(full) > len(TINY)
    summary, notes = _quiet_train(out=run, resume=True, steps=256)
    assert notes == [f"resuming {run} at step 128 of 256"]
    assert summary["steps"] == 256 and summary["algo"] == "ppo" and summary["env"] == ENV
    final = torch.load(run / "final.pt", weights_only=True)
    assert final["seed"] == 3 and final["config"]["rollout_length"] == 64
    # the same settings, given again, agree; a finished run resumed as it is stays finished
    summary, notes = _quiet_train(
        algo="ppo", env=ENV, seed=3, out=run, resume=True, hparams={"epochs": 1}
    )
    assert summary["steps"] == 256 and notes == [f"resuming {run} at step 256 of 256"]


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ({"algo": "sa"}, "the run has algo = 'ppo', the command gives 'sa'"),
        ({"env": "Hopper-v5"}, "env = 'InvertedPendulum-v5', the command gives 'Hopper-v5'"),
        ({"seed": 4}, "seed = 3, the command gives 4"),
        ({"num_envs": 2}, "num_envs = 1, the command gives 2"),
        ({"checkpoint_every": 7}, "checkpoint_every = 1, the command gives 7"),
        ({"snapshot_every": 10}, "snapshot_every = 100000, the command gives 10"),
        ({"steps": 64}, "steps = 128, the command gives 64; steps may only grow"),
        ({"hparams": {"epochs": 2}}, "epochs = 1, the config gives 2"),
        ({"hparams": {"epoch": 2}}, "did you mean 'epochs'"),
    ],
)
def test_resume_refuses_options_that_contradict_the_run(tmp_path, option, message):
    from seqpgm.errors import SeqpgmError

    run = tmp_path / "run"
    _quiet_train(algo="ppo", env=ENV, steps=128, seed=3, out=run, hparams=TINY, checkpoint_every=1)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    with pytest.raises(SeqpgmError, match=re.escape(message)):
        _quiet_train(out=run, resume=True, **option)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before


def test_new_runs_need_an_env_and_resumes_a_run(tmp_path):
    from seqpgm.errors import InputError

    with pytest.raises(InputError, match="--env is required"):
        _quiet_train(out=tmp_path / "new")
    with pytest.raises(InputError, match=r"config.json is missing"):
        _quiet_train(out=tmp_path, resume=True)
    with pytest.raises(InputError, match="not a run directory"):
        _quiet_train(out=tmp_path / "absent", resume=True)
    assert not (tmp_path / "new").exists() and not (tmp_path / "absent").exists()


def test_summary_counts_the_episodes_of_its_mean(tmp_path):
    from seqpgm.rl._cli import _summary_line

    summary, _ = _quiet_train(env="HalfCheetah-v5", steps=1500, out=tmp_path / "hc", hparams=TINY)
    assert summary["episodes"] == summary["final_return_episodes"] == 1  # 1000-step episodes
    line = _summary_line(summary)
    assert "mean return of the 1 episode so far (fewer than 20)" in line
    summary.update(final_return_episodes=0, final_return_20=float("nan"), episodes=0)
    assert "no episode finished yet" in _summary_line(summary)
    summary.update(final_return_episodes=20, final_return_20=1.5, episodes=30)
    assert "mean return of the last 20 episodes 1.50" in _summary_line(summary)


def test_checkpoints_follow_the_cadence(tmp_path):
    run = tmp_path / "run"
    saved = []
    import seqpgm.rl.training as training

    original = training._atomic_torch_save

    def spy(path, data):
        saved.append((path.name, data["num_updates"]))
        original(path, data)

    training._atomic_torch_save = spy
    try:
        _quiet_train(
            algo="ppo",
            env=ENV,
            steps=64 * 7,
            out=run,
            hparams=TINY,
            checkpoint_every=3,
            snapshot_every=64 * 5,
        )
    finally:
        training._atomic_torch_save = original
    assert saved == [
        ("checkpoint.pt", 3),
        ("checkpoint.pt", 5),  # a kept snapshot at step 320 forces one
        ("step_320.pt", 5),
        ("checkpoint.pt", 6),
        ("checkpoint.pt", 7),  # the end
        ("final.pt", 7),
    ]


def test_rl_cli_imports_nothing_heavy_and_offers_the_registry():
    code = (
        "import sys, seqpgm.rl._cli as c; "
        "print(sorted(m for m in ('torch', 'gymnasium', 'numpy') if m in sys.modules)); "
        "print(sorted(c.Algo.__members__))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    heavy, choices = proc.stdout.splitlines()
    from seqpgm.rl.algos import ALGORITHMS

    assert heavy == "[]"
    assert choices == str(sorted(ALGORITHMS))
