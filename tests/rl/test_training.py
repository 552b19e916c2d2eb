import json
import random
import signal
import subprocess
import sys
import time

import pytest
import torch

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


@pytest.mark.parametrize("algo", ["ppo", "sa"])
def test_short_run_writes_every_file(tmp_path, algo, small_config):
    out = tmp_path / "run"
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
    assert config["hparams"]["rollout_length"] == 256
    lines = (out / "progress.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert {
        "step",
        "task",
        "kind",
        "episode_return",
        "episode_length",
        "steps_per_second",
        "skill_entropy",
    } <= set(header)
    rows = [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]
    assert {r["kind"] for r in rows} == {"episode", "update"}
    assert all(r["task"] == ENV for r in rows)
    assert sum(r["kind"] == "update" for r in rows) == 8
    skills = (out / "skills.csv").read_text().splitlines()
    assert skills[0] == "env,episode,t,skill"
    assert len(skills) == (2049 if algo == "sa" else 1)
    if algo == "sa":  # each episode's rows count t = 0, 1, … over its whole length
        table = [tuple(int(v) for v in line.split(",")) for line in skills[1:]]
        assert {skill for *_, skill in table} <= {0, 1, 2, 3}
        lengths: dict[int, list[int]] = {}
        for _, episode, t, _ in table:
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


def _progress_without_timing(path):
    """progress.csv with the wall-clock column blanked (it differs between runs)."""
    lines = path.read_text().splitlines()
    column = lines[0].split(",").index("steps_per_second")
    out = []
    for line in lines:
        cells = line.split(",")
        cells[column] = ""
        out.append(cells)
    return out


@pytest.mark.parametrize("algo", ["sa", "ppo"])
def test_sigkill_and_resume_is_bit_identical(tmp_path, algo, small_config):
    args = [
        "--algo",
        algo,
        "--env",
        ENV,
        "--steps",
        "3072",
        "--seed",
        "2",
        "--config",
        str(small_config),
        "--no-progress",
    ]
    reference = tmp_path / "reference"
    assert run_cli("train", *args, "--out", str(reference)).returncode == 0
    killed = tmp_path / "killed"
    rng = random.Random(algo)
    for attempt in range(3):  # kill it at random moments, resume each time
        command = [sys.executable, "-m", "seqpgm", "rl", "train", *args, "--out", str(killed)]
        if attempt:
            command.append("--resume")
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.time() + 120
        while not (killed / "checkpoint.pt").exists() and time.time() < deadline:
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 0.8))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    final = run_cli("train", *args, "--out", str(killed), "--resume")
    assert final.returncode == 0, final.stderr
    a = torch.load(reference / "final.pt", weights_only=True)
    b = torch.load(killed / "final.pt", weights_only=True)
    assert a["num_timesteps"] == b["num_timesteps"] == 3072
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    for key in ("mean", "var"):
        assert torch.equal(a["normalizer"][key], b["normalizer"][key])
    assert _progress_without_timing(reference / "progress.csv") == _progress_without_timing(
        killed / "progress.csv"
    )
    assert (reference / "skills.csv").read_bytes() == (killed / "skills.csv").read_bytes()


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
