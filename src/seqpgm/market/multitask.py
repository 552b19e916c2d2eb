"""Multi-task training of MMPL (thesis §5.6.1): proportional task sampling, a loss and an
optimiser per task.

"After a backward pass completed, we randomly sample a new task as well as its batch data as
the next task to be trained. In practice, we use a proportion of [0.25, 0.25, 0.5]" (§5.6.1,
after Søgaard and Goldberg 2016). So every step of an epoch draws its task independently with
those probabilities (renormalised over the tasks a model has: an ablation drops one low-level
task) and trains that task alone:

* trend, volat: MSE of the low-level module's prediction against the z-scored target (§5.2.1);
* multi: the negative log-likelihood of DARNN_multi's softmax (stage 1 of §5.6.1, three classes
  by default), back-propagated into the low-level modules through their context vectors.

Each task has its own Adam over the parameters its loss depends on
(:meth:`~seqpgm.market.models.MMPL.task_parameters`), and the gradient norm of those
parameters is clipped at ``grad_clip`` (§5.6.1: 5.0) before its step.

An epoch has as many steps as make the classification task see every training sample once in
expectation: round(n_batches / p_multi) steps. Each task takes its batches from its own
permutations of the training samples, cycled, so each task also sees the samples in turn.
The task sequence and the permutations of epoch e come from one generator seeded by
(seed, e): an interrupted epoch is re-planned identically on resume.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from seqpgm._util.interrupt import StopRequest
from seqpgm.errors import ConfigError
from seqpgm.market._epoch_stop import EpochStopError
from seqpgm.market.data.targets import TARGETS
from seqpgm.market.models.mmpl import DEFAULT_TASK_WEIGHTS, HIGH_TASK, MMPL, TASKS, VARIANTS

__all__ = [
    "EpochPlan",
    "EpochResult",
    "TaskOptimizers",
    "check_task_weights",
    "epoch_plan",
    "parse_task_weights",
    "plan_length",
    "task_loss",
    "task_probabilities",
    "train_epoch",
]

Batch = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def check_task_weights(weights: Any, model: str) -> tuple[float, float, float]:
    """Validate the task weights (trend, volat, multi) of ``model``.

    Parameters
    ----------
    weights : sequence of three numbers, or None
        Proportions of steps of each task; None gives :data:`DEFAULT_TASK_WEIGHTS`. They need
        not sum to 1. The task an ablation lacks is ignored (its weight may be anything ≥ 0).
    model : {'mmpl', 'trend+multi', 'volat+multi'}

    Returns
    -------
    tuple of float
        The weights as given.

    Raises
    ------
    ConfigError
        For anything but three finite numbers ≥ 0 with a weight > 0 for every task the model
        trains.
    """
    if weights is None:
        return DEFAULT_TASK_WEIGHTS
    shown = ", ".join(TASKS)
    if isinstance(weights, str | bytes) or not isinstance(weights, Sequence) or len(weights) != 3:
        raise ConfigError(f"task_weights must be three numbers ({shown}), got {weights!r}")
    for name, value in zip(TASKS, weights, strict=True):
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not (number and math.isfinite(value) and value >= 0):
            raise ConfigError(
                f"task_weights: the weight of {name} must be a finite number ≥ 0, got {value!r}"
            )
    trained = (*VARIANTS[model], HIGH_TASK)
    for name, value in zip(TASKS, weights, strict=True):
        if name in trained and value == 0:
            hint = (
                f"; --model {'volat' if name == 'trend' else 'trend'}+multi leaves it out"
                if name != HIGH_TASK and model == "mmpl"
                else ""
            )
            raise ConfigError(
                f"task_weights: {model} trains {name}, so its weight must be > 0, got 0{hint}"
            )
    return tuple(float(v) for v in weights)  # type: ignore[return-value]


def parse_task_weights(text: str) -> tuple[float, float, float]:
    """Parse ``'0.25,0.25,0.5'`` (trend, volat, multi) from the command line.

    Raises
    ------
    ConfigError
        When the text is not three comma-separated numbers.
    """
    parts = [p.strip() for p in text.split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3:
        raise ConfigError(
            f"--task-weights must be three comma-separated numbers for {', '.join(TASKS)} "
            f"(e.g. 0.25,0.25,0.5), got {text!r}"
        )
    return values  # type: ignore[return-value]


def task_probabilities(weights: Sequence[float], model: str) -> dict[str, float]:
    """The probability of each task ``model`` trains: its weights renormalised to sum 1."""
    trained = (*VARIANTS[model], HIGH_TASK)
    chosen = {name: float(w) for name, w in zip(TASKS, weights, strict=True) if name in trained}
    total = sum(chosen.values())
    return {name: w / total for name, w in chosen.items()}


def plan_length(n_train: int, batch_size: int, probabilities: dict[str, float]) -> int:
    """Steps of an epoch, round(⌈n_train / batch_size⌉ / p_multi) and at least 1."""
    return max(1, round(-(-n_train // batch_size) / probabilities[HIGH_TASK]))


@dataclass(frozen=True)
class EpochPlan:
    """The steps of one epoch: which task each trains, on which samples.

    Attributes
    ----------
    tasks : tuple of str
        The model's tasks; ``task_of_step`` indexes them.
    task_of_step : Tensor of int64, shape (S,)
    rank : Tensor of int64, shape (S,)
        How many steps of the same task come before each step.
    orders : dict of str to Tensor of int64
        Per task, its sample indices in the order its batches take them.
    batch_size : int
    """

    tasks: tuple[str, ...]
    task_of_step: torch.Tensor
    rank: torch.Tensor
    orders: dict[str, torch.Tensor]
    batch_size: int

    def __len__(self) -> int:
        return int(self.task_of_step.numel())

    def step(self, index: int) -> tuple[str, torch.Tensor]:
        """Task and sample indices (B,) of step ``index``."""
        task = self.tasks[int(self.task_of_step[index])]
        start = int(self.rank[index]) * self.batch_size
        return task, self.orders[task][start : start + self.batch_size]


def epoch_plan(
    train_idx: torch.Tensor,
    batch_size: int,
    probabilities: dict[str, float],
    generator: torch.Generator,
) -> EpochPlan:
    """Draw the steps of one epoch: each step's task i.i.d. from ``probabilities``.

    Parameters
    ----------
    train_idx : Tensor of int64, shape (n,)
        The training samples.
    batch_size : int
    probabilities : dict of str to float
        Task → probability (summing to 1), ``'multi'`` among them; the order of the keys is
        the order of :attr:`EpochPlan.tasks`.
    generator : torch.Generator
        Source of the task draws and the permutations.

    Returns
    -------
    EpochPlan
        round(⌈n / batch_size⌉ / p_multi) steps (at least 1).
    """
    tasks = tuple(probabilities)
    n = train_idx.numel()
    n_steps = plan_length(n, batch_size, probabilities)
    weights = torch.tensor([probabilities[t] for t in tasks], dtype=torch.float64)
    task_of_step = torch.multinomial(weights, n_steps, replacement=True, generator=generator)
    rank = torch.zeros(n_steps, dtype=torch.int64)
    orders = {}
    for k, task in enumerate(tasks):
        mine = task_of_step == k
        count = int(mine.sum())
        rank[mine] = torch.arange(count)
        passes = max(1, -(-count * batch_size // max(n, 1)))
        orders[task] = torch.cat(
            [train_idx[torch.randperm(n, generator=generator)] for _ in range(passes)]
        )
    return EpochPlan(tasks, task_of_step, rank, orders, batch_size)


def task_loss(
    model: MMPL, task: str, x: torch.Tensor, labels: torch.Tensor, targets: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The loss of ``task`` on one batch, and the logits when it is the classification.

    Parameters
    ----------
    model : MMPL
    task : {'trend', 'volat', 'multi'}
    x : Tensor (B, T, F)
        Windows.
    labels : Tensor of int64 (B,)
        Class of the bar after each window.
    targets : Tensor (B, 2)
        Scaled regression targets, columns :data:`~seqpgm.market.data.TARGETS`.

    Returns
    -------
    loss : Tensor, scalar
        MSE for a regression task (§5.2.1), NLL of the softmax for ``'multi'`` (§5.6.1).
    logits : Tensor (B, n_classes) or None
    """
    if task == HIGH_TASK:
        logits = model(x)
        return nn.functional.nll_loss(torch.log_softmax(logits, dim=1), labels), logits
    prediction = model.regress(x, task)
    return nn.functional.mse_loss(prediction, targets[:, TARGETS.index(task)]), None


class TaskOptimizers:
    """One Adam per task, each over the parameters its loss depends on.

    ``state_dict`` / ``load_state_dict`` hold all of them, so a checkpoint stores one entry.
    """

    def __init__(self, model: MMPL, lr: float, weight_decay: float = 0.0):
        self.parameters = {task: model.task_parameters(task) for task in model.tasks}
        self.optimizers = {
            task: torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
            for task, params in self.parameters.items()
        }

    def __getitem__(self, task: str) -> torch.optim.Optimizer:
        return self.optimizers[task]

    def state_dict(self) -> dict[str, Any]:
        """Each task's Adam state, by task."""
        return {task: opt.state_dict() for task, opt in self.optimizers.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`; the tasks must be the same."""
        if set(state) != set(self.optimizers):
            raise KeyError(
                f"optimiser states for tasks {sorted(state)}, expected {sorted(self.optimizers)}"
            )
        for task, opt in self.optimizers.items():
            opt.load_state_dict(state[task])


@dataclass(frozen=True)
class EpochResult:
    """What a multi-task epoch reports.

    ``loss`` and ``accuracy`` are those of the classification task over its steps; ``extra``
    holds ``train_loss_<task>`` and ``steps_<task>`` for every task (for curves.csv).
    """

    loss: float
    accuracy: float
    extra: dict[str, float]


def _summary(
    plan: EpochPlan, sums: dict[str, float], seen: dict[str, int], correct: int
) -> EpochResult:
    counts = torch.bincount(plan.task_of_step, minlength=len(plan.tasks)).tolist()
    extra: dict[str, float] = {}
    for task, steps in zip(plan.tasks, counts, strict=True):
        extra[f"train_loss_{task}"] = sums[task] / max(1, seen[task])
        extra[f"steps_{task}"] = int(steps)
    n = max(1, seen[HIGH_TASK])
    return EpochResult(sums[HIGH_TASK] / n, correct / n, extra)


def train_epoch(
    model: MMPL,
    optimizers: TaskOptimizers,
    batch: Batch,
    targets: torch.Tensor,
    plan: EpochPlan,
    grad_clip: float,
    stop: StopRequest,
    partial: dict[str, Any] | None = None,
    desc: str = "",
    progress: bool = False,
) -> EpochResult:
    """Train the steps of ``plan`` from step ``partial['batch']`` on (0 without ``partial``).

    The caller seeds torch's global RNG (the dropout masks) before a fresh epoch; ``partial``
    restores it.

    Parameters
    ----------
    model : MMPL
    optimizers : TaskOptimizers
    batch : callable
        Sample indices (B,) → windows (B, T, F) and labels (B,).
    targets : Tensor (N, 2)
        Scaled regression targets of every sample.
    plan : EpochPlan
    grad_clip : float
        Largest gradient norm of a task's parameters (§5.6.1: 5.0).
    stop : StopRequest
        Looked at before every step.
    partial : dict, optional
        Progress of this epoch saved by an earlier stop.

    Raises
    ------
    EpochStopError
        When ``stop`` is set before a step: the progress so far, for the checkpoint.
    """
    from tqdm import tqdm

    model.train()
    sums = dict.fromkeys(plan.tasks, 0.0)
    seen = dict.fromkeys(plan.tasks, 0)
    first, correct = 0, 0
    if partial is not None:
        first, correct = partial["batch"], partial["correct"]
        sums.update(partial["task_loss"])
        seen.update(partial["task_samples"])
        torch.set_rng_state(partial["rng"])
    bar = tqdm(
        range(first, len(plan)),
        desc=desc,
        unit="step",
        total=len(plan),
        initial=first,
        leave=False,
        disable=None if progress else True,
        file=sys.stderr,
    )
    for index in bar:
        if stop.signal_number is not None:
            bar.close()
            done = {"batch": index, "task_loss": sums, "task_samples": seen, "correct": correct}
            raise EpochStopError(
                {**done, "rng": torch.get_rng_state()} if index else None, stop.signal_number
            )
        task, samples = plan.step(index)
        x, labels = batch(samples)
        model.zero_grad(set_to_none=True)  # a step's gradient is its own task's only
        loss, logits = task_loss(model, task, x, labels, targets[samples])
        loss.backward()
        nn.utils.clip_grad_norm_(optimizers.parameters[task], grad_clip)
        optimizers[task].step()
        sums[task] += float(loss.detach()) * labels.numel()
        seen[task] += labels.numel()
        if logits is not None:
            correct += int((logits.detach().argmax(1) == labels).sum())
    return _summary(plan, sums, seen, correct)
