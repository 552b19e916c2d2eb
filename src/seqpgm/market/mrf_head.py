"""The intra-clique predictor (thesis §5.2.2, §5.6.2): a sector MRF on per-stock unary features.

At every time step t there is one node per symbol present; the cliques are the industry
sectors (disjoint), each symbol weighted by its index weight renormalised over the symbols of
its sector present at t (§5.6.2: "normalize them to ensure the summation equals 1"); there are
no pairwise terms. The unary cost difference of node (t, s) is a learned linear map of its
features, d = vᵀ[φ_ts, 1] (stage 2 of §5.6.1: the stage-1 logits with the softmax removed);
the envelope (or one per sector) and v are learned by the latent structural SVM of §4.3
(:class:`~seqpgm.mrf.separable_learning.SeparableLatentSSVM`), and the prediction is the MAP
labelling (1 = up). All steps of a split form one :class:`~seqpgm.mrf.separable.SeparableBatch`
of (step, sector) cliques, labelled by one call of the closed form
(:func:`~seqpgm.mrf.separable.separable_map`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import DataError, InputError, NotFittedError
from seqpgm.mrf.envelope import LowerLinearEnvelope
from seqpgm.mrf.learning import _Estimator
from seqpgm.mrf.separable import SeparableBatch, separable_map
from seqpgm.mrf.separable_learning import SeparableLatentSSVM

if TYPE_CHECKING:
    from seqpgm.market.data.panel import Sectors

__all__ = ["SectorBatch", "SectorMRFHead", "sector_assignment", "sector_batch"]

EnvelopeSharing = Literal["shared", "per_sector"]


# -- validation at the boundary -----------------------------------------------------------------
def _mask(mask: ArrayLike | None, shape: tuple[int, int]) -> NDArray[np.bool_]:
    if mask is None:
        return np.ones(shape, dtype=bool)
    array = np.asarray(mask)
    if array.shape != shape:
        raise InputError(
            f"mask must have shape {shape} (steps, symbols) like the features, got shape "
            f"{array.shape}"
        )
    if array.dtype != bool:
        if array.dtype.kind not in "iu" or np.any((array != 0) & (array != 1)):
            raise InputError(
                f"mask must hold booleans (True where a symbol is present), got dtype {array.dtype}"
            )
        array = array.astype(bool)
    return array


def _features(features: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(features)
    if array.dtype.kind not in "biuf":
        raise InputError(f"features must hold real numbers, got dtype {array.dtype}")
    if array.ndim == 2:
        array = array[:, :, None]
    if array.ndim != 3 or 0 in array.shape:
        raise InputError(
            "features must have shape (T, S, F) (steps, symbols, features per node; (T, S) "
            f"for one feature), all ≥ 1; got shape {np.asarray(features).shape}"
        )
    return array.astype(np.float64, copy=False)


def _check_finite(features: NDArray[np.float64], mask: NDArray[np.bool_]) -> None:
    """Present nodes need finite features; absent ones may hold anything (NaN padding)."""
    bad = ~np.isfinite(features) & mask[:, :, None]
    if bad.any():
        t, s, f = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(
            f"features must be finite where mask is True; features[{t}, {s}, {f}] = "
            f"{features[t, s, f]} ({int(bad.sum())} non-finite value(s) at present nodes)"
        )


def _labels(labels: ArrayLike, mask: NDArray[np.bool_]) -> NDArray[np.int8]:
    """Labels of the present nodes, in the order of ``np.nonzero(mask)``, shape (M,)."""
    array = np.asarray(labels)
    if array.shape != mask.shape:
        raise InputError(
            f"labels must have shape {mask.shape} (steps, symbols), got shape {array.shape}"
        )
    if array.dtype.kind not in "biuf":
        raise InputError(f"labels must hold 0 (not up) and 1 (up), got dtype {array.dtype}")
    present = array[mask]
    bad = (present != 0) & (present != 1)
    if bad.any():
        t, s = (int(v) for v in np.argwhere(mask)[np.flatnonzero(bad)[0]])
        raise InputError(
            f"labels must be 0 or 1 where mask is True; labels[{t}, {s}] = {array[t, s]} "
            f"({int(bad.sum())} invalid)"
        )
    return present.astype(np.int8)


def _is_missing(value: object) -> bool:
    if value is None:
        return True
    if isinstance(value, float | np.floating):
        return math.isnan(value)
    return isinstance(value, str) and not value.strip()


def _sector_codes(sectors: Sequence[object], n_symbols: int) -> tuple[NDArray[np.int64], tuple]:
    """Sector of every symbol as codes 0 … G − 1 (in order of first appearance), and names."""
    array = np.asarray(sectors, dtype=object)
    if array.shape != (n_symbols,):
        raise InputError(
            f"sectors must hold one sector per symbol, {n_symbols} in all (the features' S), "
            f"got shape {array.shape}"
        )
    values = list(array)
    missing = [s for s, v in enumerate(values) if _is_missing(v)]
    if missing:
        raise InputError(
            f"every symbol needs a sector: sectors[{missing[0]}] is {values[missing[0]]!r} "
            f"({len(missing)} symbol(s) without one); put a symbol that belongs to no sector "
            "in a sector of its own"
        )
    names: dict[object, int] = {}
    codes = np.fromiter((names.setdefault(v, len(names)) for v in values), np.int64, n_symbols)
    return codes, tuple(names)


def _index_weights(index_weights: ArrayLike | None, n_symbols: int) -> NDArray[np.float64]:
    if index_weights is None:
        return np.ones(n_symbols)
    array = np.asarray(index_weights)
    if array.dtype.kind not in "biuf" or array.shape != (n_symbols,):
        raise InputError(
            f"index_weights must be {n_symbols} real numbers (one per symbol), got dtype "
            f"{array.dtype} and shape {array.shape}"
        )
    array = array.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(array) | (array < 0))
    if bad.size:
        raise InputError(
            f"index_weights must be finite and ≥ 0; index_weights[{bad[0]}] = {array[bad[0]]}"
        )
    return array


def sector_assignment(
    sectors: Sectors, symbols: Sequence[str]
) -> tuple[tuple[str, ...], NDArray[np.float64]]:
    """The one sector and the index weight of every symbol, from a sectors file.

    Parameters
    ----------
    sectors : Sectors
        As :func:`~seqpgm.market.read_sectors` returns it.
    symbols : sequence of str, shape (S,)
        The data's symbols, in the order of the features' second axis.

    Returns
    -------
    names : tuple of str, length S
        The sector of every symbol.
    weights : ndarray, shape (S,)
        Its weight within the sector (renormalised later over the symbols present).

    Raises
    ------
    DataError
        When a symbol is in no sector or in several (the sector MRF needs disjoint cliques).
    """
    where: dict[str, list[tuple[str, float]]] = {s: [] for s in symbols}
    for name, members, weights in zip(sectors.names, sectors.members, sectors.weights, strict=True):
        for member, weight in zip(members, weights, strict=True):
            if member in where:
                where[member].append((name, float(weight)))
    none = [s for s, found in where.items() if not found]
    if none:
        raise DataError(
            f"{len(none)} symbol(s) belong to no sector in {sectors.source} (first: "
            f"{', '.join(none[:5])}); the sector MRF needs a sector for every symbol"
        )
    several = [s for s, found in where.items() if len(found) > 1]
    if several:
        first = several[0]
        raise DataError(
            f"{len(several)} symbol(s) belong to several sectors in {sectors.source} (first: "
            f"{first} in {', '.join(n for n, _ in where[first])}); the sector MRF needs "
            "disjoint sectors"
        )
    return (
        tuple(where[s][0][0] for s in symbols),
        np.array([where[s][0][1] for s in symbols], dtype=np.float64),
    )


# -- the batch of (step, sector) cliques ----------------------------------------------------------
@dataclass(frozen=True)
class SectorBatch:
    """The (step, sector) cliques of a panel as one batch of separable MRFs.

    Attributes
    ----------
    batch : SeparableBatch
        One node per present (step, symbol), one clique per (step, sector) with a present
        symbol, one example per step with a present symbol; envelope id = sector code for
        per-sector envelopes, else 0.
    step, symbol : ndarray of int64, shape (M,)
        Position of every node in the (T, S) panel (the order of ``np.nonzero(mask)``).
    clique_step, clique_sector : ndarray of int64, shape (C,)
    n_uniform_cliques : int
        Cliques whose present members all have index weight 0: their members are weighted
        uniformly (renormalising zero weights is undefined).
    """

    batch: SeparableBatch
    step: NDArray[np.int64]
    symbol: NDArray[np.int64]
    clique_step: NDArray[np.int64]
    clique_sector: NDArray[np.int64]
    n_uniform_cliques: int


def _compact(used: NDArray[np.bool_]) -> NDArray[np.int64]:
    """New ids 0 … n − 1 of the used slots (−1 elsewhere), keeping their order."""
    return np.where(used, np.cumsum(used) - 1, -1)


def sector_batch(
    mask: NDArray[np.bool_],
    sector_codes: NDArray[np.int64],
    index_weights: NDArray[np.float64],
    *,
    per_sector_envelopes: bool = False,
    features: NDArray[np.float64] | None = None,
) -> SectorBatch:
    """Build the cliques of every step at once (validated arrays; see :class:`SectorMRFHead`).

    Parameters
    ----------
    mask : ndarray of bool, shape (T, S)
    sector_codes : ndarray of int64, shape (S,)
        Sector code 0 … G − 1 of every symbol.
    index_weights : ndarray, shape (S,)
        Index weight ≥ 0 of every symbol; the clique weights are these divided by their sum
        over the symbols of the sector present at the step (eq. 4.13, §5.6.2).
    per_sector_envelopes : bool
        One envelope id per sector instead of one shared envelope.
    features : ndarray, shape (M, F), optional
        Node features in the order of ``np.nonzero(mask)``, passed to the batch.

    Returns
    -------
    SectorBatch
    """
    n_steps = mask.shape[0]
    n_sectors = int(sector_codes.max()) + 1
    step, symbol = (a.astype(np.int64) for a in np.nonzero(mask))
    key = step * n_sectors + sector_codes[symbol]  # (step, sector) of every node
    clique_id = _compact(np.bincount(key, minlength=n_steps * n_sectors) > 0)
    clique = clique_id[key]
    keys = np.flatnonzero(clique_id >= 0)  # (C,) in clique order
    clique_step, clique_sector = keys // n_sectors, keys % n_sectors
    example = _compact(np.bincount(step, minlength=n_steps) > 0)[clique_step]
    weights = index_weights[symbol]
    totals = np.bincount(clique, weights=weights, minlength=keys.size)
    uniform = totals <= 0
    if uniform.any():
        weights = np.where(uniform[clique], 1.0, weights)
    batch = SeparableBatch(
        clique,
        weights,
        example=example,
        envelope=clique_sector if per_sector_envelopes else None,
        features=features,
        n_envelopes=n_sectors if per_sector_envelopes else 1,
    )
    return SectorBatch(batch, step, symbol, clique_step, clique_sector, int(uniform.sum()))


# -- the estimator ------------------------------------------------------------------------------
class SectorMRFHead(_Estimator):
    """Sector MRF on top of per-stock unary features (§5.2.2), learned by the LSSVM of §4.3.

    Parameters
    ----------
    learner : SeparableLatentSSVM, optional
        The learner's settings: K lines per envelope (eq. 4.16), the slack weight C (eq.
        4.34), iteration caps, tolerance, ``random_state``; it is copied at ``fit``, never
        fitted itself. None: :meth:`default_learner`. As in scikit-learn, its parameters are
        also the head's, ``head.set_params(learner__C=10.0)``.
    envelopes : {'shared', 'per_sector'}
        One envelope for all sectors (the thesis) or one per sector.
    fit_intercept : bool
        Append a constant feature, so the unary map has a bias.

    Attributes
    ----------
    learner_ : SeparableLatentSSVM
        The fitted learner (a copy of ``learner``).
    sector_names_ : tuple
        The sectors, in order of first appearance; envelope g of ``envelopes_`` is sector g
        when ``envelopes='per_sector'``.
    sector_codes_ : ndarray of int64, shape (S,)
    index_weights_ : ndarray, shape (S,)
    envelopes_ : list of LowerLinearEnvelope
        One (shared) or one per sector.
    unary_weights_ : ndarray, shape (F,)
        v of d = vᵀφ + intercept, the cost of 'up' minus the cost of 'not up'.
    intercept_ : float
        0.0 when ``fit_intercept`` is False.
    n_uniform_cliques_ : int
        Training cliques whose present members all had weight 0 (weighted uniformly).
    converged_, n_outer_, n_inner_, history_, fit_seconds_
        Of the learner.
    """

    def __init__(
        self,
        learner: SeparableLatentSSVM | None = None,
        envelopes: EnvelopeSharing = "shared",
        fit_intercept: bool = True,
    ) -> None:
        self.learner = learner
        self.envelopes = envelopes
        self.fit_intercept = fit_intercept

    @staticmethod
    def default_learner(**params: Any) -> SeparableLatentSSVM:
        """The learner of ``learner=None``: :class:`SeparableLatentSSVM` with the head's caps
        (``max_inner=1000``, ``tol=1e-4``: a sector batch has many small cliques, whose cuts
        converge slowly to the learner's own 1e-7) under ``params``."""
        return SeparableLatentSSVM(**{"max_inner": 1000, "tol": 1e-4, **params})

    def _learner(self) -> SeparableLatentSSVM:
        if self.envelopes not in ("shared", "per_sector"):
            raise InputError(f"envelopes must be 'shared' or 'per_sector', got {self.envelopes!r}")
        if self.learner is None:
            return self.default_learner()
        if not isinstance(self.learner, SeparableLatentSSVM):
            raise InputError(
                f"learner must be a SeparableLatentSSVM or None, got {type(self.learner).__name__}"
            )
        # fitted as a copy, so the given learner keeps only its settings (scikit-learn's clone)
        return SeparableLatentSSVM(**self.learner.get_params(deep=False))

    def _node_features(
        self, features: NDArray[np.float64], mask: NDArray[np.bool_]
    ) -> NDArray[np.float64]:
        present = features[mask]
        if self.fit_intercept:
            present = np.concatenate([present, np.ones((present.shape[0], 1))], axis=1)
        return present

    def fit(
        self,
        features: ArrayLike,
        labels: ArrayLike,
        sectors: Sequence[object],
        index_weights: ArrayLike | None = None,
        mask: ArrayLike | None = None,
    ) -> SectorMRFHead:
        """Learn the envelope(s) and the unary map on a split (one example per time step).

        Parameters
        ----------
        features : array_like, shape (T, S, F) or (T, S)
            Unary features of every (step, symbol), e.g. stage-1 logits; anything (NaN) where
            ``mask`` is False.
        labels : array_like of {0, 1}, shape (T, S)
            1 = up; ignored where ``mask`` is False.
        sectors : sequence, length S
            The sector of every symbol (any hashable names; None, NaN or '' is an error).
        index_weights : array_like, shape (S,), optional
            Index weight ≥ 0 of every symbol; uniform when omitted.
        mask : array_like of bool, shape (T, S), optional
            True where the symbol is present at the step (``Panel.mask``); all when omitted.

        Returns
        -------
        self

        Raises
        ------
        InputError
            For shape mismatches, non-finite features at present nodes, labels other than
            0/1, a symbol without a sector, negative or non-finite weights, or no node.

        Warns
        -----
        ConvergenceWarning
            When the learner stops at an iteration cap.
        """
        learner = self._learner()
        table = _features(features)
        present = _mask(mask, table.shape[:2])
        _check_finite(table, present)
        truth = _labels(labels, present)
        codes, names = _sector_codes(sectors, table.shape[1])
        weights = _index_weights(index_weights, table.shape[1])
        if not present.any():
            raise InputError("mask is False everywhere: there is no node to learn from")
        cliques = sector_batch(
            present,
            codes,
            weights,
            per_sector_envelopes=self.envelopes == "per_sector",
            features=self._node_features(table, present),
        )
        learner.fit(cliques.batch, truth)
        self.learner_ = learner
        self.sector_names_ = names
        self.sector_codes_ = codes
        self.index_weights_ = weights
        self.n_features_in_ = table.shape[2]
        self.envelopes_: list[LowerLinearEnvelope] = learner.envelopes_
        v = learner.unary_weights_
        self.unary_weights_ = v[: self.n_features_in_].copy()
        self.intercept_ = float(v[-1]) if self.fit_intercept else 0.0
        self.n_uniform_cliques_ = cliques.n_uniform_cliques
        self.converged_ = learner.converged_
        self.n_outer_ = learner.n_outer_
        self.n_inner_ = learner.n_inner_
        self.history_ = learner.history_
        self.fit_seconds_ = learner.fit_seconds_
        self.fit_params_ = self.get_params(deep=False)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "learner_"):
            raise NotFittedError(
                "this SectorMRFHead is not fitted yet; call fit(features, labels, sectors) first"
            )

    def _prepare(
        self, features: ArrayLike, mask: ArrayLike | None
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        self._check_fitted()
        table = _features(features)
        n_symbols = self.sector_codes_.size
        if table.shape[1:] != (n_symbols, self.n_features_in_):
            raise InputError(
                f"features must have shape (T, {n_symbols}, {self.n_features_in_}) like the "
                f"training features, got shape {table.shape}"
            )
        present = _mask(mask, table.shape[:2])
        _check_finite(table, present)
        return table, present

    def unary_diff(self, features: ArrayLike, mask: ArrayLike | None = None) -> NDArray:
        """d = vᵀφ + intercept of every (step, symbol), shape (T, S); NaN where absent."""
        table, present = self._prepare(features, mask)
        out = np.full(present.shape, np.nan)
        out[present] = table[present] @ self.unary_weights_ + self.intercept_
        return out

    def predict(self, features: ArrayLike, mask: ArrayLike | None = None) -> NDArray[np.int8]:
        """MAP labels (1 = up) of every (step, symbol), shape (T, S); −1 where absent.

        Parameters
        ----------
        features : array_like, shape (T, S, F) or (T, S)
            S and F as in ``fit``.
        mask : array_like of bool, shape (T, S), optional
        """
        table, present = self._prepare(features, mask)
        out = np.full(present.shape, -1, dtype=np.int8)
        if not present.any():
            return out
        cliques = sector_batch(
            present,
            self.sector_codes_,
            self.index_weights_,
            # as fitted: set_params after fit waits for the next fit
            per_sector_envelopes=self.fit_params_["envelopes"] == "per_sector",
        )
        # d is computed from the (T, S, F) table directly: no (M, F + 1) copy with the bias
        unary_diff = table[present] @ self.unary_weights_ + self.intercept_
        envelopes = self.envelopes_ if len(self.envelopes_) > 1 else self.envelopes_[0]
        out[present] = separable_map(unary_diff, cliques.batch, envelopes).labels
        return out

    def score(self, features: ArrayLike, labels: ArrayLike, mask: ArrayLike | None = None) -> float:
        """Accuracy over the present (step, symbol) nodes."""
        table, present = self._prepare(features, mask)
        truth = _labels(labels, present)
        return float(np.mean(self.predict(table, present)[present] == truth))
