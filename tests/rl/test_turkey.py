"""The turkey task of thesis §3.4.1 and the evidence for wide value functions."""

import itertools
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from seqpgm.errors import InputError
from seqpgm.rl.envs import TURKEY_CONTINUOUS_ID, TURKEY_ID, make_env
from seqpgm.rl.envs.turkey import (
    COOKED,
    RAW,
    ROAST,
    STUFF,
    TurkeyEnv,
    best_memoryless_policy,
    memoryless_return,
    optimal_return,
)
from seqpgm.rl.tabular import TabularQLearning

RAW_OBS, COOKED_OBS = np.eye(2, dtype=np.float32)[[RAW, COOKED]]
# The continuous task's encoding of each discrete action, both sides of the threshold at 0.
BOX_ACTIONS = {STUFF: (-1.0, -1e-6), ROAST: (0.0, 1.0)}


def _run(env, actions):
    """Steps of one episode from reset: (obs, reward, terminated, truncated, stuffed) each."""
    env.reset(seed=0)
    steps = []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        steps.append((obs.tolist(), reward, terminated, truncated, info["stuffed"]))
    return steps


# Every episode of the default task (max_steps 2): the roast ends it, so does the second step.
EPISODES = {
    (ROAST,): [(COOKED_OBS, -10.0, True, False, False)],
    (STUFF, ROAST): [(RAW_OBS, 0.0, False, False, True), (COOKED_OBS, 10.0, True, False, True)],
    (STUFF, STUFF): [(RAW_OBS, 0.0, False, False, True), (RAW_OBS, 0.0, True, False, True)],
}


@pytest.mark.parametrize("actions", list(EPISODES), ids=lambda a: "-".join(map(str, a)))
@pytest.mark.parametrize("env_id", [TURKEY_ID, TURKEY_CONTINUOUS_ID])
def test_every_episode_of_the_task_has_the_thesis_rewards(env_id, actions):
    env = gym.make(env_id)
    expected = [(obs.tolist(), *rest) for obs, *rest in EPISODES[actions]]
    if env_id == TURKEY_ID:
        assert _run(env, actions) == expected
    else:
        for encoding in itertools.product(*(BOX_ACTIONS[a] for a in actions)):
            box_actions = [np.array([a], np.float32) for a in encoding]
            assert _run(env, box_actions) == expected


def test_reset_shows_a_raw_unstuffed_turkey_whatever_came_before():
    env = TurkeyEnv()
    for actions in EPISODES:
        _run(env, actions)
        obs, info = env.reset()
        assert obs.tolist() == RAW_OBS.tolist() and obs.dtype == np.float32
        assert info == {"stuffed": False, "steps": 0}


def test_a_longer_episode_keeps_the_turkey_stuffed_until_it_is_roasted_or_time_is_up():
    env = TurkeyEnv(max_steps=3)
    assert _run(env, [STUFF, STUFF, ROAST])[-1] == (COOKED_OBS.tolist(), 10.0, True, False, True)
    assert [step[2] for step in _run(env, [STUFF, STUFF, STUFF])] == [False, False, True]
    assert _run(TurkeyEnv(max_steps=1), [STUFF]) == [(RAW_OBS.tolist(), 0.0, True, False, True)]


@pytest.mark.parametrize("env_id", [TURKEY_ID, TURKEY_CONTINUOUS_ID])
def test_gymnasium_env_checker_passes_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(env_id).unwrapped)


def test_seeding_makes_resets_and_sampled_actions_repeat():
    runs = []
    for _ in range(2):
        env = gym.make(TURKEY_CONTINUOUS_ID)
        env.reset(seed=3)
        env.action_space.seed(3)
        actions = [env.action_space.sample() for _ in range(4)]
        runs.append((actions, [env.np_random.random() for _ in range(3)]))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]


@pytest.mark.parametrize("action", [2, -1, 1.0, "roast", True, np.array([1]), None])
def test_an_invalid_discrete_action_raises_a_clear_error(action):
    env = TurkeyEnv()
    env.reset()
    with pytest.raises(InputError, match=r"0 \(stuff\) or 1 \(roast\)"):
        env.step(action)


@pytest.mark.parametrize(
    "action", [np.array([np.nan]), np.zeros(2), np.float32(0.5), "roast", [[1.0], [2.0, 3.0]]]
)
def test_an_invalid_continuous_action_raises_a_clear_error(action):
    env = TurkeyEnv(continuous=True)
    env.reset()
    with pytest.raises(InputError, match=r"shape \(1,\)"):
        env.step(action)


def test_stepping_before_reset_or_after_the_end_raises():
    env = TurkeyEnv()
    with pytest.raises(InputError, match="call reset"):
        env.step(STUFF)
    env.reset()
    env.step(ROAST)
    with pytest.raises(InputError, match="call reset"):
        env.step(STUFF)


@pytest.mark.parametrize("kwargs", [{"max_steps": 0}, {"max_steps": 2.0}, {"continuous": 1}])
def test_bad_constructor_arguments_raise(kwargs):
    with pytest.raises(InputError):
        TurkeyEnv(**kwargs)


def test_the_stack_rejects_discrete_actions_and_names_the_box_variant():
    with pytest.raises(InputError, match="TurkeyContinuous-v0"):
        make_env(TURKEY_ID, seed=0)


def test_make_env_steps_the_continuous_variant_and_autoresets_after_the_roast():
    envs = make_env(TURKEY_CONTINUOUS_ID, seed=0, num_envs=2, asynchronous=False)
    try:
        obs, _ = envs.reset()
        assert obs.tolist() == [RAW_OBS.tolist()] * 2
        # sub-env 0 stuffs then roasts, sub-env 1 roasts at once; unbounded values are clipped
        _, reward, terminated, _, infos = envs.step(np.array([[-3.0], [0.2]]))
        assert reward.tolist() == [0.0, -10.0] and terminated.tolist() == [False, True]
        assert infos["final_obs"][1].tolist() == COOKED_OBS.tolist()
        obs, reward, terminated, _, _ = envs.step(np.array([[5.0], [-1.0]]))
        assert reward.tolist() == [10.0, 0.0] and terminated.tolist() == [True, False]
        assert obs.tolist() == [RAW_OBS.tolist()] * 2
    finally:
        envs.close()


def test_ppo_trains_on_the_continuous_variant():
    from seqpgm.rl import PPO

    agent = PPO(TURKEY_CONTINUOUS_ID, seed=0, rollout_length=32, epochs=1, minibatch_size=16)
    try:
        agent.learn(64)
        assert agent.num_timesteps == 64
    finally:
        agent.close()


# -------------------------------------------------------------------------------------------
# Analytic yardsticks
# -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("stuff_probability", "max_steps", "gamma"), [(0.5, 2, 1.0), (0.75, 2, 0.9), (0.8, 4, 1.0)]
)
def test_memoryless_return_matches_the_mean_return_of_that_policy(
    stuff_probability, max_steps, gamma
):
    episodes = 20_000
    env = TurkeyEnv(max_steps=max_steps)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    returns = np.zeros(episodes)
    for episode in range(episodes):
        env.reset()
        terminated, discount = False, 1.0
        while not terminated:
            action = STUFF if rng.random() < stuff_probability else ROAST
            _, reward, terminated, _, _ = env.step(action)
            returns[episode] += discount * reward
            discount *= gamma
    expected = memoryless_return(stuff_probability, max_steps, gamma)
    standard_error = returns.std(ddof=1) / np.sqrt(episodes)
    assert abs(returns.mean() - expected) < 4 * standard_error


@pytest.mark.parametrize(("max_steps", "gamma"), [(1, 1.0), (2, 1.0), (2, 0.5), (4, 1.0), (6, 0.9)])
def test_best_memoryless_policy_beats_every_memoryless_policy_on_a_grid(max_steps, gamma):
    probability, value = best_memoryless_policy(max_steps, gamma)
    assert value == memoryless_return(probability, max_steps, gamma)
    grid = np.linspace(0.0, 1.0, 1001)
    assert value >= max(memoryless_return(p, max_steps, gamma) for p in grid)


def test_in_the_default_task_no_memoryless_policy_gains_and_memory_gains_ten():
    assert best_memoryless_policy() == (1.0, 0.0)  # never roast
    assert memoryless_return(0.5) == -2.5  # the thesis' "random cook"
    assert optimal_return() == 10.0 and optimal_return(2, 0.9) == 9.0
    assert optimal_return(max_steps=1) == 0.0


@pytest.mark.parametrize(
    "call",
    [
        lambda: memoryless_return(1.5),
        lambda: memoryless_return(0.5, max_steps=0),
        lambda: optimal_return(gamma=1.1),
        lambda: best_memoryless_policy(gamma=True),
    ],
)
def test_analysis_arguments_are_checked(call):
    with pytest.raises(InputError):
        call()


# -------------------------------------------------------------------------------------------
# The thesis' point: Q[s, a, a_{t−1}] solves the task, Q[s, a] cannot
# -------------------------------------------------------------------------------------------

SEEDS = range(5)
TRAIN_EPISODES = 2000
EVAL_EPISODES = 1000


def _greedy_returns(wide, seed):
    learner = TabularQLearning(gym.make(TURKEY_ID), wide=wide, seed=seed).learn(TRAIN_EPISODES)
    return learner.evaluate(EVAL_EPISODES, seed=seed)


def test_the_wide_learner_always_stuffs_before_it_roasts():
    for seed in SEEDS:
        returns = _greedy_returns(wide=True, seed=seed)
        assert np.all(returns == optimal_return()), seed


def test_the_narrow_learner_does_no_better_than_the_best_memoryless_policy():
    _, best_memoryless = best_memoryless_policy()
    means = [_greedy_returns(wide=False, seed=seed).mean() for seed in SEEDS]
    assert max(means) <= best_memoryless < optimal_return()


def test_the_wide_table_tells_the_stuffed_turkey_from_the_unstuffed_one():
    # With α = 1 Q-learning on a deterministic task holds the exact values once every pair
    # has been backed up; here they are Q[s, a, a_{t−1}] of the optimal policy.
    learner = TabularQLearning(TURKEY_ID, wide=True, learning_rate=1.0, seed=0).learn(500)
    at_start = learner.q_table[RAW, learner.start_context]
    after_stuffing = learner.q_table[RAW, STUFF]
    assert at_start.tolist() == [10.0, -10.0]  # unstuffed: stuffing leads to the +10 roast
    assert after_stuffing.tolist() == [0.0, 10.0]  # stuffed: roast now, or time runs out


# -------------------------------------------------------------------------------------------
# The tabular learner
# -------------------------------------------------------------------------------------------


def test_the_learner_repeats_exactly_for_a_seed_and_differs_for_another():
    def run(seed):
        learner = TabularQLearning(TURKEY_ID, wide=False, seed=seed).learn(300)
        return learner.q_table, learner.evaluate(50, seed=1)

    (q0, returns0), (q0_again, returns0_again), (q1, _) = run(0), run(0), run(1)
    np.testing.assert_array_equal(q0, q0_again)
    np.testing.assert_array_equal(returns0, returns0_again)
    assert not np.array_equal(q0, q1)


def test_an_untrained_learner_breaks_ties_at_random_and_cooks_at_random():
    learner = TabularQLearning(TURKEY_ID, wide=False, seed=0)
    returns = learner.evaluate(4000, seed=0)
    # uniform choices at a raw turkey: the memoryless policy with p = 1/2
    standard_error = returns.std(ddof=1) / np.sqrt(returns.size)
    assert abs(returns.mean() - memoryless_return(0.5)) < 4 * standard_error


def test_predict_follows_the_previous_action():
    learner = TabularQLearning(TURKEY_ID, wide=True, seed=0).learn(TRAIN_EPISODES)
    action, state = learner.predict(RAW_OBS)
    assert (action, state) == (STUFF, STUFF)
    assert learner.predict(RAW_OBS, state) == (ROAST, ROAST)
    with pytest.raises(InputError, match="state must be None"):
        learner.predict(RAW_OBS, 2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"env": TURKEY_CONTINUOUS_ID}, "Discrete action space"),
        ({"env": "CartPole-v1"}, "one-hot"),
        ({"learning_rate": 0.0}, "learning_rate"),
        ({"epsilon": -0.1}, "epsilon"),
        ({"gamma": 2.0}, "gamma"),
        ({"seed": -1}, "seed"),
        ({"wide": "yes"}, "wide"),
    ],
)
def test_the_learner_checks_its_arguments(kwargs, match):
    kwargs = {"env": TURKEY_ID, **kwargs}
    with pytest.raises(InputError, match=match):
        TabularQLearning(**kwargs)


def test_the_learner_checks_episode_counts_and_observations():
    learner = TabularQLearning(TURKEY_ID)
    with pytest.raises(InputError, match="episodes"):
        learner.learn(0)
    with pytest.raises(InputError, match="one-hot"):
        learner.predict(np.array([0.5, 0.5], np.float32))


# Each in a fresh interpreter: registration happens at import, once per process.
REGISTRATION_SCRIPTS = {
    "import seqpgm.rl, then gymnasium": (
        "import seqpgm.rl\nimport gymnasium as gym\n"
        "assert 'torch' not in sys.modules  # registering loads neither torch nor the env module\n"
        "assert 'seqpgm.rl.envs.turkey' not in sys.modules\n"
        "env = gym.make('seqpgm/Turkey-v0')"
    ),
    "gymnasium, then import seqpgm.rl": (
        "import gymnasium as gym\nimport seqpgm.rl\nenv = gym.make('seqpgm/Turkey-v0')"
    ),
    "gym.register_envs(seqpgm.rl)": (
        "import gymnasium as gym\nimport seqpgm.rl\ngym.register_envs(seqpgm.rl)\n"
        "env = gym.make('seqpgm/TurkeyContinuous-v0')"
    ),
    "module:id, no import": (
        "import gymnasium as gym\nenv = gym.make('seqpgm.rl.envs:seqpgm/Turkey-v0')\n"
        "assert 'seqpgm.rl' in sys.modules"
    ),
}


@pytest.mark.parametrize("script", REGISTRATION_SCRIPTS.values(), ids=REGISTRATION_SCRIPTS)
def test_gym_make_finds_the_turkey_ids(script):
    check = (
        "\nobs, _ = env.reset(seed=0)\nenv.step(env.action_space.sample())\n"
        "print(type(env.unwrapped).__name__, env.spec.id)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", f"import sys\n{script}{check}"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[0] == "TurkeyEnv"


def test_registering_twice_changes_nothing():
    from seqpgm.rl._gym_ids import register_ids

    before = gym.spec(TURKEY_ID)
    register_ids(gym)
    assert gym.spec(TURKEY_ID) is before
