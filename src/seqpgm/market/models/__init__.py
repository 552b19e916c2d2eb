"""The single-task baselines of table 5.2 (PyTorch).

Every model maps a batch of windows ``x`` of shape (B, T, F) — scaled features of T bars, the
close among them at column ``target_index`` — to logits (B, n_classes) for the bar after the
window.

LSTM
    One LSTM layer; the last hidden state feeds a linear classifier.
ALSTM
    Attention LSTM encoder-decoder (Bahdanau et al. 2014): an LSTM encoder over all features and
    DARNN's temporal attention decoder reading the close.
DARNN
    Dual-stage attention RNN (Qin et al. 2017): input attention over the driving series (every
    feature but the close), temporal attention over the encoder states.
build_model
    One of them by name, with the thesis' sizes.
"""

from __future__ import annotations

from torch import nn

from seqpgm.errors import ConfigError
from seqpgm.market.models.alstm import ALSTM
from seqpgm.market.models.darnn import DARNN
from seqpgm.market.models.lstm import LSTM

__all__ = ["ALSTM", "DARNN", "DEFAULT_HIDDEN", "LSTM", "MODELS", "build_model"]

MODELS = ("lstm", "alstm", "darnn")
DEFAULT_HIDDEN = {"lstm": 64, "alstm": 64, "darnn": 128}
"""Hidden sizes: 128 for DARNN as in §5.4.1; the thesis gives none for the other two."""


def build_model(
    name: str,
    n_features: int,
    target_index: int,
    lag: int,
    n_classes: int,
    hidden: int | None = None,
    dropout: float = 0.0,
) -> nn.Module:
    """Build a baseline by name.

    Parameters
    ----------
    name : {'lstm', 'alstm', 'darnn'}
    n_features : int
        F, the close included.
    target_index : int
        Column of the close.
    lag : int
        Window length T.
    n_classes : int
    hidden : int, optional
        State size; :data:`DEFAULT_HIDDEN` when omitted.
    dropout : float
        Input dropout (thesis §5.6.1 uses 0.2 in MMPL).

    Raises
    ------
    ConfigError
        For an unknown name, or DARNN on data with no driving series besides the close.
    """
    if name not in MODELS:
        raise ConfigError(f"model must be one of {', '.join(MODELS)}; got {name!r}")
    size = DEFAULT_HIDDEN[name] if hidden is None else hidden
    if name == "lstm":
        return LSTM(n_features, n_classes, size, dropout)
    if name == "alstm":
        return ALSTM(n_features, target_index, n_classes, size, dropout)
    if n_features < 2:
        raise ConfigError(
            "DARNN needs at least one driving series besides the close (open, high, low, volume "
            "or amount), and the data has only the close; use --model lstm or alstm"
        )
    return DARNN(n_features, target_index, lag, n_classes, size, dropout)
