"""Networks of the option baselines (OC, PPOC, AHP+PPO, DAC+PPO), as DAC's repository built them.

Every part reads the normalised state through its own MLP (no shared trunk): per option o an
action body (Gaussian π(a | s, o), tanh mean, state-independent ``softplus`` std) and a
termination body (β(s, o), sigmoid); one inter-option body π_O(o | s); one critic body — Q_O(s, ·)
with one output per option, or AHP's U_O(s, o⁻) with one more output, the value at an episode's
start. Hidden layers are orthogonal with gain 1 and zero bias, every head gain 1e-3, so that
β ≈ 0.5 and π_O ≈ uniform at the start (REFERENCE.md, "Baselines").

The 2M + 2 bodies (M options) run as one :class:`ParallelMLP`: one wide matrix product for the
first layers, one batched product per later layer, instead of 2M + 2 small ones.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from scipy.special import expit
from torch import nn

from seqpgm.rl.nets import _NUMPY_ACTIVATIONS, activation_module, layer_init

__all__ = ["OptionNet", "OptionOutputs", "ParallelMLP", "option_sampler"]


def _orthogonal_blocks(count: int, out_dim: int, in_dim: int, gain: float) -> torch.Tensor:
    """``count`` independent orthogonal (out_dim, in_dim) matrices, as ``layer_init`` makes."""
    blocks = torch.empty(count, out_dim, in_dim)
    for block in blocks:
        nn.init.orthogonal_(block, gain=gain)
    return blocks


class ParallelMLP(nn.Module):
    """``count`` MLPs of the same widths on the same input, each initialised as
    :func:`~seqpgm.rl.nets.layer_init` would initialise it alone.

    ``forward(x)`` maps (B, in_dim) to (count, B, hidden[-1]). Every layer is one batched
    product over the ``count`` bodies, laid out (count, B, width) throughout, so that no
    layer needs a transposed copy.
    """

    def __init__(
        self, in_dim: int, hidden: tuple[int, ...], count: int, activation: str = "tanh"
    ) -> None:
        super().__init__()
        self.count, self.widths, self.activation = count, tuple(hidden), activation
        self._act = activation_module(activation)()
        sizes = list(itertools.pairwise((in_dim, *hidden)))
        # each weight (count, in, out), the transpose of nn.Linear's, for x @ W + b
        self.weights = nn.ParameterList(
            nn.Parameter(_orthogonal_blocks(count, width, previous, 1.0).mT.contiguous())
            for previous, width in sizes
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.zeros(count, 1, width)) for _, width in sizes
        )
        self.out_dim = hidden[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x.expand(self.count, *x.shape)  # a view: the bodies share the input
        for weight, bias in zip(self.weights, self.biases, strict=True):
            h = self._act(torch.baddbmm(bias, h, weight))
        return h


class OptionOutputs(NamedTuple):
    """Everything the option networks say about a batch of B states (M options)."""

    mean: torch.Tensor
    """(B, M, action_dim): the mean action of every option."""
    std: torch.Tensor
    """(M, action_dim): each option's action standard deviation."""
    beta: torch.Tensor
    """(B, M): β(s, o), the probability that option o ends in s."""
    option_logits: torch.Tensor
    """(B, M): logits of π_O(o | s)."""
    values: torch.Tensor
    """(B, value_outputs): Q_O(s, ·), or AHP's U_O(s, ·) with the start value last."""


class OptionNet(nn.Module):
    """Per-option Gaussian actors and terminations, π_O, and one critic with ``value_outputs``
    outputs (M for Q_O, M + 1 for AHP's U_O)."""

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        num_options: int = 4,
        hidden: tuple[int, ...] = (64, 64),
        activation: str = "tanh",
        value_outputs: int | None = None,
    ) -> None:
        super().__init__()
        m = num_options
        self.num_options, self.action_dim, self.activation = m, action_dim, activation
        self.value_outputs = m if value_outputs is None else value_outputs
        # bodies 0 … M−1: actions; M … 2M−1: terminations; 2M: π_O; 2M + 1: the critic
        self.bodies = ParallelMLP(obs_dim, hidden, 2 * m + 2, activation)
        width = self.bodies.out_dim
        self.mean_weight = nn.Parameter(_orthogonal_blocks(m, action_dim, width, 1e-3).mT)
        self.mean_bias = nn.Parameter(torch.zeros(m, 1, action_dim))
        self.std_param = nn.Parameter(torch.zeros(m, action_dim))  # softplus(0) ≈ 0.69
        self.beta_weight = nn.Parameter(_orthogonal_blocks(m, 1, width, 1e-3).mT)
        self.beta_bias = nn.Parameter(torch.zeros(m, 1, 1))
        self.option_head = layer_init(nn.Linear(width, m), 1e-3)
        self.value_head = layer_init(nn.Linear(width, self.value_outputs), 1e-3)

    def forward(self, obs: torch.Tensor) -> OptionOutputs:
        m = self.num_options
        # one split, not four slices: its backward is one concatenation
        actions, terminations, options, values = self.bodies(obs).split([m, m, 1, 1])
        mean = torch.tanh(torch.baddbmm(self.mean_bias, actions, self.mean_weight))
        beta = torch.sigmoid(torch.baddbmm(self.beta_bias, terminations, self.beta_weight))
        return OptionOutputs(
            mean=mean.transpose(0, 1),
            std=F.softplus(self.std_param),
            beta=beta.squeeze(-1).T,
            option_logits=self.option_head(options[0]),
            values=self.value_head(values[0]),
        )


class NumpyOptionOutputs(NamedTuple):
    """:class:`OptionOutputs` for acting, as float32 numpy arrays (mean is (M, B, A) here)."""

    mean: NDArray[np.float32]
    std: NDArray[np.float32]
    beta: NDArray[np.float32]
    option_logits: NDArray[np.float32]
    values: NDArray[np.float32] | None
    """None from a sampler made with ``values=False``."""


def option_sampler(
    net: OptionNet, values: bool = True
) -> Callable[[NDArray[np.float32]], NumpyOptionOutputs]:
    """``net``'s forward pass in numpy on float32 copies of its weights, for acting one step
    at a time (where torch's per-operation cost exceeds the arithmetic); valid while the
    parameters are unchanged. The update recomputes everything with the module.

    Every body's head is one block of one batched product: body k's head weights fill the
    first columns of the k-th (H, K) matrix, zeros the rest (K the widest head), so that the
    2M + 2 heads cost one product instead of four; the results agree with the module up to
    float32 rounding.

    ``values=False`` leaves the critic's body out (its outputs are None): acting that reads no
    value (PPOC, AHP, DAC) does not compute it. The other bodies' products are the same."""
    bodies, m = net.bodies, net.num_options
    count, first_width, width = bodies.count, bodies.widths[0], bodies.out_dim
    actions = net.action_dim
    outputs_of_critic = net.value_outputs if values else 0
    if not values:
        count -= 1  # the critic's is the last body

    def view(t: torch.Tensor) -> NDArray[np.float32]:
        # no copy: the sampler lives while the parameters stay as they are, and the pieces
        # put together below are copied by their assembly
        return t.detach().float().numpy()

    with torch.no_grad():
        (first_w, first_b), *later = [
            (view(w[:count]), view(b[:count]))
            for w, b in zip(bodies.weights, bodies.biases, strict=True)
        ]
        # the first layers side by side: one (D, count·H) product for all bodies
        first_w = np.ascontiguousarray(first_w.transpose(1, 0, 2).reshape(first_w.shape[1], -1))
        first_b = first_b.reshape(-1)
        head_w = np.zeros((count, width, max(actions, m, outputs_of_critic)), np.float32)
        head_b = np.zeros((count, 1, head_w.shape[2]), np.float32)
        head_w[:m, :, :actions], head_b[:m, :, :actions] = (
            view(net.mean_weight),
            view(net.mean_bias),
        )
        head_w[m : 2 * m, :, :1], head_b[m : 2 * m, :, :1] = (
            view(net.beta_weight),
            view(net.beta_bias),
        )
        head_w[2 * m, :, :m], head_b[2 * m, 0, :m] = (
            view(net.option_head.weight.T),
            view(net.option_head.bias),
        )
        if values:
            head_w[2 * m + 1, :, :outputs_of_critic], head_b[2 * m + 1, 0, :outputs_of_critic] = (
                view(net.value_head.weight.T),
                view(net.value_head.bias),
            )
        std = F.softplus(net.std_param).numpy()
    act = _NUMPY_ACTIVATIONS[net.activation]

    def outputs(obs: NDArray[np.float32]) -> NumpyOptionOutputs:
        h = act(obs @ first_w + first_b).reshape(obs.shape[0], count, first_width)
        h = h.transpose(1, 0, 2)
        for weight, bias in later:
            h = act(h @ weight + bias)
        heads = h @ head_w + head_b  # (count, B, K)
        return NumpyOptionOutputs(
            mean=np.tanh(heads[:m, :, :actions]),
            std=std,
            beta=expit(heads[m : 2 * m, :, 0].T),
            option_logits=heads[2 * m, :, :m],
            values=heads[2 * m + 1, :, :outputs_of_critic] if values else None,
        )

    return outputs
