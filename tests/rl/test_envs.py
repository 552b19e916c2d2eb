import io
import warnings

import dm_env
import gymnasium as gym
import numpy as np
import pytest
import torch

from seqpgm.errors import InputError, SeqpgmError
from seqpgm.rl.envs import env_state_support, get_env_state, make_env, set_env_state
from seqpgm.rl.envs.dmc import dmc_end_flags

# (obs_dim, obs dtype, action low, action high, act_dim) of the reference tasks
SPECS = {
    "HalfCheetah-v5": (17, np.float64, -1.0, 1.0, 6),
    "InvertedPendulum-v5": (4, np.float64, -3.0, 3.0, 1),
    "dmc:cartpole/balance": (5, np.float32, -1.0, 1.0, 1),
}


@pytest.fixture
def make():
    """make_env that closes every vector env (and its worker processes) after the test."""
    made = []

    def _make(*args, **kwargs):
        envs = make_env(*args, **kwargs)
        made.append(envs)
        return envs

    yield _make
    for envs in made:
        envs.close()


def _actions(envs, steps, seed=0, scale=2.0):
    """Unbounded Gaussian actions, as an agent samples them, shape (steps, num_envs, act_dim)."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(steps, *envs.action_space.shape)) * scale


def _rollout(envs, actions):
    """Everything the envs return over ``actions``, copied."""
    out = []
    for action in actions:
        obs, reward, terminated, truncated, infos = envs.step(action)
        final = None
        if "final_obs" in infos:
            mask = infos["_final_obs"]
            final = (mask.copy(), [np.array(infos["final_obs"][i]) for i in np.flatnonzero(mask)])
        out.append((obs.copy(), reward.copy(), terminated.copy(), truncated.copy(), final))
    return out


def _assert_bit_identical(first, second):
    assert len(first) == len(second)
    for t, (a, b) in enumerate(zip(first, second, strict=True)):
        for x, y in zip(a[:4], b[:4], strict=True):
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), f"step {t} differs"
        assert (a[4] is None) == (b[4] is None), f"step {t}: final_obs differs"
        if a[4] is not None:
            assert np.array_equal(a[4][0], b[4][0])
            for x, y in zip(a[4][1], b[4][1], strict=True):
                assert x.tobytes() == y.tobytes(), f"step {t}: final_obs differs"


def _n_ends(rollout):
    return sum(int(step[2].sum() + step[3].sum()) for step in rollout)


@pytest.mark.parametrize("env_id", list(SPECS))
def test_spaces_dtypes_and_bounds(make, env_id):
    obs_dim, dtype, low, high, act_dim = SPECS[env_id]
    envs = make(env_id, 0)
    assert isinstance(envs, gym.vector.SyncVectorEnv)
    assert envs.single_observation_space.shape == (obs_dim,)
    space = envs.single_action_space
    assert isinstance(space, gym.spaces.Box) and space.shape == (act_dim,)
    np.testing.assert_array_equal(space.low, low)
    np.testing.assert_array_equal(space.high, high)
    obs, _ = envs.reset()
    assert obs.shape == (1, obs_dim) and obs.dtype == dtype
    obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
    assert obs.shape == (1, obs_dim) and obs.dtype == dtype
    assert reward.shape == (1,) and np.isfinite(reward).all()
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_


@pytest.mark.parametrize("env_id", list(SPECS))
def test_seeding(make, env_id):
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        envs = make(env_id, seed)
        obs, _ = envs.reset()
        runs[name] = [obs, *_rollout(envs, _actions(envs, 10))]
    _assert_bit_identical(runs["a"][1:], runs["b"][1:])
    assert runs["a"][0].tobytes() == runs["b"][0].tobytes()
    assert not np.array_equal(runs["a"][0], runs["c"][0])


def test_sub_env_i_uses_seed_plus_i(make):
    pair = make("dmc:cartpole/balance", 7, 2, asynchronous=False)
    single = make("dmc:cartpole/balance", 8)
    obs_pair, _ = pair.reset()
    obs_single, _ = single.reset()
    assert obs_pair[1].tobytes() == obs_single[0].tobytes()
    assert not np.array_equal(obs_pair[0], obs_pair[1])
    # an explicit reset seed still wins
    obs_again, _ = pair.reset(seed=8)
    assert obs_again[0].tobytes() == obs_single[0].tobytes()


def test_sync_or_async(make):
    assert isinstance(make("InvertedPendulum-v5", 0, 2), gym.vector.AsyncVectorEnv)
    assert isinstance(
        make("InvertedPendulum-v5", 0, 2, asynchronous=False), gym.vector.SyncVectorEnv
    )
    assert isinstance(make("InvertedPendulum-v5", 0, asynchronous=True), gym.vector.AsyncVectorEnv)


@pytest.mark.parametrize("env_id", ["InvertedPendulum-v5", "dmc:cartpole/balance"])
def test_actions_are_clipped_to_the_bounds(make, env_id):
    clipped, at_bound = make(env_id, 1), make(env_id, 1)
    clipped.reset()
    at_bound.reset()
    high = clipped.single_action_space.high
    for sign in (1.0, -1.0, 1.0):
        a = clipped.step(sign * 1e6 * np.ones((1, high.size)))
        b = at_bound.step(sign * high[None, :])
        assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "dmc:cartpole/balance"])
def test_time_limit_is_truncation_with_same_step_autoreset(make, env_id):
    envs = make(env_id, 0, max_episode_steps=5)
    envs.reset()
    for t in range(1, 11):
        obs, _, terminated, truncated, infos = envs.step(np.zeros(envs.action_space.shape))
        assert not terminated[0]
        assert truncated[0] == (t % 5 == 0)
        if t % 5 == 0:
            assert infos["_final_obs"][0] and infos["_final_info"][0]
            final = infos["final_obs"][0]
            assert final.shape == obs[0].shape
            # the returned observation is already the next episode's first one
            assert not np.array_equal(final, obs[0])
        else:
            assert "final_obs" not in infos


def test_falling_pendulum_is_termination(make):
    envs = make("InvertedPendulum-v5", 0)
    envs.reset()
    for action in _actions(envs, 200, scale=3.0):
        obs, _, terminated, truncated, infos = envs.step(action)
        if terminated[0]:
            break
    assert terminated[0] and not truncated[0]
    assert infos["_final_obs"][0]
    assert abs(infos["final_obs"][0][1]) > 0.2  # the pole angle that ended the episode
    assert abs(obs[0][1]) <= 0.01  # the fresh episode starts upright


def test_dmc_end_flags():
    obs = np.zeros(2)
    assert dmc_end_flags(dm_env.transition(1.0, obs)) == (False, False)
    assert dmc_end_flags(dm_env.termination(1.0, obs)) == (True, False)
    assert dmc_end_flags(dm_env.truncation(1.0, obs)) == (False, True)


def _round_trip(make, env_id, num_envs, asynchronous, max_episode_steps, warmup, steps=150):
    """Step, save (through torch.save / weights_only load), step on; replay in a fresh env."""
    kwargs = {"asynchronous": asynchronous, "max_episode_steps": max_episode_steps}
    envs = make(env_id, 11, num_envs, **kwargs)
    obs, _ = envs.reset()
    for action in _actions(envs, warmup, seed=1):
        obs, *_ = envs.step(action)
    state = get_env_state(envs)
    assert state["obs"].numpy().tobytes() == obs.tobytes()
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=True)
    actions = _actions(envs, steps, seed=2)
    expected = _rollout(envs, actions)
    fresh = make(env_id, 11, num_envs, **kwargs)
    set_env_state(fresh, loaded)
    replayed = _rollout(fresh, actions)
    assert _n_ends(expected) >= 1
    _assert_bit_identical(expected, replayed)
    return state


@pytest.mark.parametrize(
    ("env_id", "num_envs", "asynchronous", "max_episode_steps", "warmup"),
    [
        ("HalfCheetah-v5", 1, False, 60, 30),
        # saved right after the reset, while gymnasium's env checker is still watching
        ("HalfCheetah-v5", 1, False, 60, 0),
        # Ant reads the stale pre-step body position: checks the derived mjData arrays
        ("Ant-v5", 1, False, 60, 30),
        ("InvertedPendulum-v5", 2, True, None, 30),
        # walker has contacts and dm_control's split mj_step2 / mj_step1 stepping
        ("dmc:walker/walk", 1, False, 60, 30),
        # reacher moves its target by editing the model at each reset
        ("dmc:reacher/easy", 2, True, 50, 30),
    ],
)
def test_state_round_trip_is_bit_identical(
    make, env_id, num_envs, asynchronous, max_episode_steps, warmup
):
    _round_trip(make, env_id, num_envs, asynchronous, max_episode_steps, warmup)


def test_state_round_trip_across_dmc_own_time_limit(make):
    # cartpole ends by its own 1000-step limit (a dm_env LAST with discount 1): the saved step
    # counter must put the end at the same step
    _round_trip(make, "dmc:cartpole/balance", 1, False, None, warmup=950)


def _leaves(value):
    if isinstance(value, dict):
        assert all(isinstance(key, str) for key in value)
        for item in value.values():
            yield from _leaves(item)
    elif isinstance(value, list):
        for item in value:
            yield from _leaves(item)
    else:
        yield value


def test_state_holds_only_tensors_and_plain_values(make):
    envs = make("dmc:cartpole/balance", 0, max_episode_steps=7)
    envs.reset()
    state = get_env_state(envs)
    kinds = {type(leaf) for leaf in _leaves(state)}
    assert kinds <= {torch.Tensor, int, float, str, bool}
    assert torch.Tensor in kinds


def test_state_of_envs_not_yet_reset(make):
    envs = make("HalfCheetah-v5", 5)
    state = get_env_state(envs)
    assert "obs" not in state
    fresh = make("HalfCheetah-v5", 5)
    set_env_state(fresh, state)
    assert envs.reset()[0].tobytes() == fresh.reset()[0].tobytes()


@pytest.mark.parametrize(
    ("env_id", "message"),
    [
        (42, "must be a str"),
        (None, "must be a str"),
        ("HalfCheetah-v9", "did you mean 'HalfCheetah-v5'"),
        ("halfcheetah-v5", "did you mean 'HalfCheetah-v5'"),
        ("NoSuchTaskAtAll-v0", "unknown gymnasium environment id"),
        ("nosuchmodule:Foo-v0", "which is not installed"),
        ("dmc:cartpole", "dmc:domain/task"),
        ("dmc:cartpol/balance", "unknown dm_control domain 'cartpol'.*valid domains: .*cartpole"),
        ("dmc:cartpole/balanse", r"valid tasks: balance, balance_sparse"),
        ("CartPole-v1", "Box action space"),
    ],
)
def test_bad_env_id(env_id, message):
    with pytest.raises(InputError, match=message):
        make_env(env_id, 0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"num_envs": 0}, "num_envs must be an int ≥ 1"),
        ({"num_envs": True}, "num_envs must be an int"),
        ({"num_envs": 2.0}, "num_envs must be an int"),
        ({"seed": -1}, "seed must be an int in"),
        ({"seed": "0"}, "seed must be an int in"),
        ({"seed": 2**32}, "seed must be an int in"),
        ({"max_episode_steps": 0}, "max_episode_steps must be an int ≥ 1"),
        ({"asynchronous": "yes"}, "asynchronous must be None, True or False"),
    ],
)
def test_bad_arguments(kwargs, message):
    args = {"env_id": "InvertedPendulum-v5", "seed": 0, **kwargs}
    with pytest.raises(SeqpgmError, match=message):
        make_env(**args)


def test_bad_states_are_refused_and_leave_envs_working(make):
    envs = make("InvertedPendulum-v5", 0, 2)
    envs.reset()
    state = get_env_state(envs)
    other = get_env_state(make("HalfCheetah-v5", 0, 2, asynchronous=False))
    bad_shape = get_env_state(envs)
    bad_shape["envs"][1]["sim"]["data"]["qpos"] = torch.zeros(5, dtype=torch.float64)
    bad_dtype = get_env_state(envs)
    bad_dtype["envs"][0]["sim"]["integration"] = bad_dtype["envs"][0]["sim"]["integration"].float()
    cases = [
        ("not a state", "must be a dict"),
        ({"format": 1}, "lacks"),
        ({**state, "format": 99}, "format"),
        (other, "env_id='HalfCheetah-v5'"),
        ({**state, "num_envs": 3}, "num_envs=3"),
        ({**state, "max_episode_steps": 9}, "max_episode_steps=9"),
        (bad_shape, r"sub-env 1: sim.data.qpos has shape \(5,\)"),
        (bad_dtype, "sub-env 0: sim.integration has shape .* dtype float32"),
        ({**state, "envs": [state["envs"][0], np.zeros(3)]}, "is a ndarray"),
    ]
    for bad, message in cases:
        with pytest.raises(InputError, match=message):
            set_env_state(envs, bad)
    # nothing was changed, and no async worker died
    expected = _rollout(envs, _actions(envs, 20))
    set_env_state(envs, state)
    _assert_bit_identical(expected, _rollout(envs, _actions(envs, 20)))


def test_envs_not_from_make_env_or_unsupported_are_refused(make):
    foreign = gym.vector.SyncVectorEnv([lambda: gym.make("InvertedPendulum-v5")])
    try:
        with pytest.raises(InputError, match=r"made by seqpgm\.rl\.envs\.make_env"):
            get_env_state(foreign)
    finally:
        foreign.close()
    with pytest.raises(InputError, match=r"made by seqpgm\.rl\.envs\.make_env"):
        set_env_state("envs", {})
    wrapped = gym.wrappers.vector.RecordEpisodeStatistics(make("InvertedPendulum-v5", 0))
    with pytest.raises(InputError, match="wrapped in RecordEpisodeStatistics"):
        get_env_state(wrapped)
    pendulum = make("Pendulum-v1", 0)
    with pytest.raises(InputError, match="not supported for 'Pendulum-v1'"):
        get_env_state(pendulum)


def test_env_state_support_says_which_envs_resume_exactly(make):
    assert env_state_support(make("InvertedPendulum-v5", 0)) is None
    assert env_state_support(make("dmc:cartpole/balance", 0)) is None
    note = env_state_support(make("Pendulum-v1", 0))
    assert note == "'Pendulum-v1': PendulumEnv is neither a gymnasium MuJoCo env nor a dmc: task"
    with pytest.raises(InputError, match="made by seqpgm"):
        env_state_support("not envs")


def test_async_workers_leave_sigint_to_the_main_process(make):
    """Ctrl-C reaches the whole process group: a worker must not die of it."""
    import os
    import signal

    envs = make("InvertedPendulum-v5", 0, 2)
    envs.reset(seed=0)
    for process in envs.processes:
        os.kill(process.pid, signal.SIGINT)
    envs.step(np.zeros((2, 1)))  # the workers still answer
    assert all(process.is_alive() for process in envs.processes)


def test_mujoco_warnings_become_python_warnings_shown_once(capfd):
    import mujoco

    from seqpgm.rl.envs import make as env_make

    route = env_make._route_mujoco_warnings.__wrapped__  # what the first make_env runs
    before = mujoco.get_mju_user_warning()  # dm_control, once imported, sets its own
    try:
        mujoco.set_mju_user_warning(None)  # MuJoCo's default: print every warning
        route()
        handler = mujoco.get_mju_user_warning()
        assert handler is env_make._warn_from_mujoco
        with pytest.warns(env_make.MujocoWarning, match="^MuJoCo: a deprecated attribute$"):
            handler("a deprecated attribute")
        with warnings.catch_warnings(record=True) as shown:
            warnings.simplefilter("default")  # Python's own: each message once per place
            for _ in range(3):  # one compile per env: the same message, shown once
                handler("printed once")
        assert [str(w.message) for w in shown] == ["MuJoCo: printed once"]
        captured = capfd.readouterr()
        assert "printed once" not in captured.out + captured.err

        def own(message):
            return None

        mujoco.set_mju_user_warning(own)  # a handler of the user's (or dm_control's) stays
        route()
        assert mujoco.get_mju_user_warning() is own
    finally:
        mujoco.set_mju_user_warning(before)
