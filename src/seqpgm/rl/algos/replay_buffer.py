"""The replay buffer of the off-policy algorithms: transitions in preallocated arrays."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

__all__ = ["ReplayBuffer"]


class ReplayBuffer:
    """Transitions in preallocated numpy arrays, overwritten oldest first once full.

    Parameters
    ----------
    capacity : int
        Transitions kept.
    fields : dict of str to (shape, dtype)
        What each transition stores: name → (shape per transition, numpy dtype).

    Attributes
    ----------
    arrays : dict of str to ndarray, shape (capacity, *shape)
    position : int
        The row the next transition goes to.
    size : int
        Rows filled (≤ capacity).
    """

    def __init__(
        self, capacity: int, fields: dict[str, tuple[tuple[int, ...], type[np.generic]]]
    ) -> None:
        self.capacity = capacity
        # np.zeros reserves the memory without touching it: a large buffer costs what it holds
        self.arrays = {
            name: np.zeros((capacity, *shape), dtype=dtype)
            for name, (shape, dtype) in fields.items()
        }
        self.position = 0
        self.size = 0

    def add(self, rows: dict[str, NDArray]) -> None:
        """Append N transitions (every field (N, *shape)), wrapping around at the end."""
        count = len(next(iter(rows.values())))
        index = (self.position + np.arange(count)) % self.capacity
        for name, array in self.arrays.items():
            array[index] = rows[name]
        self.position = int((self.position + count) % self.capacity)
        self.size = min(self.size + count, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """``batch_size`` transitions drawn uniformly with replacement (indices from
        ``generator``), as tensors (batch_size, *shape)."""
        index = torch.randint(self.size, (batch_size,), generator=generator).numpy()
        return {name: torch.from_numpy(array[index]) for name, array in self.arrays.items()}

    def clear(self) -> None:
        """Forget every transition."""
        self.position = self.size = 0

    def state_dict(self) -> dict[str, Any]:
        """The filled rows (views, not copies) and the write position, for the checkpoint."""
        return {
            "capacity": self.capacity,
            "position": self.position,
            "size": self.size,
            "arrays": {n: torch.from_numpy(a[: self.size]) for n, a in self.arrays.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` into a buffer of the same capacity and fields."""
        if int(state["capacity"]) != self.capacity:
            raise ValueError(
                f"replay buffer of {state['capacity']} transitions, the agent has {self.capacity}"
            )
        if set(state["arrays"]) != set(self.arrays):
            saved, expected = sorted(state["arrays"]), sorted(self.arrays)
            raise ValueError(f"replay fields {saved}, the agent stores {expected}")
        size = int(state["size"])
        for name, array in self.arrays.items():
            array[:size] = state["arrays"][name].numpy()
        self.size, self.position = size, int(state["position"])
