"""What the hand-written backward passes (SA's, the option baselines') share."""

from __future__ import annotations

import math

import torch

__all__ = ["HALF_LOG_2PI", "activation_backward"]

HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
"""The Gaussian log-density's constant, ½·log 2π."""

# the activations' backward kernels that autograd itself runs, given the output y
_threshold_backward = torch.ops.aten.threshold_backward
_tanh_backward = torch.ops.aten.tanh_backward


def activation_backward(grad: torch.Tensor, y: torch.Tensor, tanh: bool) -> torch.Tensor:
    """dLoss/d(pre-activation) from dLoss/dy, given the output y: tanh, grad·(1 − y²); ReLU,
    grad where y > 0, else 0."""
    return _tanh_backward(grad, y) if tanh else _threshold_backward(grad, y, 0)
