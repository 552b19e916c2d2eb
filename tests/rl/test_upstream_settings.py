"""The upstream codes' settings (docs/deviations.md): time_limit, value_target, log_prob.

Each test fails when its setting is ignored: the chain task (rewards 1, 2, 3, cut by its time
limit after 3 steps) makes the time-limit and return settings exact, and the log-probability
one is checked against log(p + 1e-5) computed by hand from the exact one.
"""

import math
import re

import numpy as np
import pytest
import torch

from seqpgm.errors import ConfigError
from seqpgm.rl.algos import ALGORITHMS
from tests.rl.chain import CHAIN

GAMMA = 0.5
ALGOS = ["ppo", "sa", "wsa", "oc", "ppoc", "ahp", "dac"]
PPO_FAMILY = ["ppo", "sa", "wsa", "ppoc", "ahp", "dac"]
DENSITY_ALGOS = {"ppoc": "log_prob", "ahp": "log_prob", "dac": "low_log_prob"}


def _agent(algo, **hparams):
    tiny = {"rollout_length": 6, "gamma": GAMMA}
    if algo != "oc":
        tiny.update(epochs=1, minibatch_size=6)
    agent = ALGORITHMS[algo](CHAIN, seed=0, **tiny, **hparams)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # away from the near-zero output layers: every value is non-zero
        for p in agent.net.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=g))
    if algo == "oc":  # OC bootstraps from its target network: the same spread weights
        agent.target_net.load_state_dict(agent.net.state_dict())
        agent._target_sampler = None
    agent._start_episodes()
    return agent


@pytest.mark.parametrize("algo", ALGOS)
def test_terminal_time_limit_gives_a_truncated_step_no_bootstrap(algo):
    rewards = {}
    for time_limit in ("bootstrap", "terminal"):
        agent = _agent(algo, time_limit=time_limit)
        batch = agent._collect(6, None)
        assert batch["done"][:, 0].tolist() == [0, 0, 1, 0, 0, 1]
        rewards[time_limit] = batch["reward"][:, 0].tolist()
        agent.close()
    # "terminal": the task's rewards exactly, as at a termination
    assert rewards["terminal"] == [1.0, 2.0, 3.0, 1.0, 2.0, 3.0]
    # "bootstrap": γ·V(final observation) added where the time limit cut the episode
    bootstrapped = rewards["bootstrap"]
    assert [bootstrapped[i] for i in (0, 1, 3, 4)] == [1.0, 2.0, 1.0, 2.0]
    assert abs(bootstrapped[2] - 3.0) > 1e-3 and abs(bootstrapped[5] - 3.0) > 1e-3


def _critic_targets(agent, batch):
    """The critic targets each ``_train_epochs`` call of the update receives (one per MDP
    for DAC), as (T,) lists of the single env."""
    seen = []

    def capture(flat, minibatch_loss, stat_names, epochs=None):
        if "floats" in flat:  # SA packs its fields: the action return is the last column
            seen.append(flat["floats"][:, -1].tolist())
        else:
            seen.append(flat["return"].tolist())
        return dict.fromkeys(stat_names, 0.0)

    agent._train_epochs = capture
    agent._update(batch)
    return seen


@pytest.mark.parametrize("algo", PPO_FAMILY)
def test_discounted_return_targets_are_the_discounted_task_returns(algo):
    """With no bootstrap at the cuts and the rollout ending at one, the discounted returns are
    known: 1 + 2γ + 3γ², 2 + 3γ, 3 in each episode, whatever the critic says."""
    agent = _agent(algo, time_limit="terminal", value_target="discounted_return")
    targets = _critic_targets(agent, agent._collect(6, None))
    episode = [1 + 2 * GAMMA + 3 * GAMMA**2, 2 + 3 * GAMMA, 3.0]
    assert len(targets) == (2 if algo == "dac" else 1)  # DAC: both MDPs' critics
    for target in targets:
        np.testing.assert_allclose(target, episode * 2, rtol=1e-6)
    agent.close()


@pytest.mark.parametrize("algo", PPO_FAMILY)
def test_lambda_return_targets_are_advantage_plus_value(algo):
    """The default differs from the discounted return (it reads the critic's values), so the
    test above fails where value_target is ignored."""
    agent = _agent(algo, time_limit="terminal")
    targets = _critic_targets(agent, agent._collect(6, None))
    episode = [1 + 2 * GAMMA + 3 * GAMMA**2, 2 + 3 * GAMMA, 3.0]
    for target in targets:
        assert not np.allclose(target, episode * 2, rtol=1e-3)
    agent.close()


@pytest.mark.parametrize("algo", sorted(DENSITY_ALGOS))
def test_density_log_prob_is_log_of_density_plus_1e_5(algo):
    """Two agents of one seed collect the same rollout; the density one stores, for PPO's
    ratio, log(p + 1e-5) of the exact one's log-density log p."""
    field = DENSITY_ALGOS[algo]
    stored = {}
    for log_prob in ("exact", "density_plus_1e-5"):
        agent = _agent(algo, log_prob=log_prob)
        stored[log_prob] = agent._collect(6, None)[field][:, 0].double().numpy()
        agent.close()
    exact = stored["exact"]
    expected = np.log(np.exp(exact) + 1e-5)
    np.testing.assert_allclose(stored["density_plus_1e-5"], expected, rtol=1e-5)
    assert not np.allclose(stored["density_plus_1e-5"], exact, rtol=1e-6)


def test_density_log_prob_matters_with_many_action_dimensions():
    """The scale p/(p + 1e-5) of the ratio's gradient at a unit Gaussian's typical draw
    (log p = E[log p]): 0.95 with 6 action dimensions, 3e-6 with 17 (why DAC's baselines
    barely learn on HumanoidStandup, docs/deviations.md)."""
    from seqpgm.rl.losses import density_log_prob_slope

    def slope(dims):
        log_p = torch.tensor(-dims * (0.5 * math.log(2 * math.pi) + 0.5))  # E[log N(x; 0, 1)]
        return float(density_log_prob_slope(log_p))

    assert slope(6) > 0.9 and slope(17) < 1e-3


@pytest.mark.parametrize(
    ("algo", "key", "value", "message"),
    [
        ("ppo", "time_limit", "truncate", "time_limit must be 'bootstrap' or 'terminal'"),
        ("oc", "time_limit", None, "time_limit must be 'bootstrap' or 'terminal'"),
        ("sa", "value_target", "td", "value_target must be 'lambda_return' or 'discounted"),
        ("dac", "log_prob", "density", "log_prob must be 'exact' or 'density_plus_1e-5'"),
        ("oc", "value_target", "lambda_return", "oc regresses Q_O on the n-step"),
        ("oc", "log_prob", "density_plus_1e-5", "oc has no PPO ratio"),
    ],
)
def test_unknown_values_are_refused(algo, key, value, message):
    with pytest.raises(ConfigError, match=message):
        ALGORITHMS[algo].config_class.from_dict({key: value})


@pytest.mark.parametrize("algo", ["ppo", "sa"])
def test_log_prob_is_no_setting_of_algorithms_without_it(algo):
    with pytest.raises(ConfigError, match="log_prob"):
        ALGORITHMS[algo].config_class.from_dict({"log_prob": "exact"})


def test_a_preset_fills_what_the_run_does_not_set_and_is_recorded(tmp_path):
    import json

    from seqpgm.rl.training import train

    run = tmp_path / "run"
    train(
        algo="sa",
        env="HalfCheetah-v5",
        steps=64,
        out=run,
        hparams={"rollout_length": 32, "epochs": 1, "minibatch_size": 32, "query": "thesis"},
        progress=False,
        echo=lambda _: None,
        preset="author",
    )
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == "author" and config["num_envs"] == 4  # the author's count
    hparams = config["hparams"]
    assert hparams["skill_entropy_coef"] == 0.01 and hparams["state_dependent_std"] is True
    assert hparams["time_limit"] == "terminal"
    assert hparams["query"] == "thesis"  # the run's own setting wins over the preset's
    # a resume keeps it; another preset is refused, naming both
    with pytest.raises(Exception, match=r"preset = 'author'.*'upstream'"):
        train(out=run, resume=True, preset="upstream", progress=False, echo=lambda _: None)


@pytest.mark.parametrize(
    ("name", "algo", "message"),
    [
        ("upstream", "sa", "preset 'upstream' is for ppo, oc, ppoc, ahp, dac, not 'sa'"),
        ("author", "dac", "preset 'author' is for sa, not 'dac'"),
        ("fast", "sa", "preset must be one of author, upstream, got 'fast'"),
    ],
)
def test_a_preset_for_another_algorithm_or_unknown_is_refused(name, algo, message):
    from seqpgm.rl.presets import preset_settings

    with pytest.raises(ConfigError, match=re.escape(message)):
        preset_settings(name, algo, "Swimmer-v5")


def test_upstream_gives_each_baseline_what_it_has():
    from seqpgm.rl.presets import preset_settings

    for algo in ["ppo", "oc", "ppoc", "ahp", "dac"]:
        hparams, num_envs = preset_settings("upstream", algo, "HumanoidStandup-v5")
        ALGORITHMS[algo].config_class.from_dict(hparams)  # every setting is the algorithm's
        assert hparams["time_limit"] == "terminal" and num_envs == 1
        assert ("log_prob" in hparams) == (algo in DENSITY_ALGOS)


def test_sweep_entries_name_presets_and_seeds_by_entry(tmp_path):
    from seqpgm.sweep.rl import plan_rl_sweep

    config = tmp_path / "grid.toml"
    config.write_text(
        '[grid]\nenvs = ["HalfCheetah-v5"]\nalgos = ["sa", "sa+author", "dac+upstream"]\n'
        "seeds = [0]\nsteps = 1000\n[seeds_by_algo]\nsa = [0, 1]\n"
        '[hparams."sa+author"]\nrollout_length = 64\n'
    )
    plan = plan_rl_sweep(config, tmp_path / "out")
    runs = {run.name: run.arguments for run in plan.runs}
    assert list(runs) == [
        "HalfCheetah-v5_sa_s0",
        "HalfCheetah-v5_sa+author_s0",
        "HalfCheetah-v5_dac+upstream_s0",
        "HalfCheetah-v5_sa_s1",
    ]
    author = runs["HalfCheetah-v5_sa+author_s0"]
    assert (author["algo"], author["preset"], author["num_envs"]) == ("sa", "author", 4)
    assert author["hparams"]["rollout_length"] == 64 and author["hparams"]["query"] == "two_token"
    assert runs["HalfCheetah-v5_dac+upstream_s0"]["hparams"]["log_prob"] == "density_plus_1e-5"
    assert runs["HalfCheetah-v5_sa_s0"]["preset"] is None
    config.write_text(config.read_text().replace('"dac+upstream"', '"sa+upstream"'))
    with pytest.raises(ConfigError, match="'sa\\+upstream': preset 'upstream' is for"):
        plan_rl_sweep(config, tmp_path / "out")


def test_tables_label_a_preset_run_algo_plus_preset(tmp_path):
    import json

    from seqpgm.rl.analysis._runs import load_runs
    from seqpgm.rl.training import PROGRESS_COLUMNS

    for name, preset in (("a", None), ("b", "author")):
        run = tmp_path / name
        run.mkdir()
        config = {"algo": "sa", "env": "Swimmer-v5", "seed": 0, "steps": 10, "hparams": {}}
        if preset:
            config["preset"] = preset
        (run / "config.json").write_text(json.dumps(config))
        (run / "progress.csv").write_text(",".join(PROGRESS_COLUMNS) + "\n")
    assert [r.label for r in load_runs([tmp_path / "a", tmp_path / "b"])] == ["sa", "sa+author"]
    labelled = load_runs([tmp_path / "a", tmp_path / "b"], ["preset"])
    assert [r.label for r in labelled] == ["sa [preset=none]", "sa+author [preset=author]"]
