"""The upstream codes' settings (docs/deviations.md): time_limit, value_target, log_prob.

Each test fails when its setting is ignored: the chain task (rewards 1, 2, 3, cut by its time
limit after 3 steps) makes the time-limit and return settings exact, and the log-probability
one is checked against log(p + 1e-5) computed by hand from the exact one.
"""

import math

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
