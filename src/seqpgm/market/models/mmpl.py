"""MMPL, the multi-task market price learner of thesis §5.2.1 (fig. 5.1), and its ablations.

Two levels of DARNN modules (Qin et al. 2017) read the same window of raw market features:

DARNN_trend, DARNN_volat (the low level)
    Regress the close, and the standard deviation of the close over 10 bars, of the bar after
    the window (MSE; the targets are :func:`~seqpgm.market.data.regression_targets`). Hidden
    and cell states of 32 (§5.3).
DARNN_multi (the high level)
    Classifies the movement of that bar (down / flat / up at stage 1, NLL, §5.6.1). Its driving
    series are the raw driving series and, at every step t, the context vectors c_t of both
    low-level modules (§5.2.1: "we concatenate context vectors c_T from each of low level DARNN
    module's encoder and raw market price matrix as the input"); its target series is the close.
    Hidden and cell states of 128 (§5.3).

Every module has dropout 0.2 between its input and its encoder LSTM (§5.6.1). The ablations
of table 5.2 keep one low-level module: ``trend+multi`` and ``volat+multi``. ``forward``
returns DARNN_multi's logits without the softmax (stage 2 of §5.6.1 feeds them to the MRF).

The high-level loss reaches the low-level modules through their context vectors, as §5.6.1
implies ("lower level model forgets learned knowledge during higher level model
back-propagation pass"), so :meth:`MMPL.task_parameters` of ``multi`` includes them (all but
their output layers, which the context vectors do not depend on).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from seqpgm.market.models.darnn import DARNN

__all__ = [
    "DEFAULT_DROPOUT",
    "DEFAULT_HIDDEN_LOW",
    "DEFAULT_HIDDEN_MULTI",
    "DEFAULT_TASK_WEIGHTS",
    "HIGH_TASK",
    "LOW_TASKS",
    "MMPL",
    "TASKS",
    "VARIANTS",
]

LOW_TASKS = ("trend", "volat")
"""The low-level regression tasks, in the order of the task weights."""
HIGH_TASK = "multi"
TASKS = (*LOW_TASKS, HIGH_TASK)
VARIANTS = {"mmpl": LOW_TASKS, "trend+multi": ("trend",), "volat+multi": ("volat",)}
"""Model name → the low-level tasks it keeps (MMPL and the two ablations of table 5.2)."""
DEFAULT_TASK_WEIGHTS = (0.25, 0.25, 0.5)
"""Proportions of trend, volat and multi steps (§5.6.1, after Søgaard and Goldberg 2016)."""
DEFAULT_HIDDEN_LOW = 32
DEFAULT_HIDDEN_MULTI = 128
DEFAULT_DROPOUT = 0.2


class MMPL(nn.Module):
    """Multi-task market price learner: low-level DARNN regressors under a DARNN classifier.

    Parameters
    ----------
    n_features : int
        Features per time step F: the close plus at least one driving series.
    target_index : int
        Column of the close (the target series of every module).
    lag : int
        Window length T.
    n_classes : int
        3 (down / flat / up, the thesis' stage 1) or 2.
    low_tasks : sequence of {'trend', 'volat'}
        The low-level modules: both for MMPL, one for an ablation.
    hidden_low : int
        State size of the low-level modules (§5.3: 32).
    hidden : int
        State size of DARNN_multi (§5.3: 128).
    dropout : float
        Dropout between each module's input and its encoder LSTM (§5.6.1: 0.2).

    Notes
    -----
    ``forward(x)`` takes windows ``x`` (B, T, F) and returns DARNN_multi's logits (B, n_classes);
    :meth:`regress` returns a low-level module's prediction (B,).
    """

    def __init__(
        self,
        n_features: int,
        target_index: int,
        lag: int,
        n_classes: int,
        low_tasks: Sequence[str] = LOW_TASKS,
        hidden_low: int = DEFAULT_HIDDEN_LOW,
        hidden: int = DEFAULT_HIDDEN_MULTI,
        dropout: float = DEFAULT_DROPOUT,
    ):
        super().__init__()
        low_tasks = tuple(low_tasks)
        if not low_tasks or len(set(low_tasks)) != len(low_tasks) or set(low_tasks) - {*LOW_TASKS}:
            raise ValueError(f"low_tasks must be distinct names among {LOW_TASKS}, got {low_tasks}")
        self.low_tasks = low_tasks
        self.target_index = target_index
        self.low = nn.ModuleDict(
            {
                task: DARNN(n_features, target_index, lag, 1, hidden_low, dropout)
                for task in low_tasks
            }
        )
        # The close stays at target_index: the raw features come first, the contexts after.
        n_multi = n_features + len(low_tasks) * hidden_low
        self.multi = DARNN(n_multi, target_index, lag, n_classes, hidden, dropout)

    @property
    def tasks(self) -> tuple[str, ...]:
        """The tasks trained: the low-level ones, then ``'multi'``."""
        return (*self.low_tasks, HIGH_TASK)

    def regress(self, x: torch.Tensor, task: str) -> torch.Tensor:
        """Prediction (B,) of low-level ``task`` for the bar after each window x (B, T, F)."""
        return self.low[task](x).squeeze(1)

    def multi_input(self, x: torch.Tensor) -> torch.Tensor:
        """DARNN_multi's input (B, T, F + k·m): the raw features, then each low-level module's
        context vectors c_1 … c_T."""
        contexts = [self.low[task].run(x).context for task in self.low_tasks]
        return torch.cat([x, *contexts], dim=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits (B, n_classes), no softmax, of the movement after each window x (B, T, F)."""
        return self.multi(self.multi_input(x))

    def task_parameters(self, task: str) -> list[nn.Parameter]:
        """The parameters the loss of ``task`` depends on (what its optimiser steps).

        A low-level task: its own module. ``'multi'``: DARNN_multi and the low-level modules but
        their output layers (W_y, v_y), which the context vectors do not depend on.
        """
        if task in self.low_tasks:
            return list(self.low[task].parameters())
        if task != HIGH_TASK:
            raise ValueError(f"task must be one of {self.tasks}, got {task!r}")
        heads = {
            id(p)
            for module in self.low.values()
            for layer in (module.decoder.W_y, module.decoder.v_y)
            for p in layer.parameters()
        }
        shared = [p for module in self.low.values() for p in module.parameters()]
        return [*self.multi.parameters(), *(p for p in shared if id(p) not in heads)]
