import numpy as np
import pytest
import torch

from seqpgm.errors import ConfigError, DataError, InputError
from seqpgm.rl.algos import PPO, SkillAction

ENV = "InvertedPendulum-v5"
SMALL = {"rollout_length": 128, "epochs": 2, "minibatch_size": 32}


@pytest.fixture(params=[PPO, SkillAction], ids=["ppo", "sa"])
def algo(request):
    return request.param


def test_learn_counts_steps_exactly(algo):
    agent = algo(ENV, seed=0, **SMALL).learn(300)
    assert agent.num_timesteps == 300
    assert agent.num_updates == 3  # 128 + 128 + 44
    agent.close()


def test_same_seed_same_parameters(algo):
    first = algo(ENV, seed=3, **SMALL).learn(256)
    second = algo(ENV, seed=3, **SMALL).learn(256)
    other = algo(ENV, seed=4, **SMALL).learn(256)
    for key, value in first.net.state_dict().items():
        assert torch.equal(value, second.net.state_dict()[key])
    assert any(
        not torch.equal(v, other.net.state_dict()[k]) for k, v in first.net.state_dict().items()
    )


def test_save_load_round_trip(algo, tmp_path):
    agent = algo(ENV, seed=0, **SMALL).learn(256)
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
    steps = torch.arange(1, 64)
    continued = batch["done"][:-1, 0] == 0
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
    assert steps.numel() == 63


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
    with pytest.raises(InputError, match="total_steps"):
        PPO(ENV, seed=0).learn(0)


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
