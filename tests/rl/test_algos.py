import time

import numpy as np
import pytest
import torch

from seqpgm.errors import ConfigError, DataError, InputError
from seqpgm.rl.algos import AHP, DAC, PPO, PPOC, OptionCritic, SkillAction, WideSkillAction

ENV = "InvertedPendulum-v5"
SMALL = {"rollout_length": 128, "epochs": 2, "minibatch_size": 32}
# Option-Critic's iteration (its logged update) is 32 A2C rollouts of 4 steps: 128 steps too
SMALL_OC = {"rollout_length": 4, "iteration_rollouts": 32}
ALL = [PPO, SkillAction, WideSkillAction, OptionCritic, PPOC, AHP, DAC]


def small(algo_cls):
    """Settings for quick runs whose iterations are 128 steps."""
    return SMALL_OC if algo_cls is OptionCritic else SMALL


@pytest.fixture(params=ALL, ids=[cls.algo_name for cls in ALL])
def algo(request):
    return request.param


def test_learn_counts_steps_exactly(algo):
    stats = []
    started = time.perf_counter()
    agent = algo(ENV, seed=0, **small(algo)).learn(300, callback=lambda _, s: stats.append(s))
    elapsed = time.perf_counter() - started
    assert agent.num_timesteps == 300
    assert agent.num_updates == 3  # 128 + 128 + 44
    assert [s["rollout_steps"] for s in stats] == [128, 128, 44]
    # the timings split each update's wall time into rollout and update
    spent = sum(s["rollout_seconds"] + s["update_seconds"] for s in stats)
    assert all(s["rollout_seconds"] > 0 and s["update_seconds"] > 0 for s in stats)
    assert spent <= elapsed
    for s in stats:
        assert s["rollout_seconds"] + s["update_seconds"] == pytest.approx(
            s["rollout_steps"] / s["steps_per_second"], rel=0.05
        )
    agent.close()


def test_same_seed_same_parameters(algo):
    first = algo(ENV, seed=3, **small(algo)).learn(256)
    second = algo(ENV, seed=3, **small(algo)).learn(256)
    other = algo(ENV, seed=4, **small(algo)).learn(256)
    for key, value in first.net.state_dict().items():
        assert torch.equal(value, second.net.state_dict()[key])
    assert any(
        not torch.equal(v, other.net.state_dict()[k]) for k, v in first.net.state_dict().items()
    )


def test_save_load_round_trip(algo, tmp_path):
    agent = algo(ENV, seed=0, **small(algo)).learn(256)
    path = agent.save(tmp_path / "agent.pt")
    state = torch.load(path, weights_only=True)
    assert set(state["model"]) == set(agent.net.state_dict())
    loaded = algo.load(path)
    assert loaded.num_timesteps == 256 and loaded.config == agent.config
    obs = np.zeros(agent.obs_dim)
    a1, _ = agent.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    assert a1.shape == (agent.action_dim,)
    low, high = agent.envs.single_action_space.low, agent.envs.single_action_space.high
    assert np.all(a1 >= low) and np.all(a1 <= high)


def test_load_refuses_the_wrong_class_and_bad_files(tmp_path):
    path = PPO(ENV, seed=0, **SMALL).save(tmp_path / "ppo.pt")
    with pytest.raises(DataError, match="holds a 'ppo' agent"):
        SkillAction.load(path)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match="cannot be read"):
        PPO.load(tmp_path / "junk.pt")
    with pytest.raises(DataError, match="does not exist"):
        PPO.load(tmp_path / "missing.pt")


def test_skill_action_predict_carries_the_skill():
    agent = SkillAction(ENV, seed=0, **SMALL)
    obs = np.zeros((3, agent.obs_dim))
    action, skill = agent.predict(obs)
    assert action.shape == (3, agent.action_dim) and skill.shape == (3,)
    assert set(skill.tolist()) <= set(range(4))
    _, skill2 = agent.predict(obs, state=skill, episode_start=np.array([True, False, False]))
    assert skill2.shape == (3,)
    with pytest.raises(InputError, match="values per row"):
        agent.predict(np.zeros(agent.obs_dim + 1))


def test_rollout_uses_stored_skills():
    """The update's skill log-probabilities are those of the stored o_t given the stored o_{t-1}."""
    agent = SkillAction(ENV, seed=0, **SMALL)
    agent._obs, _ = agent.envs.reset(seed=0)
    batch = agent._collect(64, None)
    assert batch["prev_skill"][0, 0] == agent.start_index  # episode start: the learned context
    continued = batch["done"][:-1, 0] == 0
    # a random policy drops the pendulum within ≈ 8 steps: both cases below are exercised
    assert continued.sum() >= 10 and (~continued).sum() >= 3
    assert torch.equal(batch["prev_skill"][1:, 0][continued], batch["skill"][:-1, 0][continued])
    assert torch.all(batch["prev_skill"][1:, 0][~continued] == agent.start_index)
    with torch.no_grad():
        log_probs = agent.net.skill_logits_of(batch["obs"][:, 0], batch["prev_skill"][:, 0])
        expected = log_probs.log_softmax(-1).gather(1, batch["skill"][:, 0, None])[:, 0]
        q = agent.net.q_all(batch["obs"][:, 0])
    torch.testing.assert_close(batch["skill_log_prob"][:, 0], expected)
    torch.testing.assert_close(
        batch["arrival_value"][:, 0],
        (log_probs.softmax(-1) * q).sum(-1),  # eq. 2.28
    )


def test_bad_configs_and_envs():
    with pytest.raises(ConfigError, match="unknown key"):
        PPO(ENV, seed=0, learning_rat=1e-3)
    with pytest.raises(ConfigError, match="positive integer"):
        PPO(ENV, seed=0, rollout_length=0)
    with pytest.raises(ConfigError, match="divisible"):
        SkillAction(ENV, seed=0, embed_dim=10, num_heads=3)
    with pytest.raises(InputError):
        PPO("CartPole-v1", seed=0)
    with pytest.raises(InputError):
        PPO("NoSuchEnv-v0", seed=0)
    with pytest.raises(InputError, match="total_timesteps"):
        PPO(ENV, seed=0).learn(0)
    with pytest.raises(InputError, match="total_timesteps"):
        PPO(ENV, seed=0).learn(True)


@pytest.mark.parametrize("algo_cls", [PPO, SkillAction], ids=["ppo", "sa"])
def test_return_rises_on_inverted_pendulum(algo_cls):
    """Learning test: InvertedPendulum-v5, 30 720 steps (≈ 15 s PPO / 30 s SA here).

    A random policy balances ≈ 8 steps; the mean of the last 20 training episodes must exceed
    150 (both reach ≈ 500 with seed 0).
    """
    agent = algo_cls(ENV, seed=0).learn(30_720)
    assert np.mean(agent.recent_returns) > 150
    assert len(agent.recent_returns) == 20


@pytest.mark.parametrize(
    "variant",
    [
        {"query": "two_token"},
        {"state_dependent_std": True},
        {"skill_entropy_coef": 0.01},
        {"num_heads": 2},
    ],
)
def test_author_code_variants_train(variant):
    agent = SkillAction(ENV, seed=0, **SMALL, **variant).learn(256)
    assert agent.num_timesteps == 256
    obs = torch.zeros(3, agent.obs_dim)
    logits = agent.net.skill_logits_of(obs, torch.tensor([0, 4, 2]))
    assert logits.shape == (3, 4) and torch.isfinite(logits).all()
    mean, std = agent.net.action_of(obs, torch.tensor([0, 1, 2]))
    assert mean.shape == (3, agent.action_dim) and torch.all(std > 0)


def test_two_token_first_step_uses_its_own_network():
    agent = SkillAction(ENV, seed=0, query="two_token", **SMALL)
    obs = torch.randn(2, agent.obs_dim)
    start = torch.full((2,), agent.start_index)
    torch.testing.assert_close(agent.net.skill_logits_of(obs, start), agent.net.first_step(obs))


def _parameters(agent):
    return {k: v.clone() for k, v in agent.net.state_dict().items()}


def _same(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


def test_learn_trains_again_and_resets_the_counter(algo):
    """As Stable-Baselines3: each learn(n) takes n steps; the counter restarts by default."""
    agent = algo(ENV, seed=0, **small(algo)).learn(256)
    first = _parameters(agent)
    agent.learn(256)
    assert agent.num_timesteps == 256 and agent.num_updates == 4
    assert not _same(first, _parameters(agent))
    agent.learn(100, reset_num_timesteps=False)
    assert agent.num_timesteps == 356 and agent.num_updates == 5
    agent.close()


def test_learn_without_reset_continues_bit_identically(algo):
    split = algo(ENV, seed=1, **small(algo)).learn(256)
    split.learn(128, reset_num_timesteps=False)
    whole = algo(ENV, seed=1, **small(algo)).learn(384)
    assert split.num_timesteps == whole.num_timesteps == 384
    assert _same(_parameters(split), _parameters(whole))
    assert torch.equal(split.generator.get_state(), whole.generator.get_state())
    assert split.recent_returns == whole.recent_returns
    for agent in (split, whole):
        agent.close()


def test_predict_does_not_touch_the_training_stream(algo):
    quiet = algo(ENV, seed=2, **small(algo)).learn(128)
    busy = algo(ENV, seed=2, **small(algo)).learn(128)
    obs = np.zeros((5, busy.obs_dim))
    samples = [busy.predict(obs)[0] for _ in range(3)]
    assert not np.array_equal(samples[0], samples[1])  # they are samples
    quiet.learn(128, reset_num_timesteps=False)
    busy.learn(128, reset_num_timesteps=False)
    assert _same(_parameters(quiet), _parameters(busy))
    assert torch.equal(quiet.generator.get_state(), busy.generator.get_state())
    # predict's own generator is seeded: the same agent state gives the same samples
    again = algo(ENV, seed=2, **small(algo)).learn(128)
    assert again.predict_generator.initial_seed() == 2 + 2**32
    np.testing.assert_array_equal(again.predict(obs)[0], samples[0])
    for agent in (quiet, busy, again):
        agent.close()


def _adam_moments(agent):
    state = agent.optimizer.state[agent._params.flat]
    return state["exp_avg"].clone(), state["exp_avg_sq"].clone()


@pytest.mark.parametrize(
    ("algo_cls", "analytic", "name", "rows"),
    [
        (PPO, None, "critic_body", None),
        (SkillAction, True, "skills", slice(0, 4)),
        (SkillAction, False, "skills", slice(0, 4)),
        (SkillAction, True, "critic_head.weight", None),
        (PPOC, True, "value_head", None),
        (DAC, True, "bodies", None),
    ],
    ids=[
        "ppo-autograd",
        "sa-hand-written",
        "sa-autograd",
        "sa-hand-written-head",
        "ppoc-hand-written",
        "dac-hand-written",
    ],
)
def test_frozen_parameters_and_their_adam_moments_do_not_move(algo_cls, analytic, name, rows):
    agent = algo_cls(ENV, seed=0, **SMALL)
    if analytic is not None:
        agent.analytic_gradients = analytic
    agent.learn(128)  # Adam moments exist and are non-zero everywhere
    index = agent._params.groups.get(name)
    if index is None:
        index = agent._params.resolve(name, "test")[name]
    before = agent._params.flat.detach().clone()
    moments = _adam_moments(agent)
    assert agent.freeze(name) is agent and agent.frozen == (name,)
    agent.learn(256, reset_num_timesteps=False)
    after = agent._params.flat.detach()
    assert torch.equal(after[index], before[index])
    for old, new in zip(moments, _adam_moments(agent), strict=True):
        assert torch.equal(new[index], old[index])
        assert not torch.equal(new, old)
    trainable = torch.ones_like(after, dtype=torch.bool)
    trainable[index] = False
    assert torch.equal(agent._params.trainable, trainable)
    for key, where in agent._params.groups.items():  # every other parameter trains
        if key in dict(agent.net.named_parameters()):
            free = where[trainable[where]]
            assert free.numel() == 0 or not torch.equal(after[free], before[free]), key
    if rows is not None:  # W_S is frozen, the start context still trains
        contexts = agent.net.contexts.detach()
        assert torch.equal(contexts[rows], before[index].reshape(contexts[rows].shape))
    agent.unfreeze()
    assert agent.frozen == ()
    agent.learn(128, reset_num_timesteps=False)
    assert not torch.equal(agent._params.flat.detach()[index], before[index])
    agent.close()


def test_frozen_from_the_start_stays_at_its_initial_values(tmp_path):
    agent = SkillAction(ENV, seed=0, **SMALL).freeze(["skills", "start_context"])
    initial = agent.net.contexts.detach().clone()
    agent.learn(256)
    assert torch.equal(agent.net.contexts.detach(), initial)
    exp_avg, exp_avg_sq = _adam_moments(agent)
    index = agent._params.groups["contexts"]
    assert not exp_avg[index].any() and not exp_avg_sq[index].any()
    loaded = SkillAction.load(agent.save(tmp_path / "frozen.pt"))
    assert loaded.frozen == ("skills", "start_context")
    assert torch.equal(loaded._params.trainable, agent._params.trainable)
    loaded.learn(128, reset_num_timesteps=False)
    assert torch.equal(loaded.net.contexts.detach(), initial)
    for a in (agent, loaded):
        a.close()


def test_freeze_names_are_checked_and_released_one_by_one():
    agent = SkillAction(ENV, seed=0, **SMALL)
    with pytest.raises(InputError, match=r"'skils' \(did you mean 'skills'\?\)"):
        agent.freeze("skils")
    with pytest.raises(InputError, match="critic_body"):
        agent.freeze(["nothing_like_it"])
    agent.freeze(["critic_body", "contexts"]).unfreeze("contexts")
    assert agent.frozen == ("critic_body",)
    frozen = ~agent._params.trainable
    expected = torch.cat(
        [agent._params.groups[k] for k in agent._params.groups if k.startswith("critic_body.")]
    )
    assert torch.equal(torch.nonzero(frozen).squeeze(1), expected)
    agent.close()


def test_clipping_norm_leaves_frozen_gradients_out():
    from seqpgm.rl.algos._params import FlatParameters

    net = torch.nn.Linear(2, 1)
    params = FlatParameters(net)
    optimizer = torch.optim.Adam([params.flat], lr=0.1)
    params.freeze("weight", "test")
    params.grads.copy_(torch.tensor([30.0, 40.0, 0.5]))  # weight (2), bias (1)
    weight = net.weight.detach().clone()
    norm = params.clip_and_step(optimizer, max_norm=0.25)
    assert norm == 0.5  # the bias alone
    assert torch.equal(net.weight.detach(), weight)
    assert params.grads.tolist() == [0.0, 0.0, pytest.approx(0.25 * 0.5 / (0.5 + 1e-6))]


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "seqpgm_test/Chain-v0"])
def test_tasks_without_exact_state_save_load_and_resume_with_fresh_episodes(env_id, tmp_path):
    import tests.rl.chain  # noqa: F401  (registers the test task)

    agent = SkillAction(env_id, seed=0, **SMALL)
    assert not agent.exact_env_state and "neither" in agent.env_state_note
    assert SkillAction.load(agent.save(tmp_path / "untrained.pt")).num_timesteps == 0
    agent.learn(200)
    path = agent.save(tmp_path / "agent.pt")
    state = torch.load(path, weights_only=True)
    assert state["envs"] is None and state["exact_env_state"] is False
    assert isinstance(state["reset_seed"], int)
    runs = []
    for _ in range(2):  # a restored agent continues the same way every time
        loaded = SkillAction.load(path)
        assert loaded.num_timesteps == 200 and loaded._obs is None
        np.testing.assert_array_equal(loaded.normalizer.mean, agent.normalizer.mean)
        loaded.learn(128, reset_num_timesteps=False)
        assert loaded.num_timesteps == 328
        runs.append(loaded)
    assert _same(_parameters(runs[0]), _parameters(runs[1]))
    assert not _same(_parameters(runs[0]), _parameters(agent))
    for a in (agent, *runs):
        a.close()


def test_exact_state_tasks_resume_bit_identically(algo, tmp_path):
    agent = algo(ENV, seed=4, **small(algo)).learn(200)
    assert agent.exact_env_state and agent.env_state_note is None
    loaded = algo.load(agent.save(tmp_path / "agent.pt"))
    for a in (agent, loaded):
        a.learn(156, reset_num_timesteps=False)
    assert _same(_parameters(agent), _parameters(loaded))
    assert agent.recent_returns == loaded.recent_returns
    for a in (agent, loaded):  # a new learn() starts new episodes alike, too
        a.learn(64)
    assert _same(_parameters(agent), _parameters(loaded))
    assert agent.recent_returns == loaded.recent_returns and agent.num_timesteps == 64
    for a in (agent, loaded):
        a.close()


def test_spaces_with_several_axes(algo):
    from tests.rl.chain import GRID

    agent = algo(GRID, seed=0, rollout_length=16, epochs=1, minibatch_size=16).learn(32)
    assert agent.num_timesteps == 32 and agent.recent_returns
    action, _ = agent.predict(np.ones((2, 3)))
    assert action.shape == (2, 2) and np.all(np.abs(action) <= 1)
    actions, _ = agent.predict(np.ones((4, 2, 3)))
    assert actions.shape == (4, 2, 2)
    flat, _ = agent.predict(np.ones((4, 6)), deterministic=True)
    np.testing.assert_array_equal(flat, agent.predict(np.ones((4, 2, 3)), deterministic=True)[0])
    with pytest.raises(InputError, match="6 values per row"):
        agent.predict(np.ones((3, 3)))
    agent.close()


def test_dac_defaults():
    from seqpgm.rl.algos import OnPolicyConfig

    assert OnPolicyConfig().to_dict() == {
        "learning_rate": 3e-4,
        "adam_eps": 1e-5,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "max_grad_norm": 0.5,
        "rollout_length": 2048,
        "epochs": 10,
        "minibatch_size": 64,
        "clip_range": 0.2,
        "value_coef": 0.5,
        "entropy_coef": 0.0,
        "obs_clip": 10.0,
        "hidden": [64, 64],
        "activation": "tanh",
        "num_threads": 1,
        "time_limit": "bootstrap",
        "value_target": "lambda_return",
    }


@pytest.mark.parametrize("algo_cls", [PPO, SkillAction], ids=["ppo", "sa"])
@pytest.mark.parametrize("value", ["sigmoid", "ReLU", 1, None])
def test_bad_activation_is_a_config_error(algo_cls, value):
    with pytest.raises(ConfigError, match="activation must be 'tanh' or 'relu'"):
        algo_cls.config_class.from_dict({"activation": value})


def test_activation_defaults_tanh_for_ppo_and_relu_for_the_thesis_sa():
    assert PPO.config_class().activation == "tanh"
    assert SkillAction.config_class().activation == "relu"  # thesis §3.5: ReLU FFNs


@pytest.mark.parametrize(
    ("algo_cls", "activation"), [(PPO, "relu"), (SkillAction, "tanh")], ids=["ppo", "sa"]
)
def test_the_rollout_acts_with_the_configured_activation(algo_cls, activation):
    """The numpy acting path of a rollout gives the modules' action for the other activation:
    mean + std·noise with the rollout's own action noise."""
    from tests.rl.chain import CHAIN

    agent = algo_cls(CHAIN, seed=0, rollout_length=6, epochs=1, minibatch_size=6,
                     activation=activation)  # fmt: skip
    kind = torch.nn.Tanh if activation == "tanh" else torch.nn.ReLU
    with torch.no_grad():  # hidden layers that matter: the activation shows in the means
        for p in agent.net.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
    replay = torch.Generator()
    replay.set_state(agent.generator.get_state())
    try:
        assert isinstance(agent.net.critic_body[1], kind)
        agent._start_episodes()
        batch = agent._collect(6, None)
        from seqpgm.rl.algos._noise import RolloutNoise

        normal = RolloutNoise(agent._noise_streams(), 6, 1, replay).arrays["action"][:, 0]
        obs = batch["obs"][:, 0]
        with torch.no_grad():
            if algo_cls is PPO:
                mean, std = agent.net.policy(obs)
            else:
                mean, std = agent.net.action_of(obs, batch["skill"][:, 0])
        expected = mean + std * torch.from_numpy(normal)
        torch.testing.assert_close(batch["action"][:, 0], expected, rtol=1e-5, atol=1e-5)
    finally:
        agent.close()
