"""The Skill-Action minibatch loss with its gradient written out by hand.

With minibatches of 64 an autograd node costs several times its arithmetic on a CPU: on
HalfCheetah-v5 an SA minibatch took 1.7 ms through autograd and takes 0.95 ms here (PPO's,
through autograd, 0.83 ms). This module computes the same loss as
:meth:`SkillAction._minibatch_loss` for the thesis form (the attention query of eq. 2.35, one
head, a state-independent std; ReLU or tanh hidden layers) in no-grad tensor ops, keeps what
the backward pass needs, and writes dLoss/dθ into the parameters' ``.grad`` tensors.
``tests/rl/test_sa_gradients.py`` checks it against autograd.

The loss (Algorithm 1) is ``L^O + L^A + c_v·mean((Q_O − R^A)²) − c_O·H[P(o)] − c_A·H[π(a)]``
with PPO-clip surrogates L^O on the skill log-probabilities and L^A on the action ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from seqpgm.rl.algos._backward import HALF_LOG_2PI, activation_backward
from seqpgm.rl.losses import ppo_clip_loss_and_gradient
from seqpgm.rl.nets import SkillActionNet

__all__ = [
    "STAT_NAMES",
    "GradientPlan",
    "Minibatch",
    "loss_and_gradients",
]

# the statistics returned, in this order
STAT_NAMES = (
    "skill_policy_loss",
    "action_policy_loss",
    "value_loss",
    "skill_entropy",
    "entropy",
    "approx_kl",
    "skill_approx_kl",
    "clip_fraction",
)


@dataclass
class Minibatch:
    """One SA minibatch: stored rollout fields and their advantages and returns."""

    obs: torch.Tensor  # (B, obs_dim)
    prev_skill: torch.Tensor  # (B,) in 0 … M (M = episode start)
    skill: torch.Tensor  # (B,) in 0 … M − 1
    action: torch.Tensor  # (B, action_dim)
    old_skill_log_prob: torch.Tensor  # (B,)
    old_action_log_prob: torch.Tensor  # (B,)
    skill_advantage: torch.Tensor  # (B,)
    action_advantage: torch.Tensor  # (B,)
    action_return: torch.Tensor  # (B,)


@dataclass
class _Layer:
    """A linear layer's weight, bias and their gradient tensors."""

    weight: torch.Tensor
    bias: torch.Tensor
    weight_grad: torch.Tensor
    bias_grad: torch.Tensor

    @classmethod
    def of(cls, layer: nn.Linear) -> _Layer:
        assert layer.weight.grad is not None and layer.bias.grad is not None
        return cls(layer.weight, layer.bias, layer.weight.grad, layer.bias.grad)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.addmm(self.bias, x, self.weight.T)

    def backward(
        self, x: torch.Tensor, grad_out: torch.Tensor, input_from: int = 0
    ) -> torch.Tensor:
        """Write dW = gᵀx and db = Σg into the gradients; return dx = gW for the inputs from
        column ``input_from`` on (the context part of [s, ô] is all that is needed)."""
        torch.mm(grad_out.T, x, out=self.weight_grad)
        torch.sum(grad_out, 0, out=self.bias_grad)
        return grad_out @ (self.weight[:, input_from:] if input_from else self.weight)


def _body_forward(layers: list[_Layer], x: torch.Tensor, tanh: bool) -> list[torch.Tensor]:
    """Inputs of every layer and the body's output: [x, h_1, …, h_L] (ReLU, or tanh)."""
    outputs = [x]
    activation = torch.tanh if tanh else torch.relu
    for layer in layers:
        x = activation(layer.forward(x))
        outputs.append(x)
    return outputs


def _body_backward(
    layers: list[_Layer],
    outputs: list[torch.Tensor],
    grad_out: torch.Tensor,
    tanh: bool,
    input_from: int = 0,
) -> torch.Tensor:
    """Backward through ``_body_forward``; returns d(input[:, input_from:])."""
    grad = grad_out
    for i in range(len(layers) - 1, -1, -1):
        y = outputs[i + 1]
        d_pre = activation_backward(grad, y, tanh)
        grad = layers[i].backward(outputs[i], d_pre, input_from if i == 0 else 0)
    return grad


class GradientPlan:
    """The tensors of one :class:`SkillActionNet` that the hand-written pass reads and writes.

    Collected once per update: module attribute lookups would otherwise cost as much as the
    arithmetic. Every parameter must have a ``.grad`` tensor of its own shape (the agents'
    flat gradient views).
    """

    def __init__(self, net: SkillActionNet) -> None:
        if not net.is_thesis_form or net.wide_critic:
            raise ValueError(
                "the hand-written gradient covers the thesis form of SA (one-skill critic) only"
            )

        def body(seq: nn.Sequential) -> list[_Layer]:
            return [_Layer.of(m) for m in seq if isinstance(m, nn.Linear)]

        att = net.attention
        self.tanh = net.activation == "tanh"  # else ReLU
        self.num_skills = net.num_skills
        self.embed_dim = att.embed_dim
        self.scale = att.scale
        self.contexts = net.contexts
        assert net.contexts.grad is not None
        self.contexts_grad = net.contexts.grad
        self.query = _Layer.of(net.query)
        self.attention_query = _Layer.of(att.query)
        self.key_value = _Layer.of(att.key_value)
        self.attention_out = _Layer.of(att.out)
        self.norm_shape = list(net.norm.normalized_shape)
        self.norm_weight, self.norm_bias, self.norm_eps = (
            net.norm.weight,
            net.norm.bias,
            net.norm.eps,
        )
        assert net.norm.weight.grad is not None and net.norm.bias.grad is not None
        self.norm_weight_grad, self.norm_bias_grad = net.norm.weight.grad, net.norm.bias.grad
        self.skill_body = body(net.skill_body)
        self.skill_logits = _Layer.of(net.skill_logits)
        self.action_body = body(net.action_body)
        self.action_mean = _Layer.of(net.action_head.mean)
        self.std_param = net.action_head.std_param
        assert self.std_param.grad is not None
        self.std_param_grad = self.std_param.grad
        self.critic_body = body(net.critic_body)
        self.critic_head = _Layer.of(net.critic_head)


@torch.no_grad()
def loss_and_gradients(
    plan: GradientPlan,
    batch: Minibatch,
    clip: float,
    value_coef: float,
    entropy_coef: float,
    skill_entropy_coef: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The SA loss on one minibatch; writes its gradient into every parameter's ``.grad``.

    Each gradient tensor of the plan's network is overwritten. Returns the loss and the
    statistics of ``STAT_NAMES`` (8,).
    """
    obs, prev, skill = batch.obs, batch.prev_skill, batch.skill
    n, obs_dim, m, embed = obs.shape[0], obs.shape[1], plan.num_skills, plan.embed_dim
    contexts = plan.contexts

    # -- skill policy P(o_t | s_t, ô_{t−1}), eq. 2.35-2.37 -------------------------------------
    query_in = torch.cat([obs, contexts[prev]], 1)
    query0 = plan.query.forward(query_in)  # eq. 2.35
    query = plan.attention_query.forward(query0)
    skills = contexts[:m]
    key_value = plan.key_value.forward(skills)
    keys, values = key_value[:, :embed], key_value[:, embed:]
    attention = torch.softmax((query @ keys.T).mul_(plan.scale), -1)  # eq. 2.34
    attended = attention @ values
    mixed = plan.attention_out.forward(attended)
    density, norm_mean, norm_rstd = torch.native_layer_norm(  # eq. 2.36
        mixed, plan.norm_shape, plan.norm_weight, plan.norm_bias, plan.norm_eps
    )
    skill_hidden = _body_forward(plan.skill_body, density, plan.tanh)
    logits = plan.skill_logits.forward(skill_hidden[-1])
    log_probs = torch.log_softmax(logits, -1)
    probs = log_probs.exp()
    skill_log_prob = log_probs.gather(1, skill[:, None]).squeeze(1)
    skill_entropy_rows = -(probs * log_probs).sum(-1)

    # -- action decoder P(a_t | s_t, ô_t) and critic Q_O[s_t, ô_t], eq. 2.38-2.40 ---------------
    decoder_in = torch.cat([obs, contexts[skill]], 1)
    action_hidden = _body_forward(plan.action_body, decoder_in, plan.tanh)
    mean = torch.tanh(plan.action_mean.forward(action_hidden[-1]))
    std = F.softplus(plan.std_param)
    var = std * std
    diff = batch.action - mean
    log_std = std.log()
    action_log_prob = (-(diff * diff) / (2 * var) - log_std - HALF_LOG_2PI).sum(-1)
    # both PPO-clip surrogates in one pass: column 0 the skill policy, column 1 the actions
    policy_loss, approx_kl, clip_fraction, d_log_prob = ppo_clip_loss_and_gradient(
        torch.stack([skill_log_prob, action_log_prob], 1),
        torch.stack([batch.old_skill_log_prob, batch.old_action_log_prob], 1),
        torch.stack([batch.skill_advantage, batch.action_advantage], 1),
        clip,
    )
    d_skill_log_prob, d_action_log_prob = d_log_prob[:, 0], d_log_prob[:, 1]
    entropy = (0.5 + HALF_LOG_2PI + log_std).sum()
    critic_hidden = _body_forward(plan.critic_body, decoder_in, plan.tanh)
    q = plan.critic_head.forward(critic_hidden[-1]).squeeze(1)
    q_error = q - batch.action_return
    value_loss = (q_error * q_error).mean()
    skill_entropy = skill_entropy_rows.mean()
    loss = (
        policy_loss.sum()
        + value_coef * value_loss
        - skill_entropy_coef * skill_entropy
        - entropy_coef * entropy
    )

    # -- backward: the critic ----------------------------------------------------------------------
    d_q = q_error[:, None] * (2.0 * value_coef / n)  # (B, 1)
    d_critic = plan.critic_head.backward(critic_hidden[-1], d_q)
    d_skill_context = _body_backward(plan.critic_body, critic_hidden, d_critic, plan.tanh, obs_dim)

    # -- the action decoder: Gaussian log-density, tanh mean, softplus std -----------------------
    d_mean = d_action_log_prob[:, None] * diff / var
    d_std = (d_action_log_prob[:, None] * (diff * diff / (var * std) - 1.0 / std)).sum(0)
    d_std = d_std - entropy_coef / std
    torch.mul(d_std, torch.sigmoid(plan.std_param), out=plan.std_param_grad)
    d_action = plan.action_mean.backward(action_hidden[-1], d_mean * (1.0 - mean * mean))
    d_skill_context += _body_backward(plan.action_body, action_hidden, d_action, plan.tanh, obs_dim)

    # -- the skill policy: log-softmax and entropy, MLP, LayerNorm, attention, query -------------
    d_logits = probs * -d_skill_log_prob[:, None]  # d log p_o / d logit_j = [j = o] − p_j
    d_logits.scatter_add_(1, skill[:, None], d_skill_log_prob[:, None])
    if skill_entropy_coef:
        # dH/dlogit_j = −p_j (log p_j + H) per row
        d_logits += (skill_entropy_coef / n) * probs * (log_probs + skill_entropy_rows[:, None])
    d_hidden = plan.skill_logits.backward(skill_hidden[-1], d_logits)
    d_density = _body_backward(plan.skill_body, skill_hidden, d_hidden, plan.tanh)
    d_mixed, d_norm_weight, d_norm_bias = torch.ops.aten.native_layer_norm_backward(
        d_density,
        mixed,
        plan.norm_shape,
        norm_mean,
        norm_rstd,
        plan.norm_weight,
        plan.norm_bias,
        [True, True, True],
    )
    plan.norm_weight_grad.copy_(d_norm_weight)
    plan.norm_bias_grad.copy_(d_norm_bias)
    d_attended = plan.attention_out.backward(attended, d_mixed)
    d_scores = torch._softmax_backward_data(
        d_attended @ values.T, attention, -1, attention.dtype
    ).mul_(plan.scale)
    d_key_value = torch.cat([d_scores.T @ query, attention.T @ d_attended], 1)
    d_skills = plan.key_value.backward(skills, d_key_value)
    d_query0 = plan.attention_query.backward(query0, d_scores @ keys)
    d_prev_context = plan.query.backward(query_in, d_query0, obs_dim)

    # -- the contexts W_S (and the start context): attention keys, ô_{t−1} and ô_t ----------------
    d_contexts = plan.contexts_grad
    d_contexts[m:].zero_()
    d_contexts[:m] = d_skills
    d_contexts.index_add_(0, prev, d_prev_context)
    d_contexts.index_add_(0, skill, d_skill_context)

    stats = torch.cat(  # in the order of STAT_NAMES
        [
            policy_loss,
            torch.stack([value_loss, skill_entropy, entropy]),
            approx_kl.flip(0),
            clip_fraction[1:],
        ]
    )
    return loss, stats
