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
MMPL
    The multi-task market price learner of §5.2.1 (:mod:`.mmpl`): DARNN_trend and DARNN_volat
    regress the next close and its rolling std; DARNN_multi classifies from their per-step
    context vectors and the raw series. ``trend+multi`` and ``volat+multi`` are its ablations.
build_model
    One of them by name, with the thesis' sizes.
MRF_MODELS
    The two-stage runs of §5.6.1 (``mmpl-mrf``, ``darnn-mrf``) and the network each trains at
    stage 1; stage 2 (the sector MRF, :mod:`seqpgm.market.stage2`) is no ``nn.Module``.

Every model returns logits without the softmax; DARNN and ALSTM also return their per-step
context vectors (``run``).
"""

from __future__ import annotations

from torch import nn

from seqpgm.errors import ConfigError
from seqpgm.market.models.alstm import ALSTM
from seqpgm.market.models.darnn import DARNN
from seqpgm.market.models.lstm import LSTM
from seqpgm.market.models.mmpl import (
    DEFAULT_DROPOUT,
    DEFAULT_HIDDEN_LOW,
    DEFAULT_HIDDEN_MULTI,
    MMPL,
    VARIANTS,
)

__all__ = [
    "ALSTM",
    "BASELINES",
    "DARNN",
    "DEFAULT_HIDDEN",
    "LSTM",
    "MMPL",
    "MMPL_MODELS",
    "MODELS",
    "MRF_MODELS",
    "RUN_MODELS",
    "build_model",
    "default_dropout",
]

BASELINES = ("lstm", "alstm", "darnn")
MMPL_MODELS = tuple(VARIANTS)
"""MMPL and its two ablations (table 5.2): 'mmpl', 'trend+multi', 'volat+multi'."""
MODELS = (*BASELINES, *MMPL_MODELS)
"""The networks :func:`build_model` builds."""
MRF_MODELS = {"mmpl-mrf": "mmpl", "darnn-mrf": "darnn"}
"""Two-stage run name → its stage-1 network (MMPL+MRFs of table 5.2, and DARNN with the MRF)."""
RUN_MODELS = (*MODELS, *MRF_MODELS)
"""Every ``--model`` of ``seqpgm market train``."""
DEFAULT_HIDDEN = {
    "lstm": 64,
    "alstm": 64,
    "darnn": 128,
    **dict.fromkeys(MMPL_MODELS, DEFAULT_HIDDEN_MULTI),
}
"""Hidden sizes: 128 for DARNN as in §5.4.1 and for DARNN_multi (§5.3); the thesis gives none
for LSTM and ALSTM. MMPL's low-level modules have their own (32, ``hidden_low``)."""


def default_dropout(name: str) -> float:
    """Input dropout by default: 0.2 for MMPL (§5.6.1), 0 for the baselines (docs/deviations.md)."""
    return DEFAULT_DROPOUT if name in MMPL_MODELS else 0.0


def build_model(
    name: str,
    n_features: int,
    target_index: int,
    lag: int,
    n_classes: int,
    hidden: int | None = None,
    dropout: float | None = None,
    hidden_low: int | None = None,
) -> nn.Module:
    """Build a model by name.

    Parameters
    ----------
    name : {'lstm', 'alstm', 'darnn', 'mmpl', 'trend+multi', 'volat+multi'}
    n_features : int
        F, the close included.
    target_index : int
        Column of the close.
    lag : int
        Window length T.
    n_classes : int
    hidden : int, optional
        State size (of DARNN_multi for MMPL); :data:`DEFAULT_HIDDEN` when omitted.
    dropout : float, optional
        Input dropout; :func:`default_dropout` when omitted (0.2 for MMPL, §5.6.1; 0 else).
    hidden_low : int, optional
        State size of MMPL's low-level modules (default 32, §5.3); only for MMPL models.

    Raises
    ------
    ConfigError
        For an unknown name, ``hidden_low`` for a baseline, or DARNN / MMPL on data with no
        driving series besides the close.
    """
    if name not in MODELS:
        raise ConfigError(f"model must be one of {', '.join(MODELS)}; got {name!r}")
    if hidden_low is not None and name not in MMPL_MODELS:
        raise ConfigError(f"hidden_low applies to {', '.join(MMPL_MODELS)} only, not {name!r}")
    size = DEFAULT_HIDDEN[name] if hidden is None else hidden
    dropout = default_dropout(name) if dropout is None else dropout
    if name == "lstm":
        return LSTM(n_features, n_classes, size, dropout)
    if name == "alstm":
        return ALSTM(n_features, target_index, n_classes, size, dropout)
    if n_features < 2:
        raise ConfigError(
            f"{name} needs at least one driving series besides the close (open, high, low, "
            "volume or amount), and the data has only the close; use --model lstm or alstm"
        )
    if name == "darnn":
        return DARNN(n_features, target_index, lag, n_classes, size, dropout)
    low_size = DEFAULT_HIDDEN_LOW if hidden_low is None else hidden_low
    return MMPL(n_features, target_index, lag, n_classes, VARIANTS[name], low_size, size, dropout)
