"""The attention LSTM encoder-decoder baseline of table 5.2 (Bahdanau et al. 2014).

The decoder here is the temporal attention decoder of DARNN (Qin et al. 2017), which DARNN
shares: ALSTM is DARNN without the input attention, so the two rows of table 5.2 differ by
exactly that stage.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

__all__ = ["ALSTM", "ALSTMPass", "TemporalAttentionDecoder"]


class ALSTMPass(NamedTuple):
    """What one pass of :class:`ALSTM` computes.

    Attributes
    ----------
    output : Tensor (B, n_classes)
        Logits, without the softmax.
    context : Tensor (B, T, m)
        The decoder's context vectors c_1 … c_T over the encoder states.
    beta : Tensor (B, T, T)
        Temporal attention weights.
    """

    output: torch.Tensor
    context: torch.Tensor
    beta: torch.Tensor


class TemporalAttentionDecoder(nn.Module):
    """Temporal attention over encoder states, fed with the target series (Qin et al. 2017).

    At decoder step t = 1..T, with the previous decoder state (d_{t−1}, s′_{t−1})::

        l_t^i = v_dᵀ tanh(W_d [d_{t−1}; s′_{t−1}] + U_d h_i)     i = 1..T
        β_t   = softmax_i(l_t)
        c_t   = Σ_i β_t^i h_i
        ỹ_t   = w̃ᵀ [y_t; c_t] + b̃
        d_t   = LSTM(d_{t−1}, ỹ_t)

    and the output is ``v_yᵀ (W_y [d_T; c_T] + b_w) + b_v``. The paper feeds y_1..y_{T−1} and
    predicts y_T with x_T known; here y_1..y_T (the whole window) are fed and the output is for
    the step *after* the window, whose driving series are not known yet: feeding only y_{T−1}
    or predicting y_T would be the "target one step off" bug.

    Parameters
    ----------
    encoder_hidden : int
        Size m of the encoder states h_i.
    hidden : int
        Size p of the decoder state.
    n_outputs : int
        Number of logits (or 1 for a regression).
    """

    def __init__(self, encoder_hidden: int, hidden: int, n_outputs: int):
        super().__init__()
        m, p = encoder_hidden, hidden
        self.W_d = nn.Linear(2 * p, m, bias=False)
        self.U_d = nn.Linear(m, m, bias=False)
        self.v_d = nn.Linear(m, 1, bias=False)
        self.w_tilde = nn.Linear(m + 1, 1)
        self.cell = nn.LSTMCell(1, p)
        self.W_y = nn.Linear(p + m, p)
        self.v_y = nn.Linear(p, n_outputs)

    def forward(
        self, h: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Decode encoder states h (B, T, m) with the target series y (B, T).

        Returns
        -------
        out : Tensor (B, n_outputs)
            Logits (no softmax) or the regression value.
        context : Tensor (B, T, m)
            The context vectors c_1 … c_T, one per step (MMPL's upper module reads them as
            driving series; c_T is ``context[:, -1]``).
        beta : Tensor (B, T, T)
            Temporal attention weights, ``beta[:, t, i]`` = β_t^i.
        """
        batch, steps, _ = h.shape
        uh = self.U_d(h)  # U_d h_i does not depend on t: computed once
        d = h.new_zeros(batch, self.cell.hidden_size)
        s = torch.zeros_like(d)
        context = h.new_zeros(batch, h.shape[2])
        betas, contexts = [], []
        for t in range(steps):
            query = self.W_d(torch.cat([d, s], dim=1)).unsqueeze(1)  # (B, 1, m)
            scores = self.v_d(torch.tanh(query + uh)).squeeze(2)  # (B, T)
            beta = torch.softmax(scores, dim=1)
            context = torch.bmm(beta.unsqueeze(1), h).squeeze(1)  # (B, m)
            y_tilde = self.w_tilde(torch.cat([y[:, t : t + 1], context], dim=1))
            d, s = self.cell(y_tilde, (d, s))
            betas.append(beta)
            contexts.append(context)
        out = self.v_y(self.W_y(torch.cat([d, context], dim=1)))
        return out, torch.stack(contexts, dim=1), torch.stack(betas, dim=1)


class ALSTM(nn.Module):
    """Attention LSTM encoder-decoder: an LSTM encoder over all features, temporal attention.

    Parameters
    ----------
    n_features : int
        Features per time step F (the close included).
    target_index : int
        Column of the close in the features: the target series y the decoder reads.
    n_classes : int
        3 (down / flat / up) or 2 (not up / up).
    hidden : int
        Size of the encoder and decoder states.
    dropout : float
        Dropout between the input and the encoder LSTM (MMPL in thesis §5.6.1: 0.2; 0 for
        the baselines, see docs/deviations.md).

    Notes
    -----
    ``forward(x)`` takes ``x`` (B, T, F) and returns logits (B, n_classes) for the step after
    the window; :meth:`run` returns them with the per-step context vectors (:class:`ALSTMPass`);
    :meth:`attention` returns the temporal attention weights (B, T, T).
    """

    def __init__(
        self,
        n_features: int,
        target_index: int,
        n_classes: int,
        hidden: int = 64,
        dropout: float = 0.0,
    ):
        super().__init__()
        self.target_index = target_index
        self.dropout = nn.Dropout(dropout)
        self.encoder = nn.LSTM(n_features, hidden, batch_first=True)
        self.decoder = TemporalAttentionDecoder(hidden, hidden, n_classes)

    def run(self, x: torch.Tensor) -> ALSTMPass:
        """Logits, per-step context vectors and attention for windows x (B, T, F)."""
        h, _ = self.encoder(self.dropout(x))
        return ALSTMPass(*self.decoder(h, x[:, :, self.target_index]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits (B, n_classes), no softmax, of the movement after each window x (B, T, F)."""
        return self.run(x).output

    @torch.no_grad()
    def attention(self, x: torch.Tensor) -> torch.Tensor:
        """Temporal attention weights β (B, T, T) for windows x (B, T, F)."""
        return self.run(x).beta
