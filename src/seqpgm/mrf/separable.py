"""Separable binary MRFs in batches, and their exact MAP in closed form (thesis §4.2, §5.2.2).

A binary MRF is *separable* when its cliques are disjoint and it has no pairwise terms: the
sector MRF of chapter 5 at every time step (§5.6.2: "we only use unary and higher order energy
function"), and the checkerboards of §4.4. Its energy (eq. 4.12 with the potentials of
eq. 4.16) splits into one independent term per clique,

    E_c(y_c) = Σ_{i∈c} d_i·y_i + ψ_c(W_c(y_c)),   d_i = U[i, 1] − U[i, 0],   W_c = Σ_{i∈c} w_i y_i,

up to the constant Σ_i U[i, 0]. Since ψ_c(W) = min_k a_k·W + b_k (eq. 4.16),

    min_{y_c} E_c = min_k V_k,   V_k = b_k + Σ_{i∈c} min(0, d_i + a_k·w_i):

once the active line k is fixed the problem separates over the nodes, and the labelling
y^k = {i : d_i + a_k·w_i < 0} attains V_k. The labelling of the best line is a MAP labelling:
``E_c(y^k) ≤ b_k + a_k·W_c(y^k) + d·y^k = V_k`` because ψ is below each of its lines, and
``min_k V_k ≤ min_y E_c(y)`` because E_c(y) is the minimum over k of quantities ≥ V_k.

Equivalently, y^k keeps the nodes whose unary difference per unit weight d_i / w_i lies below
−a_k: every MAP labelling found here is a prefix of the nodes sorted by d_i / w_i, and sorting
and scanning the prefix sums would find it too. The per-line form needs no sort (O(M·K) array
operations for M nodes and K lines instead of O(M log M)), handles zero weights without
division (a node of weight 0 takes label 1 iff d_i < 0) and keeps ties explicit:
a node with d_i + a_k·w_i = 0 takes label 0, and of equally good lines the first (in the
envelope's own order) is taken.

:class:`SeparableBatch` holds many such MRFs as flat arrays (every (time step, sector) clique
of a market split at once); :func:`separable_map` labels all of them in one vectorised call.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import InputError
from seqpgm.mrf.envelope import LowerLinearEnvelope, as_envelope_list, stack_lines

__all__ = ["SeparableBatch", "SeparableMap", "separable_energy", "separable_map", "solve_lines"]


def _read_only(array: NDArray) -> NDArray:
    array.flags.writeable = False
    return array


def _finite_reals(value: ArrayLike, name: str) -> NDArray[np.float64]:
    array = np.asarray(value)
    if array.dtype.kind not in "biuf":
        raise InputError(f"{name} must hold real numbers, got dtype {array.dtype}")
    array = array.astype(np.float64)
    finite = np.isfinite(array)
    if not finite.all():
        position = tuple(int(p) for p in np.argwhere(~finite)[0])
        where = ", ".join(str(p) for p in position)
        raise InputError(f"{name} must be finite; {name}[{where}] = {array[position]}")
    return array


def _indices(value: ArrayLike | None, name: str, size: int, default: int = 0) -> NDArray[np.int64]:
    """Non-negative integer ids of shape (size,); ``default`` everywhere when None."""
    if value is None:
        return np.full(size, default, dtype=np.int64)
    array = np.asarray(value)
    if array.size == 0:
        array = array.astype(np.int64)
    if array.dtype.kind not in "iu":
        raise InputError(f"{name} must hold integer ids, got dtype {array.dtype}")
    if array.shape != (size,):
        raise InputError(f"{name} must have shape ({size},), got shape {array.shape}")
    array = array.astype(np.int64)
    if array.size and array.min() < 0:
        bad = int(np.flatnonzero(array < 0)[0])
        raise InputError(f"{name} must be ≥ 0; {name}[{bad}] = {array[bad]}")
    return array


def _contiguous(ids: NDArray[np.int64], name: str, what: str) -> int:
    """The number of ids 0 … n − 1, each of which must occur (no empty id in between)."""
    n = int(ids.max()) + 1 if ids.size else 0
    counts = np.bincount(ids, minlength=n)
    empty = np.flatnonzero(counts == 0)
    if empty.size:
        raise InputError(
            f"{name} must use every id from 0 to {n - 1}: {what} {int(empty[0])} has no "
            f"member ({empty.size} empty); renumber them without gaps"
        )
    return n


class SeparableBatch:
    """Many separable binary MRFs: disjoint weighted cliques, no pairwise terms (eq. 4.12).

    Every node belongs to exactly one clique; every clique to one MRF (``example``, a training
    example of the learners) and uses one envelope (``envelope``: 0 for all when the envelope
    is shared, as in the thesis; a sector id for per-sector envelopes).

    Parameters
    ----------
    clique : array_like of int, shape (M,)
        Clique of every node, ids 0 … C − 1, each used at least once.
    weights : array_like, shape (M,), optional
        Member weights w_i^c ≥ 0; divided by their sum within each clique so that
        W_c ∈ [0, 1] (eq. 4.13). Uniform when omitted.
    example : array_like of int, shape (C,), optional
        The MRF of every clique, ids 0 … N − 1, each used. One MRF holding all cliques when
        omitted.
    envelope : array_like of int, shape (C,), optional
        The envelope of every clique, ids 0 … G − 1 (ids without a clique are allowed: an
        envelope that no clique of this batch uses). All 0 (one shared envelope) when omitted.
    features : array_like, shape (M, F), optional
        Node features that a learner maps linearly to the unary cost difference d_i
        (:class:`~seqpgm.mrf.separable_learning.SeparableLatentSSVM`); not needed for MAP.
    n_envelopes : int, optional
        G, when more envelopes exist than this batch uses (default ``max(envelope) + 1``).

    Attributes
    ----------
    clique, weights, example, envelope, features
        The validated arrays (read-only; weights normalised; features None when not given).
    n_nodes, n_cliques, n_examples, n_envelopes : int
    node_example : ndarray of int64, shape (M,)
        The MRF of every node.
    example_sizes : ndarray of int64, shape (N,)
        Nodes per MRF (the normaliser of the Hamming loss).

    Raises
    ------
    InputError
        For arrays of the wrong shape or dtype, negative or non-finite weights, a clique whose
        weights are all 0, ids with gaps, or non-finite features.
    """

    __slots__ = (
        "clique",
        "envelope",
        "example",
        "example_sizes",
        "features",
        "n_cliques",
        "n_envelopes",
        "n_examples",
        "n_nodes",
        "node_example",
        "weights",
    )

    def __init__(
        self,
        clique: ArrayLike,
        weights: ArrayLike | None = None,
        example: ArrayLike | None = None,
        envelope: ArrayLike | None = None,
        features: ArrayLike | None = None,
        n_envelopes: int | None = None,
    ) -> None:
        clique_ids = np.asarray(clique)
        if clique_ids.ndim != 1 or clique_ids.size == 0:
            raise InputError(
                f"clique must be a non-empty 1-D array (the clique of every node), got shape "
                f"{clique_ids.shape}"
            )
        clique_ids = _indices(clique_ids, "clique", clique_ids.size)
        n_nodes = clique_ids.size
        n_cliques = _contiguous(clique_ids, "clique", "clique")
        if weights is None:
            raw = np.ones(n_nodes)
        else:
            raw = _finite_reals(weights, "weights")
            if raw.shape != (n_nodes,):
                raise InputError(
                    f"weights must have shape ({n_nodes},), one per node, got shape {raw.shape}"
                )
            if np.any(raw < 0):
                bad = int(np.flatnonzero(raw < 0)[0])
                raise InputError(f"weights must be ≥ 0; weights[{bad}] = {raw[bad]}")
        totals = np.bincount(clique_ids, weights=raw, minlength=n_cliques)
        if np.any(totals <= 0):
            bad = int(np.flatnonzero(totals <= 0)[0])
            raise InputError(
                f"the weights of clique {bad} sum to 0; at least one member needs a positive "
                "weight (W_c is the weighted share of members labelled 1)"
            )
        example_ids = _indices(example, "example", n_cliques)
        n_examples = _contiguous(example_ids, "example", "example")
        envelope_ids = _indices(envelope, "envelope", n_cliques)
        used = int(envelope_ids.max()) + 1
        if n_envelopes is None:
            n_envelopes = used
        if isinstance(n_envelopes, bool) or not isinstance(n_envelopes, int | np.integer):
            raise InputError(f"n_envelopes must be an integer, got {n_envelopes!r}")
        if n_envelopes < used:
            raise InputError(
                f"n_envelopes = {n_envelopes} but envelope uses id {used - 1}; it must be ≥ {used}"
            )
        table = None
        if features is not None:
            table = _finite_reals(features, "features")
            if table.ndim == 1:
                table = table[:, None]
            if table.ndim != 2 or table.shape[0] != n_nodes:
                raise InputError(
                    f"features must have shape ({n_nodes}, F), one row per node, got shape "
                    f"{table.shape}"
                )
            table = _read_only(table)
        self.clique = _read_only(clique_ids)
        self.weights = _read_only(raw / totals[clique_ids])
        self.example = _read_only(example_ids)
        self.envelope = _read_only(envelope_ids)
        self.features = table
        self.n_nodes = n_nodes
        self.n_cliques = n_cliques
        self.n_examples = n_examples
        self.n_envelopes = int(n_envelopes)
        self.node_example = _read_only(example_ids[clique_ids])
        self.example_sizes = _read_only(np.bincount(self.node_example, minlength=n_examples))

    def __repr__(self) -> str:
        features = "" if self.features is None else f", n_features={self.features.shape[1]}"
        return (
            f"SeparableBatch(n_nodes={self.n_nodes}, n_cliques={self.n_cliques}, "
            f"n_examples={self.n_examples}, n_envelopes={self.n_envelopes}{features})"
        )

    def clique_values(self, labels: NDArray[np.integer]) -> NDArray[np.float64]:
        """W_c(y_c) = Σ_{i∈c} w_i^c y_i of every clique (eq. 4.13), shape (C,)."""
        return np.bincount(self.clique, weights=self.weights * labels, minlength=self.n_cliques)

    def check_labels(self, labels: ArrayLike, name: str = "labels") -> NDArray[np.int8]:
        """Validate one label in {0, 1} per node; returned as int8, shape (M,)."""
        array = np.asarray(labels)
        if array.shape != (self.n_nodes,):
            raise InputError(
                f"{name} must have shape ({self.n_nodes},), one label per node, got shape "
                f"{array.shape}"
            )
        if array.dtype.kind not in "biuf":
            raise InputError(f"{name} must hold the labels 0 and 1, got dtype {array.dtype}")
        bad = np.flatnonzero((array != 0) & (array != 1))
        if bad.size:
            raise InputError(
                f"{name} must hold only 0 and 1; {name}[{bad[0]}] = {array[bad[0]]} "
                f"({bad.size} invalid values)"
            )
        return array.astype(np.int8)

    def check_unary_diff(self, unary_diff: ArrayLike) -> NDArray[np.float64]:
        """Validate d_i = U[i, 1] − U[i, 0], one finite value per node, shape (M,)."""
        d = _finite_reals(unary_diff, "unary_diff")
        if d.shape != (self.n_nodes,):
            raise InputError(
                f"unary_diff must have shape ({self.n_nodes},), the cost of label 1 minus the "
                f"cost of label 0 of every node, got shape {d.shape}"
            )
        return d


@dataclass(frozen=True)
class SeparableMap:
    """What :func:`separable_map` returns.

    Attributes
    ----------
    labels : ndarray of int8, shape (M,)
        A MAP labelling of every node.
    line : ndarray of int64, shape (C,)
        The line k of each clique's envelope that the labelling was read from (an active line
        at the optimum), in the order the envelope lists its lines.
    energy : ndarray, shape (C,)
        min E_c = Σ_{i∈c} d_i y_i + ψ_c(W_c) of every clique, relative to the labelling all 0
        without its envelope (the constant Σ_i U[i, 0] is left out).
    """

    labels: NDArray[np.int8]
    line: NDArray[np.int64]
    energy: NDArray[np.float64]


def _line_table(
    batch: SeparableBatch, envelopes: LowerLinearEnvelope | Sequence[LowerLinearEnvelope]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(G, K_max) slopes and intercepts, one row per envelope id, padded with 0·W + ∞."""
    return stack_lines(as_envelope_list(envelopes, batch.n_envelopes))


def solve_lines(
    unary_diff: NDArray[np.float64],
    weights: NDArray[np.float64],
    clique: NDArray[np.int64],
    n_cliques: int,
    slopes: NDArray[np.float64],
    intercepts: NDArray[np.float64],
    clique_row: NDArray[np.int64] | None = None,
) -> SeparableMap:
    """The closed form on flat arrays: min_k b_k + Σ_{i∈c} min(0, d_i + a_k·w_i) per clique.

    Parameters
    ----------
    unary_diff, weights, clique : ndarray, shape (M,)
        d_i, w_i^c and the clique of every member (any order; normalised weights).
    n_cliques : int
    slopes, intercepts : ndarray, shape (R, K)
        Lines of R envelopes (rows padded with intercept +∞ never win).
    clique_row : ndarray of int64, shape (C,), optional
        The row of each clique; all row 0 when None (one shared envelope).

    Returns
    -------
    SeparableMap
    """
    n_lines = slopes.shape[1]
    node_row = None if clique_row is None else clique_row[clique]
    values = np.empty((n_cliques, n_lines))
    for k in range(n_lines):  # a loop over the K lines; every line is one pass over the nodes
        slope = slopes[0, k] if node_row is None else slopes[node_row, k]
        gain = np.minimum(unary_diff + slope * weights, 0.0)
        intercept = intercepts[0, k] if clique_row is None else intercepts[clique_row, k]
        values[:, k] = np.bincount(clique, weights=gain, minlength=n_cliques) + intercept
    line = np.argmin(values, axis=1)
    best = values[np.arange(n_cliques), line]
    rows = np.zeros(n_cliques, dtype=np.int64) if clique_row is None else clique_row
    chosen = slopes[rows, line][clique]
    # the same expression as the gain above, so each node's label agrees with the value kept
    labels = (unary_diff + chosen * weights < 0).astype(np.int8)
    return SeparableMap(labels=labels, line=line, energy=best)


def separable_map(
    unary_diff: ArrayLike,
    batch: SeparableBatch,
    envelopes: LowerLinearEnvelope | Sequence[LowerLinearEnvelope],
) -> SeparableMap:
    """Exact MAP of every MRF of a batch at once (eq. 4.14 for separable MRFs, closed form).

    Parameters
    ----------
    unary_diff : array_like, shape (M,)
        d_i = U[i, 1] − U[i, 0]: the cost of label 1 minus the cost of label 0 of every node.
    batch : SeparableBatch
    envelopes : LowerLinearEnvelope or sequence of them
        ψ of eq. 4.16: one envelope for all cliques, or one per envelope id
        (``batch.n_envelopes`` of them). Slopes and intercepts of any sign; redundant lines
        are allowed (they never lower the minimum).

    Returns
    -------
    SeparableMap
        Labels (M,), the line read per clique and each clique's minimum energy. Of several
        MAP labellings the one returned gives label 0 to nodes with d_i + a_k·w_i = 0 for
        the first optimal line k.

    Notes
    -----
    O(M·K) vectorised work and O(M + C·K) memory; see the module docstring for why it is
    exact.
    """
    d = batch.check_unary_diff(unary_diff)
    slopes, intercepts = _line_table(batch, envelopes)
    clique_row = batch.envelope if slopes.shape[0] > 1 else None
    return solve_lines(
        d, batch.weights, batch.clique, batch.n_cliques, slopes, intercepts, clique_row
    )


def separable_energy(
    unary_diff: ArrayLike,
    batch: SeparableBatch,
    envelopes: LowerLinearEnvelope | Sequence[LowerLinearEnvelope],
    labels: ArrayLike,
) -> NDArray[np.float64]:
    """E_c(y_c) = Σ_{i∈c} d_i y_i + ψ_c(W_c(y_c)) of every clique, shape (C,).

    The energy of eq. 4.12 (no pairwise terms) less the constant Σ_i U[i, 0]; summing the
    cliques of one MRF and adding that constant gives :meth:`BinaryMRF.energy`.
    """
    d = batch.check_unary_diff(unary_diff)
    y = batch.check_labels(labels)
    slopes, intercepts = _line_table(batch, envelopes)
    rows = batch.envelope if slopes.shape[0] > 1 else np.zeros(batch.n_cliques, dtype=np.int64)
    values = batch.clique_values(y)
    potentials = np.min(values[:, None] * slopes[rows] + intercepts[rows], axis=1)
    return np.bincount(batch.clique, weights=d * y, minlength=batch.n_cliques) + potentials
