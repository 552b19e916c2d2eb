"""Binary MRFs with unary, pairwise and weighted lower linear envelope potentials (eq. 4.12)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import InputError
from seqpgm.mrf._cliques import CliqueIndex, EnvelopeArg, clique_envelopes, energy
from seqpgm.mrf.envelope import LowerLinearEnvelope, as_envelope_list
from seqpgm.mrf.inference import MapResult, map_inference

__all__ = ["BinaryMRF", "EnvelopeArg"]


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


# -- image MRFs (BinaryMRF.grid) ----------------------------------------------------------------
def _grid_unary(unary_image: ArrayLike) -> tuple[NDArray[np.float64], tuple[int, int]]:
    """(H, W) values x → costs [0, x]; (H, W, 2) costs as given. Returns (H·W, 2) and (H, W)."""
    image = _real_array(unary_image, "unary_image")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 2)) or image.size == 0:
        raise InputError(
            "unary_image must have shape (H, W) (one value x per pixel, costs [0, x]) or "
            f"(H, W, 2) (the costs of label 0 and label 1), H, W ≥ 1; got shape {image.shape}"
        )
    height, width = image.shape[:2]
    if image.ndim == 2:
        flat = image.reshape(-1)
        return np.column_stack([np.zeros(flat.size), flat]), (height, width)
    return image.reshape(-1, 2), (height, width)


def _grid_edges(height: int, width: int, neighbours: int) -> NDArray[np.int64]:
    """Row-major pixel pairs of the 4- or 8-neighbourhood, each pair once, shape (m, 2).

    Order: horizontal (right), vertical (down), then for 8 neighbours the diagonals down-right
    and down-left. m = H(W−1) + (H−1)W, plus 2(H−1)(W−1) for 8 neighbours.
    """
    index = np.arange(height * width, dtype=np.int64).reshape(height, width)
    pairs = [(index[:, :-1], index[:, 1:]), (index[:-1, :], index[1:, :])]
    if neighbours == 8:
        pairs += [(index[:-1, :-1], index[1:, 1:]), (index[:-1, 1:], index[1:, :-1])]
    return np.concatenate([np.column_stack([a.ravel(), b.ravel()]) for a, b in pairs])


def _block_labels(height: int, width: int, block: object) -> NDArray[np.int64]:
    """Segment map of (bh × bw) blocks in row-major order; border blocks are cut to the image."""
    sides = block if isinstance(block, tuple | list) else (block, block)
    if len(sides) != 2 or not all(
        isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 1 for v in sides
    ):
        raise InputError(
            f"block must be a positive integer or a pair (height, width) of them, got {block!r}"
        )
    bh, bw = int(sides[0]), int(sides[1])
    per_row = -(-width // bw)
    rows = np.arange(height)[:, None] // bh
    cols = np.arange(width)[None, :] // bw
    return rows * per_row + cols


def _segment_cliques(segments: ArrayLike, shape: tuple[int, int]) -> list[NDArray[np.int64]]:
    """One clique per segment label ≥ 0 (increasing label order), row-major pixels in each."""
    labels = np.asarray(segments)
    if labels.shape != shape:
        raise InputError(
            f"segments must have the shape of the image {shape}, got shape {labels.shape}"
        )
    if labels.dtype.kind not in "iu":
        raise InputError(f"segments must hold integer segment labels, got dtype {labels.dtype}")
    flat = labels.reshape(-1).astype(np.int64)
    if flat.size and flat.min() < -1:
        row, col = np.argwhere(labels < -1)[0]
        raise InputError(
            f"segments labels must be ≥ 0 (a clique) or −1 (no clique); "
            f"segments[{row}, {col}] = {labels[row, col]}"
        )
    order = np.argsort(flat, kind="stable")
    order = order[flat[order] >= 0]
    cuts = np.flatnonzero(np.diff(flat[order])) + 1
    return np.split(order, cuts) if order.size else []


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
        (height, width) when the nodes are the pixels of an image in row-major order; labels
        may then also be given as (height, width) images. :meth:`grid` sets it.

    Attributes
    ----------
    unary, edges, edge_weights, cliques, clique_weights, grid_shape
        The validated arguments (read-only arrays; clique weights normalised).
    clique_index : CliqueIndex
        The cliques as flat arrays (members, weights, clique of each member), which inference
        and learning use.

    Notes
    -----
    Arrays are validated once here and stored read-only; any problem raises
    :class:`~seqpgm.errors.InputError` naming the argument. :meth:`grid` builds image MRFs.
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
        # Flat views of the cliques, built once, so every hot path is a vectorised array op;
        # they also cache the st-graph layout, which depends only on the structure.
        self.clique_index = CliqueIndex(self.cliques, self.clique_weights, n)

    @property
    def is_separable(self) -> bool:
        """True when the cliques are disjoint and there are no pairwise edges of positive weight.

        The energy then splits into independent cliques, and :func:`seqpgm.mrf.map_inference`
        solves each exactly in closed form (backend ``'separable'``).
        """
        return self.clique_index.disjoint and not np.any(self.edge_weights > 0)

    def _reweighted(self, unary_weight: float, pairwise_weight: float) -> BinaryMRF:
        """The same structure with unary costs and edge weights scaled (no re-validation).

        Learners call this at every iteration; the clique index (and its st-graph layout cache)
        is shared, as it depends on the structure only.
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

    @classmethod
    def grid(
        cls,
        unary_image: ArrayLike,
        *,
        neighbours: int = 4,
        pairwise: float = 1.0,
        block: int | tuple[int, int] | None = None,
        segments: ArrayLike | None = None,
    ) -> BinaryMRF:
        """An image MRF: one node per pixel, edges between neighbours, cliques of pixels.

        Nodes are the pixels in row-major order (node ``r·W + c`` is pixel (r, c)); labels may
        be given as (H, W) images, and :meth:`to_image` or :attr:`MapResult.image` turn them
        back. Everything is built with array operations.

        Parameters
        ----------
        unary_image : array_like, shape (H, W) or (H, W, 2)
            (H, W, 2): the cost of label 0 and of label 1 of every pixel. (H, W): one value x
            per pixel, used as the costs [0, x] (x > 0 favours label 0, as in eq. 4.35).
        neighbours : {4, 8, 0}
            4: edges to the right and lower neighbour; 8: also to both lower diagonals;
            0: no pairwise edges. H(W−1) + (H−1)W edges, plus 2(H−1)(W−1) for 8.
        pairwise : float
            Weight w ≥ 0 of every edge, paid when its two labels differ (eq. 4.12).
        block : int or (int, int), optional
            One clique per block of ``block × block`` pixels (or (height, width) blocks), in
            row-major block order; blocks at the right and lower borders are cut to the image.
        segments : array_like of int, shape (H, W), optional
            A segment-label map: the pixels of each label ≥ 0 form one clique (cliques in
            increasing label order); pixels labelled −1 belong to no clique. Not with ``block``.

        Returns
        -------
        BinaryMRF
            H·W nodes, ``grid_shape = (H, W)``, uniformly weighted cliques (none when neither
            ``block`` nor ``segments`` is given).

        Raises
        ------
        InputError
            For an image of another shape, non-finite costs, ``neighbours`` not 0, 4 or 8, a
            negative or non-finite ``pairwise``, a bad ``block``, a ``segments`` map of the
            wrong shape, dtype or labels, or both ``block`` and ``segments``.
        """
        unary, (height, width) = _grid_unary(unary_image)
        if isinstance(neighbours, bool) or neighbours not in (0, 4, 8):
            raise InputError(f"neighbours must be 4, 8 or 0 (no edges), got {neighbours!r}")
        if (
            isinstance(pairwise, bool)
            or not isinstance(pairwise, int | float | np.integer | np.floating)
            or not np.isfinite(pairwise)
            or pairwise < 0
        ):
            raise InputError(
                f"pairwise must be a finite number ≥ 0 (the weight of every edge), got {pairwise!r}"
            )
        if block is not None and segments is not None:
            raise InputError("give block or segments for the cliques, not both")
        edges = weights = None
        if neighbours:
            edges = _grid_edges(height, width, neighbours)
            weights = np.full(edges.shape[0], float(pairwise))
        if block is not None:
            segments = _block_labels(height, width, block)
        cliques = None if segments is None else _segment_cliques(segments, (height, width))
        return cls(unary, edges, weights, cliques or None, grid_shape=(height, width))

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
        """Validate a labelling: values in {0, 1}; returned as int8, shape (n,).

        Parameters
        ----------
        labels : array_like of {0, 1}, shape (n,) or ``grid_shape``
            One label per node; an image (height, width) of row-major pixels too when the MRF
            has a ``grid_shape``.
        name : str
            What the labels are called in error messages.
        """
        array = np.asarray(labels)
        if self.grid_shape is not None and array.shape == self.grid_shape:
            array = array.reshape(-1)
        if array.shape != (self.n_nodes,):
            image = "" if self.grid_shape is None else f" or {self.grid_shape}, an image"
            raise InputError(
                f"{name} must have shape ({self.n_nodes},), one label per node{image}, "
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
        return self.clique_index.values(self.check_labels(labels))

    def to_image(self, values: ArrayLike) -> NDArray:
        """Per-node values (labels, predictions, costs), shape (n,), as an image ``grid_shape``.

        Raises
        ------
        InputError
            When the MRF has no ``grid_shape`` or ``values`` is not one value per node.
        """
        if self.grid_shape is None:
            raise InputError(
                "this MRF has no grid_shape; build it with BinaryMRF.grid or pass "
                "grid_shape=(height, width)"
            )
        array = np.asarray(values)
        if array.shape != (self.n_nodes,):
            raise InputError(
                f"values must have shape ({self.n_nodes},), one per node, got shape {array.shape}"
            )
        return array.reshape(self.grid_shape)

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
        labels : array_like of {0, 1}, shape (n,) (or ``grid_shape``)
        envelope : LowerLinearEnvelope or sequence of them (one per clique)
            Required when the MRF has cliques.

        Returns
        -------
        float
        """
        y = self.check_labels(labels)
        return float(energy(self, y, clique_envelopes(self.envelopes(envelope))))

    def map(
        self,
        envelope: EnvelopeArg | None = None,
        backend: str = "auto",
        loss_augment: ArrayLike | None = None,
        **backend_options: float,
    ) -> MapResult:
        """Exact MAP labelling by st-mincut (eq. 4.21), as :func:`seqpgm.mrf.map_inference`.

        Parameters
        ----------
        envelope : LowerLinearEnvelope or sequence of them, optional
            The higher-order potential ψ(W) = min_k (a_k·W + b_k) shared by every clique, or
            one per clique. Required when the MRF has cliques; slopes and intercepts may have
            any sign, redundant lines are allowed.
        backend : {'auto', 'separable', 'pymaxflow', 'scipy'}
            'auto' takes the closed form 'separable' when the cliques are disjoint and there
            are no pairwise edges (:attr:`is_separable`), else PyMaxflow when installed, else
            scipy. All are exact (scipy up to ``result.energy_error_bound``).
        loss_augment : array_like of {0, 1}, shape (n,) or grid_shape, optional
            Ground truth y*: minimise ``E(y) − Δ(y*, y)`` instead, Δ the normalised Hamming
            loss (the loss-augmented inference of structural SVM learning).
        **backend_options : float
            ``scale`` of the scipy backend: capacities are rounded to integers after
            multiplying by it (default: as large as int32 allows).

        Returns
        -------
        MapResult
            ``labels`` (shape (n,); ``image`` gives (H, W) for a grid), ``energy``, the latent
            ``aux`` of every clique, the backend, timings and ``energy_error_bound``.

        Raises
        ------
        InputError
            For a missing or ill-shaped envelope, an unknown backend or option, or
            ``loss_augment`` that is not one 0/1 label per node.
        """
        return map_inference(self, envelope, backend, loss_augment, **backend_options)
