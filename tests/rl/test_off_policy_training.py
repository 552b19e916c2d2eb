"""`seqpgm rl train` with the off-policy agents: the run directory, skills.csv, evaluation, and
SIGKILL + resume ending bit-identical to an uninterrupted run, replay buffer included."""

import itertools
import json
import random
import signal
import sys
import time

import pytest
import torch

from seqpgm.rl.algos import ALGORITHMS
from seqpgm.rl.training import PROGRESS_COLUMNS, evaluate
from tests.rl.test_training import (
    _progress_without_timing,
    _start_and_wait_for_a_checkpoint,
    run_cli,
)

ENV = "InvertedPendulum-v5"
STEPS = 1200
SMALL = (
    "hidden = [16, 16]\nbatch_size = 32\nlearning_starts = 100\nlog_every = 100\nnum_skills = 3\n"
)


@pytest.fixture
def config(tmp_path):
    def write(algo):
        path = tmp_path / f"{algo}.toml"
        text = SMALL if algo == "sa-sac" else SMALL.replace("num_skills = 3\n", "")
        path.write_text(text)
        return path

    return write


def _args(algo, config_path, steps=STEPS):
    return [
        "train",
        "--algo",
        algo,
        "--env",
        ENV,
        "--steps",
        str(steps),
        "--seed",
        "2",
        "--config",
        str(config_path),
        "--no-progress",
    ]


@pytest.mark.parametrize("algo", ["sac", "sa-sac"])
def test_short_run_writes_every_file(tmp_path, algo, config):
    out = tmp_path / "run"
    proc = run_cli(*_args(algo, config(algo), 600), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    saved = json.loads((out / "config.json").read_text())
    assert saved["algo"] == algo and saved["hparams"]["buffer_size"] == 1_000_000
    lines = (out / "progress.csv").read_text().splitlines()
    header = lines[0].split(",")
    stats = ALGORITHMS[algo].progress_stats()
    assert header == [*PROGRESS_COLUMNS, *stats]
    updates = [dict(zip(header, row.split(","), strict=True)) for row in lines if ",update," in row]
    assert [int(u["step"]) for u in updates] == list(range(100, 601, 100))
    # the first iteration is all uniform steps: no loss statistics yet
    assert updates[0]["gradient_steps"] == "0" and updates[0]["critic_loss"] == ""
    assert all(u[name] != "" for u in updates[1:] for name in stats)
    skills = (out / "skills.csv").read_text().splitlines()
    assert skills[0] == "env,episode,t,skill"
    if algo == "sa-sac":
        rows = [tuple(int(v) for v in line.split(",")) for line in skills[1:]]
        assert len(rows) == 600 and all(0 <= skill < 3 for *_, skill in rows)
        for previous, row in itertools.pairwise(rows):  # t counts within episodes
            assert row[2] == (previous[2] + 1 if row[1] == previous[1] else 0)
    else:
        assert len(skills) == 1
    result = evaluate(out, episodes=2, deterministic=True)
    assert len(result["returns"]) == 2


@pytest.mark.parametrize("algo", ["sac", "sa-sac"])
def test_sigkill_and_resume_is_bit_identical(tmp_path, algo, config):
    reference = tmp_path / "reference"
    proc = run_cli(*_args(algo, config(algo)), "--out", str(reference))
    assert proc.returncode == 0, proc.stderr
    args = [*_args(algo, config(algo)), "--checkpoint-every", "2"]
    killed = tmp_path / "killed"
    rng = random.Random(algo)
    for attempt in range(2):
        command = [sys.executable, "-m", "seqpgm", "rl", *args, "--out", str(killed)]
        if attempt:
            command.append("--resume")
        proc = _start_and_wait_for_a_checkpoint(command, killed)
        time.sleep(rng.uniform(0.0, 0.3))
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        assert not (killed / "final.pt").exists()
    final = run_cli(*args, "--out", str(killed), "--resume")
    assert final.returncode == 0, final.stderr
    a = torch.load(reference / "final.pt", weights_only=True)
    b = torch.load(killed / "final.pt", weights_only=True)
    assert a["num_timesteps"] == b["num_timesteps"] == STEPS
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    for key in a["extra"]["target"]:
        assert torch.equal(a["extra"]["target"][key], b["extra"]["target"][key]), key
    for key, array in a["extra"]["replay"]["arrays"].items():
        assert torch.equal(array, b["extra"]["replay"]["arrays"][key]), key
    assert _progress_without_timing(reference / "progress.csv") == _progress_without_timing(
        killed / "progress.csv"
    )
    assert (reference / "skills.csv").read_bytes() == (killed / "skills.csv").read_bytes()
