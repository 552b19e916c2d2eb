"""The plain LSTM baseline of table 5.2 (Hochreiter and Schmidhuber 1997)."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["LSTM"]


class LSTM(nn.Module):
    """One-layer LSTM over the window; the last hidden state is mapped to class logits.

    Parameters
    ----------
    n_features : int
        Features per time step F (the close included).
    n_classes : int
        3 (down / flat / up) or 2 (not up / up).
    hidden : int
        Size of the hidden and cell state.
    dropout : float
        Dropout between the input and the LSTM (MMPL in thesis §5.6.1: 0.2; 0 for
        the baselines, see docs/deviations.md).

    Notes
    -----
    ``forward(x)`` takes ``x`` of shape (B, T, F), scaled features of the T steps of each window,
    and returns logits of shape (B, n_classes) for the step after the window.
    """

    def __init__(self, n_features: int, n_classes: int, hidden: int = 64, dropout: float = 0.0):
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.lstm = nn.LSTM(n_features, hidden, batch_first=True)
        self.head = nn.Linear(hidden, n_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits (B, n_classes) of the movement after each window x (B, T, F)."""
        _, (h_last, _) = self.lstm(self.dropout(x))
        return self.head(h_last[-1])
