"""Running mean / standard deviation observation normaliser (part of an agent's state)."""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

__all__ = ["RunningNormalizer"]


class RunningNormalizer:
    """Normalises observations by a running mean and variance, then clips to ±``clip``.

    Statistics are kept in float64 and merged batch-wise (Chan et al.'s parallel algorithm), so
    one update per vector-env step costs a few array operations.

    Parameters
    ----------
    shape : tuple of int
        Observation shape.
    clip : float
        Normalised values are clipped to [−clip, clip] (10, as the author's code).
    epsilon : float
        Added to the variance before the square root.
    """

    def __init__(self, shape: tuple[int, ...], clip: float = 10.0, epsilon: float = 1e-8) -> None:
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = 1e-4
        self.clip = clip
        self.epsilon = epsilon

    def update(self, batch: NDArray[np.floating]) -> None:
        """Merge a batch of observations, shape (B, *shape), into the statistics."""
        batch_mean = batch.mean(axis=0)
        batch_var = batch.var(axis=0)
        n = batch.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean = self.mean + delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.var = m2 / total
        self.count = total

    def normalize(self, obs: NDArray[np.floating]) -> NDArray[np.float32]:
        """(obs − mean) / sqrt(var + ε), clipped; float32."""
        scaled = (obs - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def state_dict(self) -> dict[str, torch.Tensor | float]:
        """Tensors and floats only, so checkpoints load with ``weights_only=True``."""
        return {
            "mean": torch.from_numpy(self.mean.copy()),
            "var": torch.from_numpy(self.var.copy()),
            "count": float(self.count),
            "clip": float(self.clip),
            "epsilon": float(self.epsilon),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor | float]) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.mean = state["mean"].numpy().astype(np.float64).copy()  # type: ignore[union-attr]
        self.var = state["var"].numpy().astype(np.float64).copy()  # type: ignore[union-attr]
        self.count = float(state["count"])  # type: ignore[arg-type]
        self.clip = float(state["clip"])  # type: ignore[arg-type]
        self.epsilon = float(state["epsilon"])  # type: ignore[arg-type]
