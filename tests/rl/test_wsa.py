"""Wide Skill-Action (thesis §3.4.2): the critic Q_O[s_t, ô_t, ô_{t−1}] and where SA uses it."""

import numpy as np
import pytest
import torch

from seqpgm.errors import ConfigError
from seqpgm.rl.algos import SkillAction, WideSkillAction
from seqpgm.rl.algos.sa import skill_action_advantages
from seqpgm.rl.nets import SkillActionNet

ENV = "InvertedPendulum-v5"
SMALL = {"rollout_length": 128, "epochs": 2, "minibatch_size": 32}


def _wide_net(seed: int = 0) -> SkillActionNet:
    torch.manual_seed(seed)
    net = SkillActionNet(5, 2, num_skills=3, embed_dim=8, wide_critic=True)
    with torch.no_grad():  # a critic head far from its 1e-3 start, so that inputs show
        net.critic_head.weight.normal_()
        net.contexts.normal_()
    return net


def _by_hand(net: SkillActionNet, obs, skill, prev) -> torch.Tensor:
    """The wide critic on concat[s, ô_t, ô_{t−1}], layer by layer."""
    x = torch.cat([obs, net.contexts[skill], net.contexts[prev]], -1)
    return net.critic_head(net.critic_body(x)).squeeze(-1)


def test_the_wide_critic_reads_the_previous_skill_context():
    net = _wide_net()
    obs, skill = torch.randn(6, 5), torch.tensor([0, 1, 2, 0, 1, 2])
    with torch.no_grad():
        by_prev = [net.q_of(obs, skill, torch.full((6,), p)) for p in range(4)]  # 3 = start
        for p, q in enumerate(by_prev):
            torch.testing.assert_close(q, _by_hand(net, obs, skill, torch.full((6,), p)))
    # every previous skill (the start context too) gives its own value
    for a in range(4):
        for b in range(a + 1, 4):
            assert (by_prev[a] - by_prev[b]).abs().min() > 1e-4
    assert net.critic_body[0].in_features == 5 + 2 * 8


def test_the_narrow_critic_ignores_the_previous_skill():
    torch.manual_seed(0)
    net = SkillActionNet(5, 2, num_skills=3, embed_dim=8)
    obs, skill = torch.randn(4, 5), torch.tensor([0, 1, 2, 1])
    with torch.no_grad():
        q = net.q_of(obs, skill)
        assert torch.equal(q, net.q_of(obs, skill, torch.tensor([3, 0, 1, 2])))
    assert net.critic_body[0].in_features == 5 + 8


def test_wide_q_all_and_arrival_value():
    net = _wide_net(1)
    obs, prev = torch.randn(5, 5), torch.tensor([3, 0, 1, 2, 0])
    with torch.no_grad():
        q_all = net.q_all(obs, prev)
        for skill in range(3):
            expected = _by_hand(net, obs, torch.full((5,), skill), prev)
            torch.testing.assert_close(q_all[:, skill], expected)
        probs = net.skill_logits_of(obs, prev).softmax(-1)
        torch.testing.assert_close(net.arrival_value(obs, prev), (probs * q_all).sum(-1))
        _, _, q = net.action_and_q(obs, torch.tensor([2, 1, 0, 0, 1]), prev)
        torch.testing.assert_close(q, q_all[torch.arange(5), torch.tensor([2, 1, 0, 0, 1])])


def test_the_wide_critic_refuses_to_guess_the_previous_skill():
    net = _wide_net()
    with pytest.raises(ValueError, match="previous skills"):
        net.q_all(torch.randn(2, 5))
    with pytest.raises(ValueError, match="previous skills"):
        net.q_of(torch.randn(2, 5), torch.tensor([0, 1]))


def _wide_agent(**hparams) -> WideSkillAction:
    agent = WideSkillAction(ENV, seed=0, **SMALL, **hparams)
    with torch.no_grad():
        agent.net.critic_head.weight.normal_()  # values that differ by skill pairs
    return agent


def test_rollout_stores_q_of_the_stored_skill_pair_and_the_wide_arrival_value():
    agent = _wide_agent()
    agent._obs, _ = agent.envs.reset(seed=0)
    batch = agent._collect(64, None)
    obs, skill, prev = batch["obs"][:, 0], batch["skill"][:, 0], batch["prev_skill"][:, 0]
    assert (prev == agent.start_index).any() and (prev != agent.start_index).any()
    with torch.no_grad():
        q = _by_hand(agent.net, obs, skill, prev)
        probs = agent.net.skill_logits_of(obs, prev).softmax(-1)
        arrival = sum(
            probs[:, o] * _by_hand(agent.net, obs, torch.full_like(skill, o), prev)
            for o in range(agent.config.num_skills)
        )
    torch.testing.assert_close(batch["q_value"][:, 0], q)
    torch.testing.assert_close(batch["arrival_value"][:, 0], arrival)
    # the rollout's bootstrap: V[s_T, ô_{T−1}] with ô_{T−1} the skill just used (not the start)
    with torch.no_grad():
        last_obs = agent._normalized(agent._obs, update=False)
        current = torch.from_numpy(agent.options.previous)
        expected = agent.net.arrival_value(last_obs, current)
    torch.testing.assert_close(batch["last_value"], expected)


def test_the_update_regresses_the_wide_q_of_the_stored_pair_on_the_action_return():
    """The critic's loss in the update is mean((Q_O[s, o_t, o_{t−1}] − R^A)²) with the stored
    previous skill: computed here by hand from the batch the update sees."""
    agent = _wide_agent()
    seen = {}
    original = agent._minibatch_loss

    def spy(minibatch):
        loss, stats = original(minibatch)
        seen.setdefault("first", (minibatch, stats))
        return loss, stats

    agent._minibatch_loss = spy
    agent._obs, _ = agent.envs.reset(seed=0)
    batch = agent._collect(128, None)
    params_before = [p.detach().clone() for p in agent.net.parameters()]
    agent._update(batch)
    minibatch, stats = seen["first"]
    assert minibatch.prev_skill is not None and (minibatch.prev_skill != minibatch.skill).any()
    with torch.no_grad():
        for p, before in zip(agent.net.parameters(), params_before, strict=True):
            p.copy_(before)  # the values the first minibatch's loss was computed with
        q = _by_hand(agent.net, minibatch.obs, minibatch.skill, minibatch.prev_skill)
    expected = (q - minibatch.action_return).pow(2).mean()
    torch.testing.assert_close(stats[2], expected)  # "value_loss"


def test_action_returns_use_the_wide_q_values():
    """Algorithm 1's action stream on Q_O[s_t, ô_t, ô_{t−1}]: the rollout's q_value field is
    what the advantages take (a by-hand one-step check, λ = 0)."""
    agent = _wide_agent()
    agent._obs, _ = agent.envs.reset(seed=0)
    batch = agent._collect(32, None)
    _, action_adv, _ = skill_action_advantages(
        batch["reward"],
        batch["done"],
        batch["arrival_value"],
        batch["q_value"],
        batch["last_value"],
        0.99,
        0.0,
    )
    q, r, d = batch["q_value"][:, 0], batch["reward"][:, 0], batch["done"][:, 0]
    t = int(torch.nonzero(d[:-1] == 0)[0])
    torch.testing.assert_close(action_adv[t, 0], r[t] + 0.99 * q[t + 1] - q[t])


def test_wsa_is_sa_with_the_wide_value():
    wide = WideSkillAction(ENV, seed=3, **SMALL).learn(256)
    same = SkillAction(ENV, seed=3, wide_value=True, **SMALL).learn(256)
    narrow = SkillAction(ENV, seed=3, **SMALL).learn(256)
    assert wide.config.wide_value and wide.net.wide_critic
    for a, b in zip(wide.net.parameters(), same.net.parameters(), strict=True):
        assert torch.equal(a, b)
    assert narrow.net.critic_body[0].in_features < wide.net.critic_body[0].in_features
    for a in (wide, same, narrow):
        a.close()


def test_wsa_trains_through_autograd():
    agent = WideSkillAction(ENV, seed=0, **SMALL)
    assert agent.analytic_gradients  # asked for, but the hand-written path cannot take it
    before = agent.net.critic_body[0].weight.detach().clone()
    agent.learn(128)
    moved = agent.net.critic_body[0].weight.detach() - before
    # the columns of ô_{t−1} (the last 40 inputs) receive gradient
    assert moved[:, -agent.config.embed_dim :].abs().sum() > 0
    agent.close()


@pytest.mark.parametrize("value", [False, 0, "yes"])
def test_wsa_refuses_a_narrow_or_bad_wide_value(value):
    with pytest.raises(ConfigError, match="wide_value"):
        WideSkillAction(ENV, seed=0, wide_value=value)


def test_bad_wide_value_for_sa():
    with pytest.raises(ConfigError, match="wide_value must be true or false"):
        SkillAction(ENV, seed=0, wide_value="true")


def test_predict_round_trip():
    agent = WideSkillAction(ENV, seed=0, **SMALL)
    obs, _ = agent.envs.reset(seed=1)
    action, state = agent.predict(obs, None, deterministic=True)
    assert action.shape == (1, 1) and np.all((state >= 0) & (state < agent.config.num_skills))
    agent.close()
