"""Windows of the feature rows as torch batches, and a model's logits and probabilities.

A sample is the window of ``lag`` feature rows ending at ``dataset.ends[i]``; a batch gathers
them from one tensor view of the dataset's features (no copy of the windows is kept).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from seqpgm.market.data import MarketDataset

__all__ = ["predict_logits", "predict_proba"]


class _Windows:
    """Batches of windows gathered from the feature rows (torch views of the dataset)."""

    def __init__(self, dataset: MarketDataset, labels: np.ndarray):
        self.features = torch.from_numpy(dataset.features)
        self.ends = torch.from_numpy(dataset.ends)
        self.labels = torch.from_numpy(labels.astype(np.int64))
        self.offsets = torch.arange(1 - dataset.lag, 1)

    def batch(self, samples: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.features[self.ends[samples].unsqueeze(1) + self.offsets]
        return x, self.labels[samples]


def predict_logits(
    model: nn.Module, dataset: MarketDataset, samples: np.ndarray, batch_size: int = 2048
) -> np.ndarray:
    """Logits (N, n_classes), the softmax removed (stage 2 of §5.6.1), of ``samples`` (N,)."""
    windows = _Windows(dataset, dataset.label3)
    order = torch.from_numpy(np.asarray(samples, dtype=np.int64))
    out = []
    model.eval()
    with torch.no_grad():
        for start in range(0, order.numel(), batch_size):
            x, _ = windows.batch(order[start : start + batch_size])
            out.append(model(x))
    if not out:
        return np.zeros((0, 0), dtype=np.float32)
    return torch.cat(out).numpy()


def _softmax(logits: np.ndarray) -> np.ndarray:
    if logits.size == 0:
        return logits
    return torch.softmax(torch.from_numpy(logits), dim=1).numpy()


def predict_proba(
    model: nn.Module, dataset: MarketDataset, samples: np.ndarray, batch_size: int = 2048
) -> np.ndarray:
    """Class probabilities (N, n_classes) of ``samples`` (N,), in evaluation mode."""
    return _softmax(predict_logits(model, dataset, samples, batch_size))
