"""The epochs × minibatches loop of a PPO-style update, and the averaging of its statistics.

PPO, SA and the option baselines each hand :func:`run_epochs` a flat batch and their own
per-minibatch step; the loop draws one random order of the rows per epoch from the agent's
training generator and averages what the steps report. An algorithm may call it more than
once per update, on different batches (DAC: the high and the low MDP, 5 epochs each, in a
random order): each call draws exactly ``epochs`` orders, so the generator's stream is the
same as for one call with the epochs of both.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

import torch

__all__ = ["minibatch_indices", "run_epochs"]

MinibatchStep = Callable[[dict[str, torch.Tensor]], torch.Tensor]
"""``step(minibatch) -> stats``: one optimiser step on the rows of a minibatch (each batch field
gathered), returning its statistics as a 1-D tensor (the same length at every call)."""


def minibatch_indices(
    size: int, epochs: int, minibatch_size: int, generator: torch.Generator
) -> Iterator[torch.Tensor]:
    """Row indices of each minibatch: per epoch one ``randperm(size)`` from ``generator``, cut
    into consecutive pieces of ``minibatch_size`` (the last may be shorter).

    Each epoch's order is drawn when its first minibatch is asked for, so work done between
    minibatches that draws from the same generator would come after it.
    """
    for _ in range(epochs):
        order = torch.randperm(size, generator=generator)
        for start in range(0, size, minibatch_size):
            yield order[start : start + minibatch_size]


def run_epochs(
    batch: Mapping[str, torch.Tensor],
    epochs: int,
    minibatch_size: int,
    generator: torch.Generator,
    step: MinibatchStep,
) -> torch.Tensor:
    """Run ``step`` on every minibatch of every epoch; the mean of its statistics.

    Parameters
    ----------
    batch : mapping of str to Tensor, each (B, …)
        The flat batch: the same rows B in every field. A minibatch holds each field at its
        rows (one gather per field, so packing fields side by side saves gathers).
    epochs, minibatch_size : int
        Passes over the batch and rows per minibatch.
    generator : torch.Generator
        The training generator (one ``randperm(B)`` per epoch).
    step : callable
        :data:`MinibatchStep`.

    Returns
    -------
    Tensor, float64, shape (S,)
        The statistics averaged over all minibatches (summed in float64, in order).
    """
    size = next(iter(batch.values())).shape[0]
    totals: torch.Tensor | None = None
    count = 0
    for index in minibatch_indices(size, epochs, minibatch_size, generator):
        stats = step({name: values[index] for name, values in batch.items()})
        if totals is None:
            totals = torch.zeros(stats.shape, dtype=torch.float64)
        totals += stats.detach()
        count += 1
    if totals is None:
        raise ValueError("run_epochs needs at least one epoch and one row")
    return totals / count
