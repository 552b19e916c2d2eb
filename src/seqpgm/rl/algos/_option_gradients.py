"""The option baselines' network pass and loss terms with their gradients written out by hand.

With minibatches of 64 (PPOC, AHP, DAC) or rollouts of 5 steps (OC) an autograd node costs
more than its arithmetic on a CPU: PPOC's loss and backward on a HalfCheetah-v5 minibatch
take 1.7 ms through autograd and 1.1 ms here (1 thread). :class:`OptionGradientPlan` runs
:class:`~seqpgm.rl.option_nets.OptionNet`'s forward pass in no-grad tensor ops, keeping what
the backward pass needs, and writes dLoss/dθ into the parameters' ``.grad`` tensors from the
gradients of the loss with respect to the network's outputs. Each algorithm computes those
output gradients in closed form beside its autograd loss (``_minibatch_loss`` stays the
reference); ``tests/rl/test_option_gradients.py`` checks every algorithm against autograd.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from seqpgm.rl.algos._backward import HALF_LOG_2PI, activation_backward
from seqpgm.rl.losses import (
    density_log_prob,
    density_log_prob_slope,
    ppo_clip_loss_and_gradient,
)
from seqpgm.rl.option_nets import OptionNet

__all__ = [
    "ClippedGaussian",
    "GaussianTerms",
    "OptionForward",
    "OptionGradientPlan",
    "at_rows",
    "clipped_gaussian_terms",
    "gaussian_entropy_terms",
    "gaussian_terms",
    "termination_terms",
    "value_terms",
]


@dataclass
class OptionForward:
    """The outputs of one no-grad pass over B states, and the activations kept for backward."""

    hidden: list[torch.Tensor]
    """[x (B, D), h_1 (K, B, H_1), …, h_L]: the input and the layer outputs of the K bodies
    that ran, in the net's order (all 2M + 2; the M + 2 after the action bodies; or the M
    action bodies and the critic's)."""
    bodies: slice | torch.Tensor
    """Which of the net's bodies ran: a slice, or their indices where they are not adjacent."""
    weights: list[torch.Tensor]
    """Each layer's weights (K, in, out) of the bodies that ran (views, or gathered copies)."""
    mean: torch.Tensor | None
    """(M, B, A): each option's tanh mean (options first, unlike ``OptionOutputs.mean``); None
    where the pass left the action bodies out."""
    std: torch.Tensor
    """(M, A)."""
    beta: torch.Tensor | None
    """(B, M); None where the pass left the termination bodies out."""
    option_logits: torch.Tensor | None
    """(B, M); None where the pass left π_O's body out."""
    values: torch.Tensor
    """(B, value_outputs)."""


@dataclass
class GaussianTerms:
    """log π(a | s, o) of each row's option and its derivatives (all per row)."""

    log_prob: torch.Tensor  # (B,)
    d_mean: torch.Tensor  # (B, A): d log π / d mean
    d_std: torch.Tensor  # (B, A): d log π / d std
    std: torch.Tensor  # (B, A): the row's option's std
    log_std: torch.Tensor  # (B, A)


def gaussian_terms(
    forward: OptionForward, option: torch.Tensor, rows: torch.Tensor, action: torch.Tensor
) -> GaussianTerms:
    """:func:`~seqpgm.rl.nets.gaussian_log_prob` of ``action`` under each row's option, with
    d/dmean = (a − μ)/σ² and d/dstd = (a − μ)²/σ³ − 1/σ."""
    assert forward.mean is not None, "a pass without the action bodies has no actions"
    mean = forward.mean[option, rows]
    std = forward.std[option]
    var = std * std
    diff = action - mean
    square, log_std = diff * diff, std.log()
    log_prob = (-square / (2 * var) - log_std - HALF_LOG_2PI).sum(-1)
    return GaussianTerms(log_prob, diff / var, square / (var * std) - 1.0 / std, std, log_std)


def gaussian_entropy_terms(
    forward: OptionForward,
    terms: GaussianTerms,
    option: torch.Tensor,
    d_log_prob: torch.Tensor,
    entropy_coef: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The Gaussian entropy of the rows' options (mean over rows), and dLoss/dstd (M, A) of a
    loss holding ``Σ_rows d_log_prob·log π(a | s, o)`` and ``−entropy_coef·entropy``."""
    n = option.shape[0]
    entropy = (0.5 + HALF_LOG_2PI + terms.log_std).sum(-1).mean()
    d_std_rows = d_log_prob[:, None] * terms.d_std - (entropy_coef / n) / terms.std
    return entropy, torch.zeros_like(forward.std).index_add_(0, option, d_std_rows)


@dataclass
class ClippedGaussian:
    """PPO-clip on the rows' option Gaussians with the Gaussian entropy bonus: the values and
    dLoss/d(outputs) of ``policy_loss − entropy_coef·entropy``."""

    policy_loss: torch.Tensor
    approx_kl: torch.Tensor
    clip_fraction: torch.Tensor
    entropy: torch.Tensor
    d_mean: torch.Tensor  # (B, A): with respect to each row's option's mean
    d_std: torch.Tensor  # (M, A)


def clipped_gaussian_terms(
    forward: OptionForward,
    option: torch.Tensor,
    rows: torch.Tensor,
    action: torch.Tensor,
    old_log_prob: torch.Tensor,
    advantage: torch.Tensor,
    clip: float,
    entropy_coef: float,
    density: bool = False,
) -> ClippedGaussian:
    """The intra-option policy's PPO terms (PPOC, DAC's low MDP); ``density``: the ratio
    takes log(p + 1e-5) of the density (``old_log_prob`` too), as DAC's repository."""
    gaussian = gaussian_terms(forward, option, rows, action)
    log_prob = density_log_prob(gaussian.log_prob) if density else gaussian.log_prob
    policy_loss, kl, clipped, d_log_prob = ppo_clip_loss_and_gradient(
        log_prob, old_log_prob, advantage, clip
    )
    if density:  # the chain rule through log(p + ε): p/(p + ε)
        d_log_prob = d_log_prob * density_log_prob_slope(gaussian.log_prob)
    entropy, d_std = gaussian_entropy_terms(forward, gaussian, option, d_log_prob, entropy_coef)
    return ClippedGaussian(
        policy_loss, kl, clipped, entropy, d_log_prob[:, None] * gaussian.d_mean, d_std
    )


def value_terms(
    values: torch.Tensor,
    rows: torch.Tensor,
    column: torch.Tensor,
    target: torch.Tensor,
    value_coef: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The critic's loss mean((values[row, column] − target)²) and dLoss/dvalues (B, V) of
    ``value_coef`` times it."""
    error = values[rows, column] - target
    d_values = at_rows(values, rows, column, (2.0 * value_coef / rows.shape[0]) * error)
    return error.pow(2).mean(), d_values


def at_rows(
    like: torch.Tensor, rows: torch.Tensor, index: torch.Tensor, values: torch.Tensor
) -> torch.Tensor:
    """Zeros shaped ``like`` holding ``values`` at (rows, index): the gradient of a loss that
    reads one column per row."""
    out = torch.zeros_like(like)
    out[rows, index] = values
    return out


def termination_terms(
    forward: OptionForward,
    rows: torch.Tensor,
    prev_index: torch.Tensor,
    advantage: torch.Tensor,
    at_start: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`~seqpgm.rl.option_losses.termination_loss` on β(s, o⁻) (eq. 2.21) and its
    gradient dLoss/dβ (B, M): the advantage, held fixed, over B where o⁻ continues."""
    assert forward.beta is not None, "a pass without the termination bodies has no β"
    continuing = (~at_start).to(advantage.dtype)
    loss = (forward.beta[rows, prev_index] * advantage * continuing).mean()
    return loss, at_rows(forward.beta, rows, prev_index, advantage * continuing / rows.shape[0])


class OptionGradientPlan:
    """The tensors of one :class:`OptionNet` that the hand-written pass reads and writes.

    Collected once per update (attribute lookups through the modules would cost as much as the
    arithmetic). Every parameter must have a ``.grad`` tensor of its own shape (the agents'
    flat gradient views).
    """

    def __init__(self, net: OptionNet) -> None:
        bodies = net.bodies
        self.num_options, self.count = net.num_options, bodies.count
        self.tanh = net.activation == "tanh"  # else ReLU
        self.weights, self.biases = list(bodies.weights), list(bodies.biases)
        self.mean_weight, self.mean_bias = net.mean_weight, net.mean_bias
        self.beta_weight, self.beta_bias = net.beta_weight, net.beta_bias
        self.option_weight, self.option_bias = net.option_head.weight, net.option_head.bias
        self.value_weight, self.value_bias = net.value_head.weight, net.value_head.bias
        self.std_param = net.std_param
        for p in net.parameters():
            if p.grad is None or p.grad.shape != p.shape:
                raise ValueError("every parameter needs a .grad tensor of its own shape")
        self._rows = torch.arange(0)
        # the one selection that is not a slice: the action bodies and the critic's
        self._actions_and_critic = torch.tensor([*range(self.num_options), self.count - 1])

    def rows(self, n: int) -> torch.Tensor:
        """``arange(n)``, made once per size (an arange costs as much as a gather)."""
        if self._rows.shape[0] != n:
            self._rows = torch.arange(n)
        return self._rows

    def forward(
        self, obs: torch.Tensor, actions: bool = True, options: bool = True
    ) -> OptionForward:
        """``OptionNet.forward`` with the same operations, keeping the body activations.
        ``actions=False`` leaves out the M action bodies (a loss that reads no action: DAC's
        high MDP); ``options=False`` the M termination bodies and π_O's (a loss that reads no
        choice of option: DAC's low MDP). A body left out is one whose parameters' gradient
        is zero; each body's products are the same as in the full pass."""
        with torch.no_grad():  # (a context, not a decorator: mutmut skips decorated functions)
            return self._forward(obs, actions, options)

    def _bodies(self, actions: bool, options: bool) -> slice | torch.Tensor:
        """The bodies a pass runs: [actions 0…M−1][terminations M…2M−1][π_O 2M][critic 2M+1]."""
        m = self.num_options
        if options:
            return slice(0 if actions else m, None)
        if not actions:
            return slice(self.count - 1, None)
        return self._actions_and_critic

    def _forward(self, obs: torch.Tensor, actions: bool, options: bool) -> OptionForward:
        activation = torch.tanh if self.tanh else torch.relu
        m = self.num_options
        bodies = self._bodies(actions, options)
        weights = [_take(weight, bodies) for weight in self.weights]
        hidden = [obs]
        h = obs.expand(weights[0].shape[0], *obs.shape)
        for weight, bias in zip(weights, self.biases, strict=True):
            h = activation(torch.baddbmm(_take(bias, bodies), h, weight))
            hidden.append(h)
        mean = beta = option_logits = None
        if actions:
            mean = torch.tanh(torch.baddbmm(self.mean_bias, h[:m], self.mean_weight))
            h = h[m:]
        if options:  # the termination bodies, then π_O's
            beta = torch.sigmoid(torch.baddbmm(self.beta_bias, h[:m], self.beta_weight))
            beta = beta.squeeze(-1).T
            option_logits = torch.addmm(self.option_bias, h[m], self.option_weight.T)
        return OptionForward(
            hidden=hidden,
            bodies=bodies,
            weights=weights,
            mean=mean,
            std=F.softplus(self.std_param),
            beta=beta,
            option_logits=option_logits,
            values=torch.addmm(self.value_bias, h[-1], self.value_weight.T),
        )

    def backward(
        self,
        forward: OptionForward,
        *,
        option: torch.Tensor | None = None,
        d_mean: torch.Tensor | None = None,
        d_std: torch.Tensor | None = None,
        d_beta: torch.Tensor | None = None,
        d_logits: torch.Tensor | None = None,
        d_values: torch.Tensor | None = None,
    ) -> None:
        """Overwrite every parameter's gradient with dLoss/dθ, given dLoss/d(outputs).

        Parameters
        ----------
        forward : OptionForward
            The pass the loss was computed on.
        option : Tensor of int64, shape (B,), optional
            Each row's option: ``d_mean`` is the gradient with respect to that option's mean
            (the loss reads no other option's action).
        d_mean : Tensor, shape (B, A), optional
        d_std : Tensor, shape (M, A), optional
        d_beta, d_logits : Tensor, shape (B, M), optional
        d_values : Tensor, shape (B, value_outputs), optional
            A missing output gradient is zero.
        """
        with torch.no_grad():
            self._backward(forward, option, d_mean, d_std, d_beta, d_logits, d_values)

    def _backward(
        self,
        forward: OptionForward,
        option: torch.Tensor | None,
        d_mean: torch.Tensor | None,
        d_std: torch.Tensor | None,
        d_beta: torch.Tensor | None,
        d_logits: torch.Tensor | None,
        d_values: torch.Tensor | None,
    ) -> None:
        m, top = self.num_options, forward.hidden[-1]
        batch, width = top.shape[1:]
        # dLoss/d(top layer) of the bodies that ran: actions, terminations, π_O, critic
        d_top: list[torch.Tensor] = []
        # the action heads: tanh means, read at each row's option only
        if d_mean is None:
            _zero(self.mean_weight, self.mean_bias)
            if forward.mean is not None:
                d_top.append(top.new_zeros(m, batch, width))
        else:
            assert option is not None and forward.mean is not None
            rows = self.rows(option.shape[0])
            mean = forward.mean[option, rows]
            d_pre = torch.zeros_like(forward.mean)
            d_pre[option, rows] = d_mean * (1.0 - mean * mean)
            _batched_linear_backward(self.mean_weight, self.mean_bias, top[:m], d_pre)
            d_top.append(torch.bmm(d_pre, self.mean_weight.mT))
        if forward.mean is not None:
            top = top[m:]  # the termination bodies, π_O's and the critic's
        if d_std is None:
            _zero(self.std_param)
        else:  # softplus' derivative is the sigmoid
            torch.mul(d_std, torch.sigmoid(self.std_param), out=_grad(self.std_param))
        # the termination heads (sigmoids), where their bodies ran; then the linear heads
        heads = []
        if forward.beta is None:
            assert d_beta is None and d_logits is None, "their bodies did not run"
            _zero(self.beta_weight, self.beta_bias, self.option_weight, self.option_bias)
        else:
            if d_beta is None:
                _zero(self.beta_weight, self.beta_bias)
                d_top.append(top.new_zeros(m, batch, width))
            else:
                beta = forward.beta
                d_pre = (d_beta * beta * (1.0 - beta)).T.unsqueeze(-1)  # (M, B, 1)
                _batched_linear_backward(self.beta_weight, self.beta_bias, top[:m], d_pre)
                d_top.append(torch.bmm(d_pre, self.beta_weight.mT))
            heads.append((self.option_weight, self.option_bias, top[m], d_logits))
        heads.append((self.value_weight, self.value_bias, top[-1], d_values))
        for weight, bias, body, grad in heads:  # π_O's logits (where it ran) and the critic
            if grad is None:
                _zero(weight, bias)
                d_top.append(top.new_zeros(1, batch, width))
                continue
            torch.mm(grad.T, body, out=_grad(weight))
            torch.sum(grad, 0, out=_grad(bias))
            d_top.append((grad @ weight).unsqueeze(0))
        self._body_backward(forward, torch.cat(d_top))

    def _body_backward(self, forward: OptionForward, grad: torch.Tensor) -> None:
        """The bodies' gradients from dLoss/d(top layer) ``grad`` (K, B, H) of the bodies that
        ran, last layer first; the others' gradients are zero."""
        hidden, bodies, ran = forward.hidden, forward.bodies, forward.weights[0].shape[0]
        for i in range(len(self.weights) - 1, -1, -1):
            y = hidden[i + 1]
            d_pre = activation_backward(grad, y, self.tanh)
            weight_grad, bias_grad = _grad(self.weights[i]), _grad(self.biases[i])
            if ran < self.count:
                weight_grad.zero_()
                bias_grad.zero_()
            if i == 0:  # the input is shared by every body
                x = hidden[0].T.expand(ran, -1, -1)
            else:
                x = hidden[i].mT
                grad = torch.bmm(d_pre, forward.weights[i].mT)
            if isinstance(bodies, slice):
                torch.bmm(x, d_pre, out=weight_grad[bodies])
                torch.sum(d_pre, 1, keepdim=True, out=bias_grad[bodies])
            else:
                weight_grad.index_copy_(0, bodies, torch.bmm(x, d_pre))
                bias_grad.index_copy_(0, bodies, torch.sum(d_pre, 1, keepdim=True))


def _take(stacked: torch.Tensor, bodies: slice | torch.Tensor) -> torch.Tensor:
    """The bodies' slices of a (count, …) parameter: a view, or a copy of scattered ones."""
    return stacked[bodies] if isinstance(bodies, slice) else stacked.index_select(0, bodies)


def _grad(parameter: torch.Tensor) -> torch.Tensor:
    grad = parameter.grad
    assert grad is not None
    return grad


def _zero(*parameters: torch.Tensor) -> None:
    for parameter in parameters:
        _grad(parameter).zero_()


def _batched_linear_backward(
    weight: torch.Tensor, bias: torch.Tensor, x: torch.Tensor, d_out: torch.Tensor
) -> None:
    """dW = xᵀ·g and db = Σ_rows g for ``baddbmm(bias, x, weight)``: weight (K, in, out),
    bias (K, 1, out), x (K, B, in), g (K, B, out)."""
    torch.bmm(x.mT, d_out, out=_grad(weight))
    torch.sum(d_out, 1, keepdim=True, out=_grad(bias))
