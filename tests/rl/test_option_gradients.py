"""The option baselines' hand-written gradients against autograd on the same losses."""

import pytest
import torch

from seqpgm.rl.algos import AHP, DAC, PPOC, OptionCritic
from seqpgm.rl.algos._option_gradients import OptionGradientPlan
from seqpgm.rl.option_nets import OptionNet
from tests.rl.chain import CHAIN

# a warning here is a shape bug (e.g. an ``out=`` tensor torch had to resize)
pytestmark = pytest.mark.filterwarnings("error")

M = 4  # options; the start token is M
OBS, ACT = 6, 3


def _agent(cls, activation="tanh", hidden=(16, 8), num_options=M, **hparams):
    """An agent whose network is a float64 OptionNet of other sizes than the chain's (the
    losses read only ``net``, ``config`` and the start token), every parameter with a .grad."""
    agent = cls(CHAIN, seed=0, rollout_length=8, num_options=num_options, **hparams)
    torch.manual_seed(1)
    values = agent.net.value_outputs
    net = OptionNet(OBS, ACT, num_options, hidden, activation, values).double()
    with torch.no_grad():  # away from the small initial heads, so that every term matters
        for p in net.parameters():
            p.data = (p + 0.3 * torch.randn_like(p)).contiguous()
        net.std_param.copy_(torch.randn(num_options, ACT) * 0.3)
    for p in net.parameters():
        p.grad = torch.zeros_like(p)
    agent.net = net
    return agent


def _minibatch(agent, size=40, seed=0, log_prob_of=None):
    """Random rows with episode starts, terminations and every option; old log-probabilities
    near the current ones, so that some ratios are clipped and some are not."""
    g = torch.Generator().manual_seed(seed)

    def randn(*shape):
        return torch.randn(*shape, generator=g, dtype=torch.float64)

    m = agent.config.num_options
    prev = torch.randint(0, m + 1, (size,), generator=g)  # m = an episode's start
    prev[:2] = torch.tensor([m, m - 1])  # at least one start and one continuing option
    option = torch.randint(0, m, (size,), generator=g)
    termination = ((torch.rand(size, generator=g) < 0.5) | (prev == m)).double()
    termination[1] = 0.0
    option = torch.where(termination.bool(), option, prev.clamp(max=m - 1))
    mixture = torch.rand(size, m, generator=g, dtype=torch.float64)
    batch = {
        "obs": randn(size, OBS),
        "prev_option": prev,
        "option": option,
        "termination": termination,
        "action": randn(size, ACT).clamp(-1.5, 1.5),
        "old_mixture": mixture / mixture.sum(-1, keepdim=True),
        "advantage": randn(size),
        "return": randn(size),
    }
    if log_prob_of is not None:
        batch["old_log_prob"] = log_prob_of(batch) + 0.3 * randn(size)
    assert (prev == m).any() and (prev < m).any() and (termination == 0).any()
    return batch


def _autograd(agent, loss_fn, batch):
    agent.net.zero_grad(set_to_none=False)
    loss, stats = loss_fn(batch)
    loss.backward()
    return stats, [p.grad.clone() for p in agent.net.parameters()]


def _analytic(agent, loss_fn, batch):
    for p in agent.net.parameters():
        p.grad.fill_(float("nan"))  # every gradient must be written, none left over
    stats = loss_fn(OptionGradientPlan(agent.net), batch)
    return stats, [p.grad.clone() for p in agent.net.parameters()]


def _check(agent, autograd_loss, analytic_loss, batch):
    expected_stats, expected = _autograd(agent, autograd_loss, batch)
    stats, grads = _analytic(agent, analytic_loss, batch)
    torch.testing.assert_close(stats, expected_stats.to(stats.dtype), rtol=1e-9, atol=1e-12)
    names = [name for name, _ in agent.net.named_parameters()]
    assert any(g.abs().max() > 1e-3 for g in expected)
    for name, got, want in zip(names, grads, expected, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-8, atol=1e-11, msg=name)


def _gaussian_old_log_prob(agent):
    from seqpgm.rl.nets import gaussian_log_prob

    def log_prob(batch):
        with torch.no_grad():
            out = agent.net(batch["obs"])
            rows = torch.arange(batch["option"].numel())
            option = batch["option"]
            return gaussian_log_prob(batch["action"], out.mean[rows, option], out.std[option])

    return log_prob


def _ahp_old_log_prob(agent):
    def joint(batch):
        with torch.no_grad():
            out = agent.net(batch["obs"])
            return agent._joint_log_prob(
                out, batch["prev_option"], batch["option"], batch["termination"], batch["action"]
            )[0]

    return joint


def _dac_high_old_log_prob(agent):
    """log π̂(o | s, o⁻), clamped at float32's tiny as the loss clamps it."""
    tiny = torch.finfo(torch.float32).tiny

    def high(batch):
        with torch.no_grad():
            out = agent.net(batch["obs"])
            mixture = agent._mixture(out, batch["prev_option"])
            chosen = mixture[torch.arange(mixture.shape[0]), batch["option"]]
            return chosen.clamp(min=tiny).log()

    return high


@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize(("hidden", "num_options"), [((16, 8), M), ((12,), 2), ((8, 8, 8), 1)])
def test_ppoc(activation, hidden, num_options):
    agent = _agent(
        PPOC, activation, hidden, num_options, entropy_coef=0.02, option_entropy_coef=0.05
    )
    batch = _minibatch(agent, log_prob_of=_gaussian_old_log_prob(agent))
    _check(agent, agent._minibatch_loss, agent._analytic_loss, batch)


@pytest.mark.parametrize(("activation", "num_options"), [("tanh", M), ("relu", M), ("tanh", 1)])
def test_ahp(activation, num_options):
    agent = _agent(AHP, activation, num_options=num_options, entropy_coef=0.03)

    batch = _minibatch(agent, log_prob_of=_ahp_old_log_prob(agent))
    _check(agent, agent._minibatch_loss, agent._analytic_loss, batch)


@pytest.mark.parametrize(("activation", "num_options"), [("tanh", M), ("relu", M), ("relu", 2)])
def test_dac_high(activation, num_options):
    agent = _agent(DAC, activation, num_options=num_options, option_entropy_coef=0.05)

    batch = _minibatch(agent, log_prob_of=_dac_high_old_log_prob(agent))
    _check(agent, agent._high_loss, agent._analytic_high_loss, batch)


@pytest.mark.parametrize(("activation", "num_options"), [("tanh", M), ("relu", M), ("tanh", 1)])
def test_dac_low(activation, num_options):
    agent = _agent(DAC, activation, num_options=num_options, entropy_coef=0.02)
    batch = _minibatch(agent, log_prob_of=_gaussian_old_log_prob(agent))
    _check(agent, agent._low_loss, agent._analytic_low_loss, batch)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize(("size", "num_options"), [(5, M), (20, M), (20, 2)])
def test_option_critic(activation, size, num_options):
    agent = _agent(OptionCritic, activation, num_options=num_options, termination_reg=0.05)
    batch = _minibatch(agent, size=size)
    _check(agent, agent._minibatch_loss, agent._analytic_loss, batch)


def _saturate(agent):
    """β = 1 for option 0 and β = 0 for option 1 exactly, and π_O(2 | s) below float32's
    smallest normal: where the losses' clamps hold, no inf or NaN of 1/β, 1/(1 − β) or 1/π̂
    may leak into the gradient."""
    with torch.no_grad():
        agent.net.beta_bias[0] += 60.0
        agent.net.beta_bias[1] -= 800.0
        agent.net.option_head.bias[2] -= 200.0
    obs = torch.randn(9, OBS, dtype=torch.float64)
    out = agent.net(obs)
    assert (out.beta[:, 0] == 1).all() and (out.beta[:, 1] == 0).all()
    assert (out.option_logits.softmax(-1)[:, 2] < torch.finfo(torch.float32).tiny).all()


def test_ahp_where_terminations_saturate():
    agent = _agent(AHP)
    _saturate(agent)

    batch = _minibatch(agent, size=64, log_prob_of=_ahp_old_log_prob(agent))
    _check(agent, agent._minibatch_loss, agent._analytic_loss, batch)


def test_dac_high_where_the_mixture_vanishes():
    agent = _agent(DAC, option_entropy_coef=0.05)
    _saturate(agent)
    batch = _minibatch(agent, size=64, log_prob_of=_dac_high_old_log_prob(agent))
    assert (batch["option"] == 2).any()
    _check(agent, agent._high_loss, agent._analytic_high_loss, batch)


def test_the_forward_pass_is_the_modules():
    agent = _agent(PPOC)
    obs = torch.randn(9, OBS, dtype=torch.float64)
    out = OptionGradientPlan(agent.net).forward(obs)
    expected = agent.net(obs)
    assert torch.equal(out.mean.transpose(0, 1), expected.mean)
    assert torch.equal(out.beta, expected.beta)
    assert torch.equal(out.option_logits, expected.option_logits)
    assert torch.equal(out.values, expected.values)
    assert torch.equal(out.std, expected.std)


@pytest.mark.parametrize(
    ("actions", "options", "outputs"),
    [
        (True, True, ("mean", "std", "beta", "option_logits", "values")),
        (True, True, ("beta", "values")),  # a full pass whose loss reads no action
        (True, True, ("mean", "option_logits")),
        (False, True, ("beta", "option_logits", "values")),
        (False, True, ("std",)),
        (True, False, ("mean", "std", "values")),  # DAC's low MDP: bodies 0…M−1 and 2M+1
        (True, False, ("values",)),
        (True, False, ("mean",)),
        (False, False, ("values",)),  # the critic's body alone
    ],
)
@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_the_backward_pass_is_autograds_for_any_output_gradients(
    actions, options, outputs, activation
):
    """Random gradients on some of the network's outputs: the plan writes autograd's
    gradient of Σ output·gradient into every parameter, zeros where no output reads it (the
    bodies a pass left out among them)."""
    agent = _agent(PPOC, activation, (16, 8, 8))
    g = torch.Generator().manual_seed(4)
    obs = torch.randn(12, OBS, generator=g, dtype=torch.float64)
    option = torch.randint(0, M, (12,), generator=g)
    rows = torch.arange(12)
    expected_out = agent.net(obs)
    shapes = {
        "mean": (12, ACT),  # at each row's option
        "std": (M, ACT),
        "beta": (12, M),
        "option_logits": (12, M),
        "values": (12, agent.net.value_outputs),
    }
    grads = {k: torch.randn(shapes[k], generator=g, dtype=torch.float64) for k in outputs}
    read = {
        "mean": expected_out.mean[rows, option],
        "std": expected_out.std,
        "beta": expected_out.beta,
        "option_logits": expected_out.option_logits,
        "values": expected_out.values,
    }
    agent.net.zero_grad(set_to_none=False)
    sum(((read[k] * grads[k]).sum() for k in outputs), torch.zeros(())).backward()
    expected = [p.grad.clone() for p in agent.net.parameters()]
    for p in agent.net.parameters():
        p.grad.fill_(float("nan"))
    plan = OptionGradientPlan(agent.net)
    plan.backward(
        plan.forward(obs, actions=actions, options=options),
        option=option,
        d_mean=grads.get("mean"),
        d_std=grads.get("std"),
        d_beta=grads.get("beta"),
        d_logits=grads.get("option_logits"),
        d_values=grads.get("values"),
    )
    for (name, p), want in zip(agent.net.named_parameters(), expected, strict=True):
        assert p.grad.shape == p.shape, name
        torch.testing.assert_close(p.grad, want, rtol=1e-9, atol=1e-12, msg=name)


def test_a_pass_without_the_action_bodies_gives_the_other_outputs():
    agent = _agent(DAC)
    obs = torch.randn(9, OBS, dtype=torch.float64)
    out = OptionGradientPlan(agent.net).forward(obs, actions=False)
    expected = agent.net(obs)
    assert out.mean is None and len(out.hidden[1]) == M + 2
    torch.testing.assert_close(out.beta, expected.beta, rtol=1e-12, atol=0)
    torch.testing.assert_close(out.option_logits, expected.option_logits, rtol=1e-12, atol=0)
    torch.testing.assert_close(out.values, expected.values, rtol=1e-12, atol=0)


def test_a_pass_without_the_option_bodies_gives_the_actions_and_values_exactly():
    """DAC's low MDP runs the action bodies and the critic's alone: their outputs are the
    full pass's, bit for bit (each body's products do not depend on which others ran)."""
    agent = _agent(DAC, hidden=(16, 8, 8))
    obs = torch.randn(9, OBS, dtype=torch.float64)
    plan = OptionGradientPlan(agent.net)
    out, full = plan.forward(obs, options=False), plan.forward(obs)
    assert out.beta is None and out.option_logits is None
    assert len(out.hidden[1]) == M + 1
    assert torch.equal(out.mean, full.mean) and torch.equal(out.values, full.values)
    for layer, full_layer in zip(out.hidden[1:], full.hidden[1:], strict=True):
        assert torch.equal(layer[:M], full_layer[:M]) and torch.equal(layer[M], full_layer[-1])
    critic = plan.forward(obs, actions=False, options=False)
    assert critic.mean is None and critic.beta is None and len(critic.hidden[1]) == 1
    assert torch.equal(critic.values, full.values)


def test_a_gradient_for_a_body_that_did_not_run_is_refused():
    agent = _agent(DAC)
    obs = torch.randn(5, OBS, dtype=torch.float64)
    plan = OptionGradientPlan(agent.net)
    forward = plan.forward(obs, options=False)
    for name in ("d_beta", "d_logits"):
        with pytest.raises(AssertionError, match="did not run"):
            plan.backward(forward, **{name: torch.ones(5, M, dtype=torch.float64)})


def test_a_plan_needs_gradient_tensors():
    net = OptionNet(OBS, ACT, M)
    with pytest.raises(ValueError, match=r"\.grad"):
        OptionGradientPlan(net)


def _density_minibatch(agent, exact_log_prob_of):
    """A minibatch whose action densities p straddle the ε of log(p + ε), so that the chain
    factor p/(p + ε) ranges from ≈ 0 to ≈ 1; old log-probabilities in the density form."""
    from seqpgm.rl.losses import density_log_prob, density_log_prob_slope

    batch = _minibatch(agent)
    batch["action"] = batch["action"] * 3.0  # far from the means: small densities
    exact = exact_log_prob_of(batch)
    slope = density_log_prob_slope(exact)
    assert (slope < 0.1).any() and (slope > 0.9).any()
    g = torch.Generator().manual_seed(5)
    noise = 0.3 * torch.randn(exact.shape, generator=g, dtype=exact.dtype)
    batch["old_log_prob"] = density_log_prob(exact) + noise
    return batch


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_ppoc_with_the_density_log_prob(activation):
    agent = _agent(PPOC, activation, entropy_coef=0.02, log_prob="density_plus_1e-5")
    exact = _gaussian_old_log_prob(agent)
    _check(agent, agent._minibatch_loss, agent._analytic_loss, _density_minibatch(agent, exact))


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_ahp_with_the_density_log_prob(activation):
    agent = _agent(AHP, activation, entropy_coef=0.03, log_prob="density_plus_1e-5")

    def exact(batch):
        agent.config.log_prob = "exact"
        try:
            return _ahp_old_log_prob(agent)(batch)
        finally:
            agent.config.log_prob = "density_plus_1e-5"

    _check(agent, agent._minibatch_loss, agent._analytic_loss, _density_minibatch(agent, exact))


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_dac_low_with_the_density_log_prob(activation):
    agent = _agent(DAC, activation, entropy_coef=0.02, log_prob="density_plus_1e-5")
    exact = _gaussian_old_log_prob(agent)
    _check(agent, agent._low_loss, agent._analytic_low_loss, _density_minibatch(agent, exact))
