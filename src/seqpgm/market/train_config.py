"""The settings of a market training run (:class:`TrainConfig`), checked at the boundary.

Every run of ``seqpgm market train`` is a pure function of one :class:`TrainConfig` (and the
data it names): a baseline of table 5.2, MMPL (§5.2.1) or an ablation, or a two-stage model
(network, then the sector MRF, §5.6.1) with its end-to-end stage (eq. 5.1).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from seqpgm._util.keys import check_known_keys
from seqpgm.errors import ConfigError
from seqpgm.market import multitask
from seqpgm.market.data import LoadPolicy, check_zone
from seqpgm.market.indicators import FEATURE_SETS
from seqpgm.market.models import MMPL_MODELS, MRF_MODELS, RUN_MODELS, default_dropout

__all__ = ["AUTO_SECTORS", "MRF_VAL_FRACTION", "TrainConfig"]

AUTO_SECTORS = "auto"
"""``sectors`` value asking for cliques clustered from the training days' return correlations."""
MRF_VAL_FRACTION = 0.1
"""Validation share of the MRF models by default (70/10/20 with the test share of 0.2; the
author's code had a validation part too, splitting 80/10/10)."""
_MRF_DEFAULTS = {
    "mrf_lines": 10, "mrf_c": 1000.0, "mrf_envelopes": "shared", "e2e_epochs": 1, "e2e_lr": 3e-4,
}  # fmt: skip
_ENVELOPE_SHARING = ("shared", "per_sector")

_LABEL_KINDS = ("three", "binary")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on.

    Attributes
    ----------
    data : str
        Bar file or directory (see :func:`~seqpgm.market.load_bars`).
    model : {'lstm', 'alstm', 'darnn', 'mmpl', 'trend+multi', 'volat+multi', 'darnn-mrf', \
'mmpl-mrf'}
        A baseline of table 5.2, MMPL (§5.2.1), one of its ablations, or a two-stage model:
        the network, then the sector MRF on its logits (§5.2.2, §5.6.1).
    features : {'market', 'indicator'}
    sectors : str, optional
        Sectors file: checked, recorded, and used for per-sector metrics and as the MRF's
        cliques; ``'auto'``: cliques clustered from the training days' return correlations
        (:mod:`seqpgm.market.auto_sectors`). The MRF models need one.
    n_sectors : int, optional
        Clusters of ``sectors='auto'``; by default where the dendrogram's merge heights jump
        most.
    epochs : int
    lag : int
        Window length (thesis: 20).
    labels : {'three', 'binary'}
        Train on down / flat / up (the thesis' stage 1, §5.6.1) or on up / not up.
    tolerance : float
        Relative change of the close counted as flat.
    hidden : int, optional
        State size (default per model: :data:`~seqpgm.market.models.DEFAULT_HIDDEN`); for
        MMPL, that of DARNN_multi (128).
    hidden_low : int, optional
        State size of MMPL's low-level modules (default 32, §5.3); MMPL models only.
    task_weights : tuple of three floats, optional
        Proportions of trend, volat and multi steps (default 0.25, 0.25, 0.5, §5.6.1),
        renormalised over the tasks the model has; MMPL models only.
    dropout : float, optional
        Input dropout; default 0.2 for MMPL (§5.6.1) and 0 for the baselines (they train
        better without, see docs/deviations.md).
    grad_clip : float
        The gradient-norm clip (§5.6.1: 5.0).
    batch_size : int
    lr, weight_decay : float
        Adam's step size (the thesis gives none) and L2 penalty.
    test_fraction, val_fraction : float
        Days kept for testing (thesis 0.2) and for validation, the days just before the test
        days (0: none; otherwise the epoch with the best validation accuracy is the one
        evaluated). The MRF models fit stage 2 on the validation days (default 0.1, so
        70/10/20 with the default test share; the author's code split 80/10/10) and
        evaluate stage 1's last epoch: stage 1 never uses them.
    mrf_lines, mrf_c, mrf_envelopes : optional
        MRF models only: K lines per envelope (default 10), the slack weight C of eq. 4.34
        (1000) and ``'shared'`` (one envelope, the thesis) or ``'per_sector'``.
    e2e_epochs, e2e_lr : optional
        MRF models only: epochs of the end-to-end stage after stage 2 (eq. 5.1's
        sub-gradient through the unary map into the network, on the training days; default
        1, 0 skips it) and its Adam step size (3e-4).
    seed : int
    policy : dict of str to str
        :class:`~seqpgm.market.LoadPolicy` settings; the ones not given take their defaults.
    tz : str, optional
        The exchange's time zone (IANA name, e.g. ``America/New_York``): tz-aware timestamps
        are converted to its wall clock (see :func:`~seqpgm.market.data.read_bars`).
    adjust : bool
        Back-adjust open, high, low and close by the adjusted close (needs both closes).
    """

    data: str
    model: str = "darnn"
    features: str = "market"
    sectors: str | None = None
    n_sectors: int | None = None
    epochs: int = 5
    lag: int = 20
    labels: str = "three"
    tolerance: float = 0.0
    hidden: int | None = None
    hidden_low: int | None = None
    task_weights: tuple[float, float, float] | None = None
    dropout: float | None = None
    grad_clip: float = 5.0
    batch_size: int = 256
    lr: float = 3e-3
    weight_decay: float = 0.0
    test_fraction: float = 0.2
    val_fraction: float | None = None
    mrf_lines: int | None = None
    mrf_c: float | None = None
    mrf_envelopes: str | None = None
    e2e_epochs: int | None = None
    e2e_lr: float | None = None
    seed: int = 0
    policy: dict[str, str] = field(default_factory=dict)
    tz: str | None = None
    adjust: bool = False

    def __post_init__(self) -> None:
        choices = {"model": RUN_MODELS, "features": FEATURE_SETS, "labels": _LABEL_KINDS}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(
                    f"{name} must be one of {', '.join(allowed)}; got {getattr(self, name)!r}"
                )
        for name in ("epochs", "lag", "batch_size"):
            _positive_int(getattr(self, name), name)
        if self.hidden is not None:
            _positive_int(self.hidden, "hidden")
        self._check_multitask()
        self._check_mrf()
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be an integer ≥ 0, got {self.seed!r}")
        _number(self.lr, "lr", low=0.0, strict=True)
        _number(self.weight_decay, "weight_decay", low=0.0)
        _number(self.grad_clip, "grad_clip", low=0.0, strict=True)
        _number(self.tolerance, "tolerance", low=0.0)
        if self.dropout is None:
            object.__setattr__(self, "dropout", default_dropout(self.network))
        _number(self.dropout, "dropout", low=0.0, high=1.0)
        check_zone(self.tz, "tz")
        if not isinstance(self.adjust, bool):
            raise ConfigError(f"adjust must be true or false, got {self.adjust!r}")
        # Every policy spelled out, so that configs compare equal when they mean the same.
        object.__setattr__(self, "policy", LoadPolicy.parse(self.policy).to_dict())

    def _check_multitask(self) -> None:
        """The MMPL-only settings: checked, and the task weights given their default."""
        if self.network not in MMPL_MODELS:
            for name in ("hidden_low", "task_weights"):
                if getattr(self, name) is not None:
                    raise ConfigError(
                        f"{name} applies to {', '.join(MMPL_MODELS)} only, not to {self.model}"
                    )
            return
        if self.hidden_low is not None:
            _positive_int(self.hidden_low, "hidden_low")
        weights = multitask.check_task_weights(self.task_weights, self.network)
        object.__setattr__(self, "task_weights", weights)

    def _check_mrf(self) -> None:
        """The two-stage settings: checked, and given their defaults for the MRF models."""
        if self.n_sectors is not None:
            if self.sectors != AUTO_SECTORS:
                raise ConfigError(
                    f"n_sectors applies to sectors={AUTO_SECTORS!r} only, not to sectors "
                    f"{self.sectors!r}"
                )
            _positive_int(self.n_sectors, "n_sectors")
        if not self.has_mrf:
            for name in _MRF_DEFAULTS:
                if getattr(self, name) is not None:
                    raise ConfigError(
                        f"{name} applies to {', '.join(MRF_MODELS)} only, not to {self.model}"
                    )
            if self.val_fraction is None:
                object.__setattr__(self, "val_fraction", 0.0)
            return
        self._check_mrf_head()
        if self.sectors is None:
            raise ConfigError(
                f"{self.model} needs sectors, the MRF's cliques: a sectors file (symbol, "
                f"sector[, weight]) or {AUTO_SECTORS!r} to cluster them from return correlations"
            )
        if self.val_fraction is None:
            object.__setattr__(self, "val_fraction", MRF_VAL_FRACTION)
        if self.val_fraction == 0:
            raise ConfigError(
                f"{self.model} fits its MRF on the validation days, so val_fraction must be "
                f"> 0 (default {MRF_VAL_FRACTION}: 70/10/20 with test_fraction 0.2); got 0"
            )

    def _check_mrf_head(self) -> None:
        for name, default in _MRF_DEFAULTS.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, default)
        _positive_int(self.mrf_lines, "mrf_lines")
        _number(self.mrf_c, "mrf_c", low=0.0, strict=True)
        epochs = self.e2e_epochs
        if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 0:
            raise ConfigError(f"e2e_epochs must be an integer ≥ 0, got {epochs!r}")
        _number(self.e2e_lr, "e2e_lr", low=0.0, strict=True)
        if self.mrf_envelopes not in _ENVELOPE_SHARING:
            raise ConfigError(
                f"mrf_envelopes must be one of {', '.join(_ENVELOPE_SHARING)}; got "
                f"{self.mrf_envelopes!r}"
            )

    @property
    def network(self) -> str:
        """The network trained (at stage 1 for the MRF models): a name of ``MODELS``."""
        return MRF_MODELS.get(self.model, self.model)

    @property
    def has_mrf(self) -> bool:
        """True for the two-stage models (network + sector MRF)."""
        return self.model in MRF_MODELS

    @property
    def is_multitask(self) -> bool:
        """True for MMPL and its ablations (several tasks), MMPL+MRFs included."""
        return self.network in MMPL_MODELS

    def to_dict(self) -> dict[str, Any]:
        """Plain values, for JSON."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any], where: str = "config") -> TrainConfig:
        """Inverse of :meth:`to_dict`; unknown keys are a ConfigError."""
        check_known_keys(values, (f.name for f in dataclasses.fields(cls)), where)
        try:
            return cls(**values)
        except TypeError as exc:
            raise ConfigError(f"{where}: {exc}") from None

    @property
    def n_classes(self) -> int:
        """3 for three-class labels, 2 for binary."""
        return 3 if self.labels == "three" else 2

    @property
    def up_class(self) -> int:
        """Index of the 'up' logit."""
        return self.n_classes - 1


def _positive_int(value: Any, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")


def _number(
    value: Any, name: str, low: float, high: float | None = None, strict: bool = False
) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value)
    ok = ok and (value > low if strict else value >= low) and (high is None or value < high)
    if not ok:
        bound = f"{'>' if strict else '≥'} {low:g}" + (f" and < {high:g}" if high else "")
        raise ConfigError(f"{name} must be a number {bound}, got {value!r}")
