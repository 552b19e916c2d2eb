"""Exact MAP inference for binary MRFs with lower linear envelope potentials (thesis §4.2.2).

Each clique potential is written as the quadratic pseudo-Boolean function of eq. 4.20 with K − 1
auxiliary variables z per clique, then in posiform (eq. 4.21) and cut on the st-graph of fig. 4.5.
Convention: a node on the **source** side takes the label 1.

For every clique, with its non-redundant lines sorted by decreasing slope (so that
α_k = a_k − a_{k+1} > 0 and β_k = b_{k+1} − b_k > 0, eq. 4.18):

* the linear part a_1·W_c goes into the unary cost of label 1 (so slopes of any sign are exact);
* s → z_k with capacity α_k, z_k → t with capacity β_k;
* z_k → y_i with capacity α_k·w_i^c.

The graph is built from the flat clique arrays of :class:`~seqpgm.mrf._cliques.CliqueIndex`
(``BinaryMRF.clique_index``); no Python loop runs over nodes or edges. This module reads only
public attributes of the MRF and does not import :mod:`seqpgm.mrf.model`, which imports it.
Max-flow backends share one small interface, :func:`available_backends` lists those installed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import BackendError, DependencyError, InputError
from seqpgm.mrf._cliques import (
    CliqueEnvelopes,
    EnvelopeArg,
    MRFLike,
    clique_envelopes,
    energy,
)
from seqpgm.mrf.envelope import LowerLinearEnvelope
from seqpgm.mrf.separable import solve_lines

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix

__all__ = [
    "MapResult",
    "StGraph",
    "available_backends",
    "build_st_graph",
    "exhaustive_map",
    "map_inference",
]

INT32_MAX = int(np.iinfo(np.int32).max)
_FLOW_LIMIT = INT32_MAX // 4
_CAPACITY_LIMIT = INT32_MAX // 2


@dataclass(frozen=True)
class MapResult:
    """The result of :func:`map_inference`.

    Attributes
    ----------
    labels : ndarray of int8, shape (n,)
        The MAP labelling, values in {0, 1}.
    energy : float
        E(labels) of the MRF (eq. 4.12), without the loss term when loss-augmented.
    aux : ndarray of int8, shape (n_cliques, K_max − 1)
        The latent z of every clique for these labels (eq. 4.28), for the envelope's lines in
        decreasing order of slope (the order of ``LowerLinearEnvelope.theta``); with
        per-clique envelopes of different sizes, columns past a clique's own K − 1 are 0.
    backend : str
        The max-flow backend that solved the cut.
    build_seconds, solve_seconds : float
        Wall time to build the st-graph and to solve and read the cut.
    loss : float or None
        Normalised Hamming loss of ``labels`` against ``loss_augment`` (None when not given);
        the loss-augmented objective that was minimised is ``energy − loss``.
    energy_error_bound : float
        Upper bound on ``energy − min E``: 0.0 for float backends (exact up to floating point
        rounding); for the integer-scaled ``scipy`` backend the a-posteriori gap
        ``cut(labels) − maxflow / scale`` (at most ``n_cut_edges / scale``).
    grid_shape : (int, int) or None
        (height, width) of the MRF when its nodes are the pixels of an image
        (:meth:`BinaryMRF.grid`); :attr:`image` then gives the labels as an image.
    """

    labels: NDArray[np.int8]
    energy: float
    aux: NDArray[np.int8]
    backend: str
    build_seconds: float
    solve_seconds: float
    loss: float | None = None
    energy_error_bound: float = 0.0
    grid_shape: tuple[int, int] | None = None

    @property
    def seconds(self) -> float:
        """Build plus solve time."""
        return self.build_seconds + self.solve_seconds

    @property
    def image(self) -> NDArray[np.int8]:
        """The labels as an image, shape (height, width) (row-major pixels).

        Raises
        ------
        InputError
            When the MRF has no ``grid_shape``.
        """
        if self.grid_shape is None:
            raise InputError(
                "this MapResult has no grid_shape: build the MRF with BinaryMRF.grid or pass "
                "grid_shape=(height, width) to BinaryMRF to get labels as an image"
            )
        return self.labels.reshape(self.grid_shape)

    def __repr__(self) -> str:
        loss = "" if self.loss is None else f", loss={self.loss:.6g}"
        shape = "" if self.grid_shape is None else f", grid_shape={self.grid_shape}"
        bound = self.energy_error_bound
        bound_text = f", energy_error_bound={bound:.3g}" if bound else ""
        return (
            f"MapResult(n_nodes={self.labels.size}, n_ones={int(self.labels.sum())}, "
            f"energy={self.energy:.6g}{loss}, backend={self.backend!r}, "
            f"seconds={self.seconds:.3g}{bound_text}{shape})"
        )


@dataclass(frozen=True)
class StGraph:
    """An st-graph whose minimum cut gives the MAP labelling.

    Nodes ``0 … n_variables − 1`` are the MRF's nodes, the rest the auxiliary z of the cliques.
    ``energy(y, z) = constant + cut value`` where the cut puts label-1 nodes on the source side.
    """

    n_nodes: int
    n_variables: int
    tail: NDArray[np.int64]
    head: NDArray[np.int64]
    capacity: NDArray[np.float64]
    reverse_capacity: NDArray[np.float64]
    source_capacity: NDArray[np.float64]
    sink_capacity: NDArray[np.float64]
    constant: float


@dataclass(frozen=True)
class _CliqueLines:
    """Reduced lines of every clique, flattened in the order of the auxiliary nodes."""

    a_first: NDArray[np.float64]  # (C,) slope and intercept of each clique's first line
    b_first: NDArray[np.float64]
    a_last: NDArray[np.float64]  # (C,) … and of its last line
    b_last: NDArray[np.float64]
    alpha: NDArray[np.float64]  # (n_aux,) a_k − a_{k+1} > 0 of each auxiliary node
    beta: NDArray[np.float64]  # (n_aux,) b_{k+1} − b_k > 0
    edge_aux: NDArray[np.int64]  # (n_incidences,) graph node of the auxiliary of each z–y edge
    edge_node: NDArray[np.int64]  # (n_incidences,) graph node of the MRF node of each edge
    edge_capacity: NDArray[np.float64]  # (n_incidences,) α_k·w_i


def _clique_lines(mrf: MRFLike, lines: CliqueEnvelopes) -> _CliqueLines:
    """The non-redundant lines of every clique, laid out line by line (see GraphLayout)."""
    index = mrf.clique_index
    reduced = lines.reduced()
    last = np.broadcast_to(reduced.n_lines, (index.n_cliques,)) - 1  # K_c − 1 auxiliaries
    layout = index.layout(last)
    # α_k = a_k − a_{k+1} of every row (padding slopes are 0, so entries past a row's own
    # lines are finite, and never used)
    alpha_rows = reduced.slopes[:, :-1] - reduced.slopes[:, 1:]
    rows, k = reduced.rows(layout.aux_clique), layout.aux_line
    # z–y capacities α_k·w_i on the (line, membership) grid: (k_max, 1) × (M,) when shared
    member_alpha = alpha_rows[reduced.rows(index.clique), np.arange(layout.n_lines)[:, None]]
    clique_rows = reduced.rows(np.arange(index.n_cliques))
    first = np.zeros_like(last)
    return _CliqueLines(
        a_first=reduced.slopes[clique_rows, first],
        b_first=reduced.intercepts[clique_rows, first],
        a_last=reduced.slopes[clique_rows, last],
        b_last=reduced.intercepts[clique_rows, last],
        alpha=alpha_rows[rows, k],
        beta=reduced.intercepts[rows, k + 1] - reduced.intercepts[rows, k],
        edge_aux=layout.edge_aux,
        edge_node=layout.edge_node,
        edge_capacity=layout.select(member_alpha * index.weights),
    )


def build_st_graph(
    mrf: MRFLike,
    envelopes: list[LowerLinearEnvelope],
    unary: NDArray[np.float64] | None = None,
    fold: Literal["last", "first"] = "last",
) -> StGraph:
    """The st-graph of the clique potentials in posiform (eq. 4.21, fig. 4.5), vectorised.

    Parameters
    ----------
    mrf : BinaryMRF
    envelopes : list of LowerLinearEnvelope
        One per clique (as :meth:`BinaryMRF.envelopes` returns them).
    unary : ndarray, shape (n, 2), optional
        Unary costs to use instead of ``mrf.unary`` (the loss-augmented ones).
    fold : {'last', 'first'}
        Which line's linear part moves into the unaries. ``'first'`` is eq. 4.21 as written:
        a_1·W_c in the unaries, auxiliary z_k with s → z_k (α_k), z_k → t (β_k) and
        z_k → y_i (α_k·w_i). ``'last'`` (default) is its mirror image,
        ``ψ(W) = a_K·W + b_K + Σ_k u_k·(α_k·W − β_k)`` with u_k = 1 on the sink side:
        y_i → u_k (α_k·w_i) and u_k → t (β_k), no source edge. Both are exact; the mirrored
        graph carries less flow through the auxiliary nodes, and Boykov-Kolmogorov solves the
        checkerboards about 3× faster on it (see ``docs/deviations.md``).
    """
    return _build_st_graph(mrf, clique_envelopes(envelopes), unary, fold)


def _build_st_graph(
    mrf: MRFLike,
    lines: CliqueEnvelopes | None,
    unary: NDArray[np.float64] | None = None,
    fold: Literal["last", "first"] = "last",
) -> StGraph:
    n = mrf.n_nodes
    costs = mrf.unary if unary is None else unary
    cost0 = costs[:, 0]
    cost1 = costs[:, 1].copy()
    constant = 0.0
    tail = head = np.zeros(0, dtype=np.int64)
    capacity = aux_source = aux_sink = np.zeros(0)
    if fold not in ("last", "first"):
        raise InputError(f"fold must be 'last' or 'first', got {fold!r}")
    if lines is not None:
        index = mrf.clique_index
        flat = _clique_lines(mrf, lines)
        capacity = flat.edge_capacity
        if fold == "first":
            # a_1·W_c is linear in y: it goes into the cost of label 1.
            slope = flat.a_first[index.clique] * index.weights
            tail, head = flat.edge_aux, flat.edge_node
            aux_source, aux_sink = flat.alpha, flat.beta
            constant += float(flat.b_first.sum() - flat.alpha.sum())
        else:
            slope = flat.a_last[index.clique] * index.weights
            tail, head = flat.edge_node, flat.edge_aux
            aux_source, aux_sink = np.zeros(flat.beta.size), flat.beta
            constant += float(flat.b_last.sum() - flat.beta.sum())
        cost1 += np.bincount(index.members, weights=slope, minlength=n)
    reverse = np.zeros(capacity.size)
    if mrf.n_edges:
        tail = np.concatenate([tail, mrf.edges[:, 0]])
        head = np.concatenate([head, mrf.edges[:, 1]])
        capacity = np.concatenate([capacity, mrf.edge_weights])
        reverse = np.concatenate([reverse, mrf.edge_weights])
    # Terminal edges: label 0 (sink side) cuts s → i, label 1 (source side) cuts i → t.
    source = np.concatenate([cost0, aux_source])
    sink = np.concatenate([cost1, aux_sink])
    shift = np.minimum(source, sink)
    constant += float(shift.sum())
    return StGraph(
        n_nodes=n + aux_source.size,
        n_variables=n,
        tail=tail,
        head=head,
        capacity=capacity,
        reverse_capacity=reverse,
        source_capacity=source - shift,
        sink_capacity=sink - shift,
        constant=constant,
    )


# -- backends ---------------------------------------------------------------------------------
Solver = Callable[..., tuple[NDArray[np.bool_], float]]


def _solve_pymaxflow(graph: StGraph) -> tuple[NDArray[np.bool_], float]:
    """Boykov-Kolmogorov with float capacities (PyMaxflow). Returns source side, error bound."""
    maxflow = _import_pymaxflow()
    g = maxflow.Graph[float](graph.n_nodes, graph.tail.size)
    nodes = g.add_nodes(graph.n_nodes)
    if graph.tail.size:
        g.add_edges(graph.tail, graph.head, graph.capacity, graph.reverse_capacity)
    g.add_grid_tedges(nodes, graph.source_capacity, graph.sink_capacity)
    g.maxflow()
    return ~g.get_grid_segments(nodes), 0.0


def _import_pymaxflow():
    try:
        import maxflow
    except ImportError:
        raise DependencyError(
            "the 'pymaxflow' backend needs PyMaxflow: pip install 'seqpgm[mrf]' "
            "(or use backend='scipy')"
        ) from None
    return maxflow


def _solve_scipy(graph: StGraph, scale: float | None = None) -> tuple[NDArray[np.bool_], float]:
    """Dinic (scipy) on integer capacities ``round(c · scale)``.

    Capacities are rounded down, so every integer cut is at most ``scale`` times its true value
    and the returned cut ŷ satisfies ``E(ŷ) − min E ≤ cut(ŷ) − maxflow_int / scale``, which is
    returned as the error bound (at most ``n_cut_edges / scale``). ``scale`` defaults to the
    largest value that keeps the maximum flow inside int32 with headroom (scipy stores
    capacities as int32 and would wrap larger ones); when the first cut shows that the flow is
    much smaller than that bound allowed for, the cut is solved again at the finer scale.
    """
    from scipy.sparse import coo_matrix

    if scale is not None and (not np.isfinite(scale) or scale <= 0):
        raise InputError(f"scale must be a positive finite number, got {scale}")
    n = graph.n_nodes
    s, t = n, n + 1
    nodes = np.arange(n)
    rows = np.concatenate([graph.tail, graph.head, np.full(n, s), nodes])
    cols = np.concatenate([graph.head, graph.tail, nodes, np.full(n, t)])
    data = np.concatenate(
        [graph.capacity, graph.reverse_capacity, graph.source_capacity, graph.sink_capacity]
    )
    keep = data > 0
    csr = coo_matrix((data[keep], (rows[keep], cols[keep])), shape=(n + 2, n + 2)).tocsr()
    csr.sum_duplicates()
    # Any cut bounds the maximum flow, and no edge carries more than the maximum flow.
    flow_bound, easy_cut = _cut_value_bound(graph)
    if flow_bound <= 0:
        return easy_cut[:n], 0.0  # a cut of capacity 0 is a minimum cut
    if scale is not None:
        if flow_bound * scale + csr.nnz > _FLOW_LIMIT:
            raise BackendError(
                f"scale {scale:g} overflows int32 in the scipy backend: the flow may reach "
                f"{flow_bound:g}, which scales past {_FLOW_LIMIT} (int32 with headroom for "
                f"residuals); use scale ≤ {(_FLOW_LIMIT - csr.nnz) / flow_bound:g} or leave "
                "it unset"
            )
        return _scaled_min_cut(graph, csr, scale)
    side, gap = _scaled_min_cut(graph, csr, _FLOW_LIMIT / flow_bound)
    # The first cut bounds the flow far better than the easy cuts did: solve again at the
    # finer scale it allows when that shrinks the rounding error by more than half.
    better_bound = _cut_value(graph, side)
    if 0 < better_bound < 0.5 * flow_bound:
        side, gap = _scaled_min_cut(graph, csr, _FLOW_LIMIT / better_bound)
    return side, gap


def _scaled_min_cut(
    graph: StGraph, csr: csr_matrix, scale: float
) -> tuple[NDArray[np.bool_], float]:
    """Minimum cut of ``floor(csr · scale)`` by Dinic, and its a-posteriori error bound."""
    from scipy.sparse.csgraph import breadth_first_order, maximum_flow

    n = graph.n_nodes
    s, t = n, n + 1
    # An edge above the flow bound is never in a minimum cut, so clamping it changes nothing;
    # the headroom between _FLOW_LIMIT, _CAPACITY_LIMIT and int32 keeps scipy's residual
    # arithmetic (capacity − negative flow) from overflowing. Rounding down makes every
    # integer cut at most scale × the true one, which gives the error bound below.
    int_graph = csr.copy()
    int_graph.data = np.minimum(np.floor(csr.data * scale), _CAPACITY_LIMIT).astype(np.int32)
    int_graph.eliminate_zeros()
    result = maximum_flow(int_graph, s, t, method="dinic")
    residual = (int_graph.astype(np.int64) - result.flow.astype(np.int64)).tocsr()
    residual.data = (residual.data > 0).astype(np.int8)
    residual.eliminate_zeros()
    reached = breadth_first_order(residual, s, directed=True, return_predecessors=False)
    source_side = np.zeros(n + 2, dtype=bool)
    source_side[reached] = True
    # E(ŷ) − min E ≤ cut(ŷ) − cut_int(y*)/scale = cut(ŷ) − flow/scale, as cut_int ≤ scale·cut.
    gap = _cut_value(graph, source_side[:n]) - result.flow_value / scale
    return source_side[:n], max(gap, 0.0)


def _cut_value(graph: StGraph, source_side: NDArray[np.bool_]) -> float:
    """Capacity of the cut that puts ``source_side`` nodes with the source."""
    sink_side = ~source_side
    forward = source_side[graph.tail] & sink_side[graph.head]
    backward = source_side[graph.head] & sink_side[graph.tail]
    return float(
        graph.source_capacity[sink_side].sum()
        + graph.sink_capacity[source_side].sum()
        + graph.capacity[forward].sum()
        + graph.reverse_capacity[backward].sum()
    )


def _cut_value_bound(graph: StGraph) -> tuple[float, NDArray[np.bool_]]:
    """An upper bound on the maximum flow: the smallest of three easy cuts, and that cut."""
    candidates = [
        np.zeros(graph.n_nodes, dtype=bool),
        np.ones(graph.n_nodes, dtype=bool),
        graph.sink_capacity < graph.source_capacity,
    ]
    values = [_cut_value(graph, side) for side in candidates]
    best = int(np.argmin(values))
    return values[best], candidates[best]


_BACKENDS: dict[str, Solver] = {"pymaxflow": _solve_pymaxflow, "scipy": _solve_scipy}


def _solve_separable(
    mrf: MRFLike, lines: CliqueEnvelopes | None, unary: NDArray[np.float64]
) -> NDArray[np.int8]:
    """Exact MAP when the cliques are disjoint and there are no pairwise edges.

    Because ψ is a minimum of lines, ``min_y Σ_i d_i y_i + ψ(W_c(y))`` equals
    ``min_k b_k + Σ_{i∈c} min(0, d_i + a_k·w_i)`` with ``d_i = U[i, 1] − U[i, 0]``: for a fixed
    line the problem is separable over the nodes (:mod:`seqpgm.mrf.separable`, which solves
    batches of such MRFs). O(Σ_c |c|·K) array operations, no graph; nodes in no clique take
    the label of their cheaper unary.
    """
    d = unary[:, 1] - unary[:, 0]
    labels = (d < 0).astype(np.int8)
    if lines is None:
        return labels
    index = mrf.clique_index
    clique_row = None if lines.shared is not None else np.arange(index.n_cliques)
    solved = solve_lines(
        d[index.members],
        index.weights,
        index.clique,
        index.n_cliques,
        lines.slopes,
        lines.intercepts,
        clique_row,
    )
    labels[index.members] = solved.labels
    return labels


def available_backends() -> list[str]:
    """Names of the max-flow backends that can run here, the default first."""
    names = []
    try:
        _import_pymaxflow()
        names.append("pymaxflow")
    except DependencyError:
        pass
    names.append("scipy")
    return names


def _resolve_backend(backend: str, mrf: MRFLike) -> str:
    if backend == "auto":
        return "separable" if mrf.is_separable else available_backends()[0]
    if backend == "separable":
        if not mrf.is_separable:
            raise InputError(
                "backend 'separable' needs disjoint cliques and no pairwise edges of positive "
                "weight; use 'auto', 'pymaxflow' or 'scipy' for this MRF"
            )
        return backend
    if backend not in _BACKENDS:
        raise InputError(
            "backend must be one of 'auto', 'separable', "
            f"{', '.join(repr(b) for b in _BACKENDS)}; got {backend!r}"
        )
    return backend


# -- inference --------------------------------------------------------------------------------
def _loss_augmented_unary(mrf: MRFLike, truth: NDArray[np.int8]) -> NDArray[np.float64]:
    """Lower the cost of the wrong label of every node by 1/n (normalised Hamming loss)."""
    unary = mrf.unary.copy()
    unary[np.arange(mrf.n_nodes), 1 - truth] -= 1.0 / mrf.n_nodes
    return unary


def map_inference(
    mrf: MRFLike,
    envelope: EnvelopeArg | None = None,
    backend: str = "auto",
    loss_augment: ArrayLike | None = None,
    **backend_options: float,
) -> MapResult:
    """Exact MAP labelling of a binary MRF with lower linear envelope potentials.

    Parameters
    ----------
    mrf : BinaryMRF
    envelope : LowerLinearEnvelope or sequence of them
        The potential shared by all cliques, or one per clique. Required when the MRF has
        cliques; slopes and intercepts may have any sign, redundant lines are allowed.
    backend : {'auto', 'separable', 'pymaxflow', 'scipy'}
        'auto' takes the closed form 'separable' when the cliques are disjoint and there are no
        pairwise edges (:attr:`BinaryMRF.is_separable`, e.g. the checkerboards and the sector
        MRF), else PyMaxflow when installed, else scipy. All are exact.
    loss_augment : array_like of {0, 1}, shape (n,), optional
        Ground truth y*; when given, minimises ``E(y) − Δ(y*, y)`` with Δ the normalised
        Hamming loss (the wrong label of each node costs 1/n less), as loss-augmented
        inference in structural SVM learning needs.
    **backend_options
        ``scale`` for the scipy backend (see :func:`_solve_scipy`).

    Returns
    -------
    MapResult
    """
    if not isinstance(backend, str):
        raise InputError(f"backend must be a string, got {type(backend).__name__}")
    name = _resolve_backend(backend, mrf)
    if name != "scipy" and backend_options:
        raise InputError(
            f"backend {name!r} takes no options, got {', '.join(sorted(backend_options))}"
        )
    if name == "scipy" and set(backend_options) - {"scale"}:
        unknown = ", ".join(sorted(set(backend_options) - {"scale"}))
        raise InputError(f"backend 'scipy' takes only the option 'scale', got {unknown}")
    lines = clique_envelopes(mrf.envelopes(envelope))
    truth = None if loss_augment is None else mrf.check_labels(loss_augment, "loss_augment")
    started = time.perf_counter()
    unary = None if truth is None else _loss_augmented_unary(mrf, truth)
    if name == "separable":
        built = started
        labels = _solve_separable(mrf, lines, mrf.unary if unary is None else unary)
        bound = 0.0
    else:
        graph = _build_st_graph(mrf, lines, unary)
        built = time.perf_counter()
        source_side, bound = _BACKENDS[name](graph, **backend_options)
        labels = source_side[: graph.n_variables].astype(np.int8)
    solved = time.perf_counter()
    if lines is None:
        aux = np.zeros((0, 0), dtype=np.int8)
    else:
        aux = lines.latent(mrf.clique_index.values(labels))
    return MapResult(
        labels=labels,
        energy=float(energy(mrf, labels, lines)),
        aux=aux,
        backend=name,
        build_seconds=built - started,
        solve_seconds=solved - built,
        loss=None if truth is None else float(np.mean(labels != truth)),
        energy_error_bound=bound,
        grid_shape=mrf.grid_shape,
    )


def exhaustive_map(
    mrf: MRFLike,
    envelope: EnvelopeArg | None = None,
    loss_augment: ArrayLike | None = None,
) -> tuple[NDArray[np.int8], float]:
    """Brute-force MAP over all 2^n labellings (n ≤ 20), the oracle for tests.

    Returns
    -------
    labels : ndarray of int8, shape (n,)
    energy : float
        The minimum of E (plus −Δ when ``loss_augment`` is given), evaluated vectorised.
    """
    n = mrf.n_nodes
    if n > 20:
        raise InputError(f"exhaustive_map enumerates 2^n labellings; n = {n} > 20 is too many")
    lines = clique_envelopes(mrf.envelopes(envelope))
    codes = np.arange(2**n, dtype=np.int64)
    Y = ((codes[:, None] >> np.arange(n)) & 1).astype(np.int8)
    energies = energy(mrf, Y, lines)
    if loss_augment is not None:
        truth = mrf.check_labels(loss_augment, "loss_augment")
        energies = energies - np.mean(truth != Y, axis=1)  # E(y) − Δ(y*, y)
    best = int(np.argmin(energies))
    return Y[best], float(energies[best])
