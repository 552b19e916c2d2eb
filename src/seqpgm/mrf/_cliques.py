"""The cliques of a binary MRF as flat arrays, and the energy terms every module shares.

The modules of :mod:`seqpgm.mrf` import in one direction only::

    envelope → _cliques, separable → inference → model → learning → separable_learning

This module holds what inference and the model both need: :class:`CliqueIndex` (the flat clique
arrays of one MRF structure), :class:`CliqueEnvelopes` (the one place that tells a shared
envelope from one envelope per clique) and :func:`energy`, the energy of eq. 4.12 written once
for one labelling or a batch of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from seqpgm.mrf.envelope import LowerLinearEnvelope, stack_lines

__all__ = [
    "CliqueEnvelopes",
    "CliqueIndex",
    "EnvelopeArg",
    "GraphLayout",
    "MRFLike",
    "clique_envelopes",
    "energy",
    "unary_pairwise",
]

EnvelopeArg = LowerLinearEnvelope | Sequence[LowerLinearEnvelope]


def _read_only(array: NDArray) -> NDArray:
    array.flags.writeable = False
    return array


class GraphLayout:
    """Where the auxiliary nodes of the st-graph go, for given numbers of auxiliaries per clique.

    Auxiliary nodes are laid out line by line (k-major): all cliques' first auxiliary, then all
    second ones, … (the order in which Boykov-Kolmogorov ran fastest on the checkerboards); the
    z–y edges follow the same order, line by line and member by member within a line. The
    layout depends on the structure and the counts only, so :class:`CliqueIndex` caches it.

    Attributes
    ----------
    n_lines : int
        The largest count k_max.
    aux_line, aux_clique : ndarray of int64, shape (n_aux,)
        Line k (0-based, of the clique's reduced lines) and clique of every auxiliary node.
    edge_aux : ndarray of int64, shape (n_incidences,)
        Graph node (``n_nodes`` + position among the auxiliaries) of every z–y edge.
    edge_node : ndarray of int64, shape (n_incidences,)
        MRF node of every z–y edge.
    edge_mask : ndarray of bool, shape (k_max, M), or None
        Which (line, membership) pairs have an edge; None when all do (equal counts).
    """

    __slots__ = ("aux_clique", "aux_line", "edge_aux", "edge_mask", "edge_node", "n_lines")

    def __init__(self, index: CliqueIndex, counts: NDArray[np.int64]) -> None:
        self.n_lines = int(counts.max()) if counts.size else 0
        active = np.arange(self.n_lines)[:, None] < counts[None, :]  # (k_max, C), line-major
        aux_id = np.cumsum(active.ravel()).reshape(active.shape) - 1 + index.n_nodes
        self.aux_line, self.aux_clique = (_read_only(a) for a in np.nonzero(active))
        edge_active = active[:, index.clique]  # (k_max, M)
        self.edge_mask = None if edge_active.all() else _read_only(edge_active)
        self.edge_aux = _read_only(self.select(aux_id[:, index.clique]))
        members = np.broadcast_to(index.members, edge_active.shape)
        self.edge_node = _read_only(self.select(members))

    def select(self, grid: NDArray) -> NDArray:
        """The z–y edge entries of a (k_max, M) grid (line-major), shape (n_incidences,)."""
        return grid.ravel() if self.edge_mask is None else grid[self.edge_mask]


class CliqueIndex:
    """Flat, read-only views of an MRF's cliques, built once so hot paths are array operations.

    Parameters
    ----------
    cliques : sequence of ndarray of int64
        Node indices of each clique (validated by :class:`~seqpgm.mrf.BinaryMRF`).
    weights : sequence of ndarray of float64
        Normalised member weights w_i^c of each clique, the shapes of ``cliques``.
    n_nodes : int
        Number of nodes n of the MRF.

    Attributes
    ----------
    members : ndarray of int64, shape (M,)
        The node of every clique membership, clique after clique (M = Σ_c |c|).
    weights : ndarray of float64, shape (M,)
        Its weight w_i^c.
    clique : ndarray of int64, shape (M,)
        The clique of every membership.
    starts, sizes : ndarray of int64, shape (C,)
        Position of each clique's first membership in :attr:`members`, and its size.
    n_nodes, n_cliques : int
    disjoint : bool
        True when no node belongs to two cliques.
    """

    __slots__ = (
        "_layouts",
        "clique",
        "disjoint",
        "members",
        "n_cliques",
        "n_nodes",
        "sizes",
        "starts",
        "weights",
    )

    def __init__(
        self,
        cliques: Sequence[NDArray[np.int64]],
        weights: Sequence[NDArray[np.float64]],
        n_nodes: int,
    ) -> None:
        sizes = np.fromiter((c.size for c in cliques), dtype=np.int64, count=len(cliques))
        self.n_nodes = int(n_nodes)
        self.n_cliques = len(cliques)
        self.sizes = _read_only(sizes)
        if cliques:
            self.members = _read_only(np.concatenate(cliques))
            self.weights = _read_only(np.concatenate(weights))
        else:
            self.members = _read_only(np.zeros(0, dtype=np.int64))
            self.weights = _read_only(np.zeros(0))
        self.clique = _read_only(np.repeat(np.arange(self.n_cliques), sizes))
        self.starts = _read_only(np.cumsum(sizes) - sizes)
        self.disjoint = bool(np.unique(self.members).size == self.members.size)
        self._layouts: dict[int, GraphLayout] = {}

    def values(self, labels: NDArray[np.integer]) -> NDArray[np.float64]:
        """W_c(y_c) = Σ_{i∈c} w_i^c y_i of every clique (eq. 4.13).

        Parameters
        ----------
        labels : ndarray of {0, 1}, shape (n,) or (B, n)
            One labelling, or a batch of B labellings.

        Returns
        -------
        ndarray, shape (C,) or (B, C)
        """
        if labels.ndim == 1:
            return np.bincount(
                self.clique, weights=self.weights * labels[self.members], minlength=self.n_cliques
            )
        membership = np.zeros((self.n_nodes, self.n_cliques))
        np.add.at(membership, (self.members, self.clique), self.weights)
        return labels @ membership

    def layout(self, counts: NDArray[np.int64]) -> GraphLayout:
        """The st-graph layout for ``counts[c]`` auxiliary nodes in clique c, shape (C,).

        Cached when every clique has the same count (a shared envelope), the case learners hit
        at every iteration.
        """
        if counts.size and np.all(counts == counts[0]):
            key = int(counts[0])
            cached = self._layouts.get(key)
            if cached is None:
                cached = self._layouts[key] = GraphLayout(self, counts)
            return cached
        return GraphLayout(self, counts)


class CliqueEnvelopes:
    """The potential of every clique as line arrays: one envelope shared, or one per clique.

    This is the one place that tells the two cases apart: a shared envelope is stored as a single
    row that broadcasts over the cliques (no copy per clique), per-clique envelopes as one row per
    clique, padded with the line 0·W + ∞ (:func:`~seqpgm.mrf.envelope.stack_lines`).

    Parameters
    ----------
    envelopes : list of LowerLinearEnvelope
        One per clique (a shared envelope repeated, as :meth:`BinaryMRF.envelopes` gives it);
        at least one.

    Attributes
    ----------
    envelopes : list of LowerLinearEnvelope
    shared : LowerLinearEnvelope or None
        The envelope when all cliques share the same object, else None.
    slopes, intercepts : ndarray, shape (R, K_max)
        R = 1 for a shared envelope, else C.
    n_lines : ndarray of int64, shape (R,)
        The number of lines of each row (without the padding).
    """

    __slots__ = ("envelopes", "intercepts", "n_lines", "shared", "slopes")

    def __init__(self, envelopes: list[LowerLinearEnvelope]) -> None:
        first = envelopes[0]
        self.envelopes = envelopes
        self.shared = first if all(e is first for e in envelopes) else None
        if self.shared is not None:
            self.slopes, self.intercepts = first.a[None, :], first.b[None, :]
            self.n_lines = np.array([first.n_lines], dtype=np.int64)
        else:
            self.slopes, self.intercepts = stack_lines(envelopes)
            self.n_lines = np.array([e.n_lines for e in envelopes], dtype=np.int64)

    def rows(self, cliques: NDArray[np.int64]) -> NDArray[np.int64] | int:
        """Row of :attr:`slopes` of each given clique: 0 for a shared envelope."""
        return 0 if self.shared is not None else cliques

    def potentials(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """ψ_c(W_c) = min_k a_k·W_c + b_k of every clique, shape of ``values`` (…, C)."""
        return np.min(values[..., None] * self.slopes + self.intercepts, axis=-1)

    def latent(self, values: NDArray[np.float64]) -> NDArray[np.int8]:
        """z of every clique by eq. 4.28, shape (C, K_max − 1), padded with 0."""
        if self.shared is not None:
            return self.shared.latent(values)
        aux = np.zeros((len(self.envelopes), int(self.n_lines.max()) - 1), dtype=np.int8)
        for row, (env, value) in enumerate(zip(self.envelopes, values, strict=True)):
            aux[row, : env.n_lines - 1] = env.latent([value])[0]
        return aux

    def reduced(self) -> CliqueEnvelopes:
        """The same potentials without redundant lines; each distinct envelope reduced once."""
        cache: dict[int, LowerLinearEnvelope] = {}
        reduced = []
        for env in self.envelopes:
            red = cache.get(id(env))
            if red is None:
                red = cache[id(env)] = env.reduced()
            reduced.append(red)
        return CliqueEnvelopes(reduced)


class MRFLike(Protocol):
    """What inference reads of a :class:`~seqpgm.mrf.BinaryMRF` (its public attributes)."""

    unary: NDArray[np.float64]
    edges: NDArray[np.int64]
    edge_weights: NDArray[np.float64]
    grid_shape: tuple[int, int] | None

    @property
    def clique_index(self) -> CliqueIndex: ...

    @property
    def n_nodes(self) -> int: ...

    @property
    def n_edges(self) -> int: ...

    @property
    def n_cliques(self) -> int: ...

    @property
    def is_separable(self) -> bool: ...

    def envelopes(self, envelope: object) -> list[LowerLinearEnvelope]: ...

    def check_labels(self, labels: object, name: str = "labels") -> NDArray[np.int8]: ...


def unary_pairwise(
    mrf: MRFLike, labels: NDArray[np.integer]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """ψ^unary = Σ_i U[i, y_i] and ψ^pairwise = Σ_(i,j) w_ij·[y_i ≠ y_j] (eq. 4.12).

    Parameters
    ----------
    mrf : BinaryMRF
    labels : ndarray of {0, 1}, shape (n,) or (B, n)

    Returns
    -------
    unary, pairwise : ndarray, shape () or (B,)
    """
    unary = mrf.unary[np.arange(mrf.n_nodes), labels].sum(axis=-1)
    if not mrf.n_edges:
        return unary, np.zeros_like(unary)
    differ = labels[..., mrf.edges[:, 0]] != labels[..., mrf.edges[:, 1]]
    return unary, np.where(differ, mrf.edge_weights, 0.0).sum(axis=-1)


def energy(
    mrf: MRFLike, labels: NDArray[np.integer], lines: CliqueEnvelopes | None
) -> NDArray[np.float64]:
    """E(y) of eq. 4.12 for one labelling (n,) or a batch (B, n); shape () or (B,).

    ``lines`` holds the clique potentials (None when the MRF has no cliques).
    """
    unary, pairwise = unary_pairwise(mrf, labels)
    total = unary + pairwise
    if lines is not None:
        total = total + lines.potentials(mrf.clique_index.values(labels)).sum(axis=-1)
    return total


def clique_envelopes(envelopes: list[LowerLinearEnvelope]) -> CliqueEnvelopes | None:
    """:class:`CliqueEnvelopes` of a validated envelope list, None for an MRF without cliques."""
    return CliqueEnvelopes(envelopes) if envelopes else None
