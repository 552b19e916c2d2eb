"""Binary MRFs with unary, pairwise and weighted lower linear envelope potentials (eq. 4.12)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import InputError
from seqpgm.mrf.envelope import LowerLinearEnvelope, as_envelope_list, stack_lines

if TYPE_CHECKING:
    from seqpgm.mrf.inference import MapResult

__all__ = ["BinaryMRF", "EnvelopeArg"]

EnvelopeArg = LowerLinearEnvelope | Sequence[LowerLinearEnvelope]


def _real_array(value: ArrayLike, name: str) -> NDArray[np.float64]:
    array = np.asarray(value)
    if array.dtype.kind not in "biuf":
        raise InputError(f"{name} must hold real numbers, got dtype {array.dtype}")
    array = array.astype(np.float64)
    if not np.all(np.isfinite(array)):
        position = np.argwhere(~np.isfinite(array))[0]
        where = ", ".join(str(int(p)) for p in position)
        raise InputError(f"{name} must be finite; {name}[{where}] = {array[tuple(position)]}")
    return array


def _index_array(value: ArrayLike, name: str, n_nodes: int) -> NDArray[np.int64]:
    array = np.asarray(value)
    if array.size == 0:
        array = array.astype(np.int64)
    if array.dtype.kind not in "iu":
        raise InputError(f"{name} must hold integer node indices, got dtype {array.dtype}")
    array = array.astype(np.int64)
    if array.size and (array.min() < 0 or array.max() >= n_nodes):
        bad = array[(array < 0) | (array >= n_nodes)][0]
        raise InputError(f"{name} holds node index {bad}, outside [0, {n_nodes}) for this MRF")
    return array


def _read_only(array: NDArray) -> NDArray:
    array.flags.writeable = False
    return array


class BinaryMRF:
    """A binary MRF: E(y) = Σ_i U[i, y_i] + Σ_(i,j) w_ij·[y_i ≠ y_j] + Σ_c ψ_c(W_c(y_c)).

    Parameters
    ----------
    unary : array_like, shape (n, 2)
        ``unary[i, l]`` is the cost of giving node i the label l ∈ {0, 1}.
    edges : array_like of int, shape (m, 2), optional
        Pairwise edges (i, j).
    edge_weights : array_like, shape (m,), optional
        Cost w_ij ≥ 0 paid when the labels of an edge differ (submodular); 1.0 when omitted.
    cliques : sequence of array_like of int, optional
        Node indices of each higher-order clique; any size ≥ 1, cliques may overlap, a node may
        appear once per clique.
    clique_weights : sequence of array_like, optional
        Weights w_i^c ≥ 0 of the clique members, the shapes of ``cliques``. Each clique's weights
        are divided by their sum so that W_c ∈ [0, 1] (eq. 4.13); uniform when omitted.
    grid_shape : tuple of int, optional
        (height, width) when the nodes are the pixels of an image in row-major order (for plots).

    Notes
    -----
    Arrays are validated once here and stored read-only; any problem raises
    :class:`~seqpgm.errors.InputError` naming the argument.
    """

    def __init__(
        self,
        unary: ArrayLike,
        edges: ArrayLike | None = None,
        edge_weights: ArrayLike | None = None,
        cliques: Sequence[ArrayLike] | NDArray | None = None,
        clique_weights: Sequence[ArrayLike] | NDArray | None = None,
        *,
        grid_shape: tuple[int, int] | None = None,
    ) -> None:
        self.unary = _read_only(self._check_unary(unary))
        n = self.unary.shape[0]
        self.edges, self.edge_weights = self._check_edges(edges, edge_weights, n)
        self.cliques, self.clique_weights = self._check_cliques(cliques, clique_weights, n)
        if grid_shape is not None:
            shape = tuple(int(s) for s in grid_shape)
            if len(shape) != 2 or shape[0] * shape[1] != n:
                raise InputError(
                    f"grid_shape must be (height, width) with height·width = {n} nodes, "
                    f"got {grid_shape}"
                )
            grid_shape = (shape[0], shape[1])
        self.grid_shape = grid_shape
        # Flat views of the cliques, built once, so every hot path is a vectorised array op.
        sizes = np.fromiter((c.size for c in self.cliques), dtype=np.int64, count=len(self.cliques))
        self._clique_sizes = _read_only(sizes)
        if self.cliques:
            self._members = _read_only(np.concatenate(self.cliques))
            self._member_weights = _read_only(np.concatenate(self.clique_weights))
        else:
            self._members = _read_only(np.zeros(0, dtype=np.int64))
            self._member_weights = _read_only(np.zeros(0))
        self._member_clique = _read_only(np.repeat(np.arange(len(self.cliques)), sizes))
        self._clique_starts = _read_only(np.cumsum(sizes) - sizes)
        self._cliques_disjoint = bool(np.unique(self._members).size == self._members.size)
        # st-graph index arrays that depend only on the structure (see inference._clique_lines)
        self._graph_cache: dict[tuple[str, int], tuple[NDArray[np.int64], NDArray[np.int64]]] = {}

    @property
    def is_separable(self) -> bool:
        """True when the cliques are disjoint and there are no pairwise edges of positive weight.

        The energy then splits into independent cliques, and :func:`seqpgm.mrf.map_inference`
        solves each exactly in closed form (backend ``'separable'``).
        """
        return self._cliques_disjoint and not np.any(self.edge_weights > 0)

    def _reweighted(self, unary_weight: float, pairwise_weight: float) -> BinaryMRF:
        """The same structure with unary costs and edge weights scaled (no re-validation).

        Learners call this at every iteration; the flat clique arrays and the st-graph cache are
        shared, as they depend on the structure only.
        """
        if not (np.isfinite(unary_weight) and np.isfinite(pairwise_weight)) or pairwise_weight < 0:
            raise InputError(
                f"weights must be finite and the pairwise weight ≥ 0 (submodular); got unary "
                f"{unary_weight}, pairwise {pairwise_weight}"
            )
        clone = object.__new__(BinaryMRF)
        clone.__dict__.update(self.__dict__)
        clone.unary = _read_only(self.unary * unary_weight)
        clone.edge_weights = _read_only(self.edge_weights * pairwise_weight)
        return clone

    # -- validation ---------------------------------------------------------------------------
    @staticmethod
    def _check_unary(unary: ArrayLike) -> NDArray[np.float64]:
        array = _real_array(unary, "unary")
        if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] == 0:
            raise InputError(
                "unary must have shape (n, 2) with n ≥ 1: the cost of label 0 and of label 1 "
                f"for each node; got shape {array.shape}"
            )
        return array

    @staticmethod
    def _check_edges(
        edges: ArrayLike | None, edge_weights: ArrayLike | None, n: int
    ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        if edges is None:
            if edge_weights is not None:
                raise InputError("edge_weights was given without edges")
            return _read_only(np.zeros((0, 2), dtype=np.int64)), _read_only(np.zeros(0))
        pairs = _index_array(edges, "edges", n)
        if pairs.size == 0:
            pairs = pairs.reshape(0, 2)
        if pairs.ndim != 2 or pairs.shape[1] != 2:
            raise InputError(f"edges must have shape (m, 2), got shape {pairs.shape}")
        loops = np.flatnonzero(pairs[:, 0] == pairs[:, 1])
        if loops.size:
            raise InputError(
                f"edges[{loops[0]}] = ({pairs[loops[0], 0]}, {pairs[loops[0], 1]}) joins a node "
                "to itself; a pairwise edge needs two different nodes"
            )
        if edge_weights is None:
            weights = np.ones(pairs.shape[0])
        else:
            weights = _real_array(edge_weights, "edge_weights")
            if weights.shape != (pairs.shape[0],):
                raise InputError(
                    f"edge_weights must have shape ({pairs.shape[0]},), one per edge, "
                    f"got shape {weights.shape}"
                )
        negative = np.flatnonzero(weights < 0)
        if negative.size:
            raise InputError(
                f"edge_weights must be ≥ 0 (a negative weight makes the energy non-submodular "
                f"and st-mincut inexact); edge_weights[{negative[0]}] = {weights[negative[0]]}"
            )
        return _read_only(pairs), _read_only(weights)

    @staticmethod
    def _check_cliques(
        cliques: Sequence[ArrayLike] | NDArray | None,
        clique_weights: Sequence[ArrayLike] | NDArray | None,
        n: int,
    ) -> tuple[tuple[NDArray[np.int64], ...], tuple[NDArray[np.float64], ...]]:
        if cliques is None:
            if clique_weights is not None:
                raise InputError("clique_weights was given without cliques")
            return (), ()
        members = [_index_array(c, f"cliques[{k}]", n) for k, c in enumerate(cliques)]
        for k, member in enumerate(members):
            if member.ndim != 1 or member.size == 0:
                raise InputError(
                    f"cliques[{k}] must be a non-empty 1-D array of node indices, "
                    f"got shape {member.shape}"
                )
            if np.unique(member).size != member.size:
                raise InputError(f"cliques[{k}] lists a node more than once")
        if clique_weights is None:
            weights = [np.full(m.size, 1.0 / m.size) for m in members]
        else:
            if len(clique_weights) != len(members):
                raise InputError(
                    f"clique_weights must hold one array per clique: {len(members)} cliques, "
                    f"{len(clique_weights)} weight arrays"
                )
            weights = []
            for k, (member, raw) in enumerate(zip(members, clique_weights, strict=True)):
                w = _real_array(raw, f"clique_weights[{k}]")
                if w.shape != member.shape:
                    raise InputError(
                        f"clique_weights[{k}] must have shape {member.shape} like cliques[{k}], "
                        f"got shape {w.shape}"
                    )
                if np.any(w < 0):
                    raise InputError(f"clique_weights[{k}] must be ≥ 0, found {w.min()}")
                total = w.sum()
                if total <= 0:
                    raise InputError(
                        f"clique_weights[{k}] sums to 0; at least one weight must be positive"
                    )
                weights.append(w / total)
        return (
            tuple(_read_only(m) for m in members),
            tuple(_read_only(w) for w in weights),
        )

    # -- sizes --------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        """Number of nodes n."""
        return int(self.unary.shape[0])

    @property
    def n_edges(self) -> int:
        """Number of pairwise edges m."""
        return int(self.edges.shape[0])

    @property
    def n_cliques(self) -> int:
        """Number of higher-order cliques."""
        return len(self.cliques)

    def __repr__(self) -> str:
        return (
            f"BinaryMRF(n_nodes={self.n_nodes}, n_edges={self.n_edges}, n_cliques={self.n_cliques})"
        )

    # -- evaluation ---------------------------------------------------------------------------
    def check_labels(self, labels: ArrayLike, name: str = "labels") -> NDArray[np.int8]:
        """Validate a labelling: shape (n,), values in {0, 1}; returned as int8."""
        array = np.asarray(labels)
        if array.shape != (self.n_nodes,):
            raise InputError(
                f"{name} must have shape ({self.n_nodes},), one label per node, "
                f"got shape {array.shape}"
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

    def clique_values(self, labels: ArrayLike) -> NDArray[np.float64]:
        """W_c(y_c) = Σ_{i∈c} w_i^c y_i for every clique, shape (n_cliques,)."""
        y = self.check_labels(labels)
        return self._clique_values(y)

    def _clique_values(self, y: NDArray[np.int8]) -> NDArray[np.float64]:
        return np.bincount(
            self._member_clique,
            weights=self._member_weights * y[self._members],
            minlength=self.n_cliques,
        )

    def envelopes(self, envelope: EnvelopeArg | None) -> list[LowerLinearEnvelope]:
        """Validate an envelope argument: one envelope per clique (a shared one is repeated)."""
        if envelope is None:
            if self.n_cliques:
                raise InputError(
                    f"this MRF has {self.n_cliques} cliques, so an envelope is required "
                    "(a LowerLinearEnvelope or one per clique)"
                )
            return []
        return as_envelope_list(envelope, self.n_cliques)

    def energy(self, labels: ArrayLike, envelope: EnvelopeArg | None = None) -> float:
        """E(y) of eq. 4.12 with the potentials of eq. 4.13.

        Parameters
        ----------
        labels : array_like of {0, 1}, shape (n,)
        envelope : LowerLinearEnvelope or sequence of them (one per clique)
            Required when the MRF has cliques.

        Returns
        -------
        float
        """
        y = self.check_labels(labels)
        envelopes = self.envelopes(envelope)
        total = float(self.unary[np.arange(self.n_nodes), y].sum())
        if self.n_edges:
            differ = y[self.edges[:, 0]] != y[self.edges[:, 1]]
            total += float(self.edge_weights[differ].sum())
        if self.n_cliques:
            total += float(self._clique_potentials(self._clique_values(y), envelopes).sum())
        return total

    def _clique_potentials(
        self, values: NDArray[np.float64], envelopes: list[LowerLinearEnvelope]
    ) -> NDArray[np.float64]:
        first = envelopes[0]
        if all(e is first for e in envelopes):
            return np.asarray(first(values))
        slopes, intercepts = stack_lines(envelopes)
        return np.min(slopes * values[:, None] + intercepts, axis=1)

    def map(
        self,
        envelope: EnvelopeArg | None = None,
        backend: str = "auto",
        loss_augment: ArrayLike | None = None,
        **backend_options: float,
    ) -> MapResult:
        """Exact MAP labelling by st-mincut (eq. 4.21); see :func:`seqpgm.mrf.map_inference`."""
        from seqpgm.mrf.inference import map_inference

        return map_inference(self, envelope, backend, loss_augment, **backend_options)
