"""DARNN, the dual-stage attention-based RNN of Qin et al. (2017), thesis §5.2.1.

Stage 1, the input attention encoder, weighs the n driving series at every step; stage 2,
the temporal attention decoder (shared with :class:`~seqpgm.market.models.ALSTM`), weighs the
encoder states over time and reads the target series (the close).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from seqpgm.market.models.alstm import TemporalAttentionDecoder

__all__ = ["DARNN", "DARNNPass", "InputAttentionEncoder"]


class DARNNPass(NamedTuple):
    """What one pass of :class:`DARNN` computes.

    Attributes
    ----------
    output : Tensor (B, n_outputs)
        Logits without the softmax (classification) or the value (regression, n_outputs 1).
    context : Tensor (B, T, m)
        The context vectors c_1 … c_T of the temporal attention over the encoder states
        (what MMPL's DARNN_multi reads, §5.2.1).
    alpha : Tensor (B, T, n)
        Input attention weights.
    beta : Tensor (B, T, T)
        Temporal attention weights.
    """

    output: torch.Tensor
    context: torch.Tensor
    alpha: torch.Tensor
    beta: torch.Tensor


class InputAttentionEncoder(nn.Module):
    """LSTM encoder whose input at each step is the driving series re-weighted by attention.

    With the previous encoder state (h_{t−1}, s_{t−1}) and the k-th driving series over the
    whole window x^k ∈ R^T::

        e_t^k = v_eᵀ tanh(W_e [h_{t−1}; s_{t−1}] + U_e x^k)
        α_t   = softmax_k(e_t)
        h_t   = LSTM(h_{t−1}, (α_t^1 x_t^1, …, α_t^n x_t^n))

    The tanh bounds every score by ‖v_e‖₁; leaving it out (a common bug) lets one large series
    take all the attention.

    Parameters
    ----------
    n_driving : int
        Number n of driving series.
    lag : int
        Window length T (U_e maps R^T → R^T).
    hidden : int
        Size m of the encoder state.
    """

    def __init__(self, n_driving: int, lag: int, hidden: int):
        super().__init__()
        self.lag = lag
        self.W_e = nn.Linear(2 * hidden, lag, bias=False)
        self.U_e = nn.Linear(lag, lag, bias=False)
        self.v_e = nn.Linear(lag, 1, bias=False)
        self.cell = nn.LSTMCell(n_driving, hidden)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode driving series x (B, T, n).

        Returns
        -------
        h : Tensor (B, T, m)
            Encoder states h_1..h_T.
        alpha : Tensor (B, T, n)
            Input attention weights, ``alpha[:, t, k]`` = α_t^k.
        """
        batch, steps, _ = x.shape
        ux = self.U_e(x.transpose(1, 2))  # (B, n, T): U_e x^k does not depend on t
        h = x.new_zeros(batch, self.cell.hidden_size)
        s = torch.zeros_like(h)
        states, alphas = [], []
        for t in range(steps):
            query = self.W_e(torch.cat([h, s], dim=1)).unsqueeze(1)  # (B, 1, T)
            scores = self.v_e(torch.tanh(query + ux)).squeeze(2)  # (B, n)
            alpha = torch.softmax(scores, dim=1)
            h, s = self.cell(alpha * x[:, t], (h, s))
            states.append(h)
            alphas.append(alpha)
        return torch.stack(states, dim=1), torch.stack(alphas, dim=1)


class DARNN(nn.Module):
    """Dual-stage attention RNN classifying the movement after the window.

    Parameters
    ----------
    n_features : int
        Features per time step F: the close plus at least one driving series.
    target_index : int
        Column of the close: the target series y; every other column is a driving series.
    lag : int
        Window length T.
    n_classes : int
        3 (down / flat / up) or 2 (not up / up); 1 for a regression head.
    hidden : int
        Size of the encoder and decoder states (thesis §5.4.1: 128).
    dropout : float
        Dropout between the input and the encoder (MMPL in thesis §5.6.1: 0.2; 0 for
        the baselines, see docs/deviations.md).

    Notes
    -----
    ``forward(x)`` takes ``x`` (B, T, F) and returns logits (B, n_classes) for the step after
    the window; :meth:`run` returns them with the per-step context vectors (:class:`DARNNPass`);
    :meth:`attention` returns the input (B, T, n) and temporal (B, T, T) weights.
    """

    def __init__(
        self,
        n_features: int,
        target_index: int,
        lag: int,
        n_classes: int,
        hidden: int = 128,
        dropout: float = 0.0,
    ):
        super().__init__()
        if n_features < 2:
            raise ValueError("DARNN needs at least one driving series besides the target")
        self.target_index = target_index
        driving = [i for i in range(n_features) if i != target_index]
        self.register_buffer("driving", torch.tensor(driving, dtype=torch.long), persistent=False)
        self.dropout = nn.Dropout(dropout)
        self.encoder = InputAttentionEncoder(len(driving), lag, hidden)
        self.decoder = TemporalAttentionDecoder(hidden, hidden, n_classes)

    def run(self, x: torch.Tensor) -> DARNNPass:
        """Output, per-step context vectors and both attentions for windows x (B, T, F)."""
        h, alpha = self.encoder(self.dropout(x.index_select(2, self.driving)))
        out, context, beta = self.decoder(h, x[:, :, self.target_index])
        return DARNNPass(out, context, alpha, beta)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits (B, n_classes), no softmax, of the movement after each window x (B, T, F)."""
        return self.run(x).output

    @torch.no_grad()
    def attention(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Input attention α (B, T, n) and temporal attention β (B, T, T) for windows x."""
        result = self.run(x)
        return result.alpha, result.beta
