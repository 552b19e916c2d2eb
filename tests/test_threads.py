"""The thread policy: library calls leave the process' torch thread count as they found it,
every command that runs torch takes --threads (default 1), and a run records its count."""

import json

import pytest
import torch
from typer.testing import CliRunner

import seqpgm
from seqpgm._util.threads import DEFAULT_THREADS
from seqpgm.cli import app
from seqpgm.errors import ConfigError, InputError
from seqpgm.rl import PPO

runner = CliRunner()
SMALL = {"rollout_length": 64, "epochs": 1, "minibatch_size": 32}

# every command whose work runs torch (networks, checkpoints of agents or market models)
TORCH_COMMANDS = [
    ["demo"],
    ["rl", "train"],
    ["rl", "eval"],
    ["rl", "modes"],
    ["rl", "table"],
    ["rl", "render"],
    ["rl", "skills", "sequence"],
    ["rl", "skills", "heatmap"],
    ["rl", "skills", "perturb"],
    ["market", "train"],
    ["market", "evaluate"],
]


@pytest.fixture
def outside_count():
    """A count no code of seqpgm would pick, restored after the test."""
    before = torch.get_num_threads()
    torch.set_num_threads(3)
    yield 3
    torch.set_num_threads(before)


def test_building_and_training_an_agent_keep_the_callers_count(outside_count):
    seen = []
    agent = PPO("InvertedPendulum-v5", seed=0, num_threads=2, **SMALL)
    assert torch.get_num_threads() == outside_count  # building it changes nothing
    agent.learn(128, callback=lambda agent, stats: seen.append(torch.get_num_threads()))
    assert seen == [2, 2]  # training runs with the run's num_threads
    assert torch.get_num_threads() == outside_count  # and gives the count back


@pytest.mark.parametrize("algo", ["ppo", "sa", "dac", "sac", "sa-sac"])
def test_an_agent_is_a_function_of_its_config_whatever_the_callers_count(algo, outside_count):
    """The networks' orthogonal initialisation depends on the thread count: it runs with the
    run's (1), so the caller's 3 threads give the parameters 1 thread gives."""
    from seqpgm.rl.algos import ALGORITHMS

    def parameters():
        agent = ALGORITHMS[algo]("InvertedPendulum-v5", seed=0)
        values = [p.detach().clone() for p in agent.net.parameters()]
        agent.close()
        return values

    under_three = parameters()
    assert torch.get_num_threads() == outside_count
    torch.set_num_threads(1)
    under_one = parameters()
    torch.set_num_threads(outside_count)
    assert all(torch.equal(a, b) for a, b in zip(under_three, under_one, strict=True))


def test_torch_threads_is_scoped_and_checked(outside_count):
    with seqpgm.torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == outside_count
    with pytest.raises(RuntimeError), seqpgm.torch_threads(2):
        raise RuntimeError("a failing block still restores the count")
    assert torch.get_num_threads() == outside_count
    with seqpgm.torch_threads(None):
        assert torch.get_num_threads() == outside_count
    for bad in (0, -1, 1.5, True, "2"):
        with (
            pytest.raises(InputError, match="threads must be a positive integer"),
            seqpgm.torch_threads(bad),
        ):
            pass  # pragma: no cover - never entered


@pytest.mark.parametrize("command", TORCH_COMMANDS, ids=" ".join)
def test_every_torch_command_takes_threads(command):
    result = runner.invoke(app, [*command, "--help"], terminal_width=200)
    assert result.exit_code == 0, result.output
    assert "--threads" in result.output
    default = "--resume: the run's" if command == ["rl", "train"] else f"default: {DEFAULT_THREADS}"
    assert default in " ".join(result.output.split())


def test_market_evaluate_runs_with_the_threads_given(monkeypatch, tmp_path, outside_count):
    import seqpgm.market.training as market_training

    seen = []
    monkeypatch.setattr(
        market_training, "evaluate", lambda *a, **k: seen.append(torch.get_num_threads())
    )
    for argv, expected in ((["--threads", "2"], 2), ([], DEFAULT_THREADS)):
        result = runner.invoke(app, ["market", "evaluate", "--run", str(tmp_path), *argv])
        assert result.exit_code == 0, result.output
        assert seen.pop() == expected


def test_rl_train_records_threads_and_refuses_a_contradicting_config(tmp_path, outside_count):
    config = tmp_path / "small.toml"
    config.write_text("rollout_length = 64\nepochs = 1\nminibatch_size = 32\n")
    run = tmp_path / "run"
    args = ["rl", "train", "--algo", "ppo", "--env", "InvertedPendulum-v5", "--steps", "64"]
    result = runner.invoke(
        app, [*args, "--config", str(config), "--out", str(run), "--threads", "2", "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    recorded = json.loads((run / "config.json").read_text())
    assert recorded["hparams"]["num_threads"] == 2
    config.write_text("num_threads = 1\n")
    result = runner.invoke(
        app, [*args, "--config", str(config), "--out", str(tmp_path / "b"), "--threads", "2"]
    )
    assert isinstance(result.exception, ConfigError)
    assert "--threads 2 contradicts the config's num_threads = 1" in str(result.exception)
