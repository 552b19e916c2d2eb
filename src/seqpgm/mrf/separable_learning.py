"""The latent structural SVM of §4.3 for batches of separable MRFs with linear unaries.

The model of the intra-clique predictor (§5.2.2, §5.6.2): disjoint weighted cliques, no
pairwise terms, and unary costs that are a linear map of node features (stage 2 of §5.6.1: the
logits of the stage-1 network). With d_i = vᵀφ_i the cost of label 1 relative to label 0 of
node i, the energy of one MRF n is θᵀψ(y, z) (eq. 4.31) with

    θ = [θ^H_1, …, θ^H_G, v],     ψ(y, z) = [Σ_{c∈n, g(c)=1} ψ^H(y_c, z_c), …, Σ_{i∈n} y_i φ_i],

ψ^H and θ^H as in eq. 4.24/4.25, one θ^H per envelope (G = 1 shares one envelope, as the
thesis does; G = number of sectors learns one per sector). Learning is the CCCP of
Algorithms 3/4 (:class:`~seqpgm.mrf.learning._LatentCCCP`, shared with
:class:`~seqpgm.mrf.LatentSSVM`) under the constraints Aθ ≥ ε of eq. 4.30 for every θ^H; the
loss-augmented MAP of every example is one vectorised call of the closed form of
:mod:`seqpgm.mrf.separable`, and the joint features of all examples are a few ``bincount``
passes, so no Python loop runs over examples, cliques or nodes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import InputError, NotFittedError
from seqpgm.mrf.envelope import LowerLinearEnvelope, stack_lines
from seqpgm.mrf.learning import (
    _LatentCCCP,
    initial_envelope_theta,
    latent_envelope,
)
from seqpgm.mrf.qp import LinearConstraints, QPSolver
from seqpgm.mrf.separable import SeparableBatch, solve_lines

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix

__all__ = ["SeparableLatentSSVM"]


@dataclass(frozen=True)
class _Training:
    """A training batch with the sparse sums that turn node and clique terms into examples'.

    ``clique_sum`` (N·G × C) adds every clique's features into its (example, envelope) slot,
    ``node_sum`` (N × M) every node's into its example: one sparse product per feature
    block instead of a ``bincount`` per column.
    """

    batch: SeparableBatch
    clique_sum: csr_matrix
    node_sum: csr_matrix

    @classmethod
    def of(cls, batch: SeparableBatch) -> _Training:
        from scipy.sparse import csr_matrix  # here: `seqpgm --help` must not load scipy

        n, g = batch.n_examples, batch.n_envelopes
        slot = batch.example * g + batch.envelope
        ones = np.ones(batch.n_cliques)
        clique_sum = csr_matrix(
            (ones, (slot, np.arange(batch.n_cliques))), shape=(n * g, ones.size)
        )
        node_sum = csr_matrix(
            (np.ones(batch.n_nodes), (batch.node_example, np.arange(batch.n_nodes))),
            shape=(n, batch.n_nodes),
        )
        return cls(batch, clique_sum, node_sum)


class SeparableLatentSSVM(_LatentCCCP):
    """Latent structural SVM of envelopes and a linear unary map (eq. 4.24-4.34, 5.1).

    Parameters
    ----------
    n_lines : int
        K, the number of lines of every learned envelope.
    C : float
        Weight of the slack ξ in ½‖θ‖² + C·ξ (one slack over all examples, whose loss is the
        Hamming loss normalised by the example's number of nodes).
    max_outer, max_inner : int
        Iteration caps of the CCCP loop and of each inner cutting-plane loop.
    tol : float
        Stop the inner loop when no cut is violated by more than ``tol`` beyond ξ (or θ is
        unchanged to within ``tol``); stop CCCP when θ is unchanged or the latent objective
        (eq. 4.32) decreases by less than ``tol`` relative.
    eps : float
        Margin ε of the constraints Aθ ≥ ε (eq. 4.30) of every envelope.
    random_state : int, numpy Generator or None
        Seeds the initialisation of Algorithm 5.
    verbose : bool
        Print one line per inner iteration.
    qp_solver : QPSolver, optional
        Clarabel by default.

    Attributes
    ----------
    theta_ : ndarray, shape (G·(2K − 1) + F,)
        [θ^H of envelope 0, …, θ^H of envelope G − 1, v].
    envelopes_ : list of LowerLinearEnvelope, length G
        ``latent_envelope`` of every θ^H: the potential that inference uses.
    unary_weights_ : ndarray, shape (F,)
        v: d_i = vᵀφ_i is the cost of label 1 minus the cost of label 0 of node i.
    n_envelopes_, n_features_in_ : int
        G and F of the training batch.
    n_outer_, n_inner_ : int
        CCCP iterations and inner iterations summed over them.
    history_ : list of dict
        One entry per inner iteration (outer, iteration, objective, violation, xi,
        active_lines summed over the envelopes, seconds; latent_objective at the end of each
        outer iteration).
    converged_ : bool
        As for :class:`~seqpgm.mrf.LatentSSVM`; fit warns with
        :class:`~seqpgm.mrf.ConvergenceWarning` when it is False.
    fit_seconds_ : float

    Notes
    -----
    The thesis' θ^unary is one scalar weight of given unary costs (eq. 4.31); here the unary
    costs themselves are learned as a linear map of features, and only the difference of the
    two costs is parameterised, since Σ_i U[i, 0] does not depend on y (see
    ``docs/deviations.md``).
    """

    def __init__(
        self,
        n_lines: int = 10,
        C: float = 1000.0,
        max_outer: int = 100,
        max_inner: int = 100,
        tol: float = 1e-7,
        eps: float = 1e-15,
        random_state: int | np.random.Generator | None = None,
        verbose: bool = False,
        qp_solver: QPSolver | None = None,
    ) -> None:
        self.n_lines = n_lines
        self.C = C
        self.max_outer = max_outer
        self.max_inner = max_inner
        self.tol = tol
        self.eps = eps
        self.random_state = random_state
        self.verbose = verbose
        self.qp_solver = qp_solver

    @property
    def _block(self) -> int:
        """Length 2K − 1 of one θ^H."""
        return 2 * self.n_lines - 1

    def _n_features(self) -> int:
        return self.n_envelopes_ * self._block + self.n_features_in_

    def _constraints(self) -> LinearConstraints:
        """Aθ ≥ ε (eq. 4.30) for every envelope: a_1 ≥ ε, Δa_k ≤ −ε, Δb_k ≥ ε; v is free."""
        k, block, d = self.n_lines, self._block, self._n_features()
        signs = np.concatenate([[1.0], -np.ones(k - 1), np.ones(k - 1)])
        names = (
            ["a_1 ≥ ε"]
            + [f"a_{j + 1} − a_{j} ≤ −ε" for j in range(1, k)]
            + [f"b_{j + 1} − b_{j} ≥ ε" for j in range(1, k)]
        )
        n_rows = self.n_envelopes_ * block
        matrix = np.zeros((n_rows, d))
        matrix[np.arange(n_rows), np.arange(n_rows)] = np.tile(signs, self.n_envelopes_)
        labels = tuple(f"envelope {g}: {name}" for g in range(self.n_envelopes_) for name in names)
        return LinearConstraints(matrix, np.full(n_rows, float(self.eps)), labels)

    def _project(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """Clip solver round-off so that every θ^H satisfies Aθ ≥ ε exactly."""
        k = self.n_lines
        theta = theta.copy()
        table = theta[: self.n_envelopes_ * self._block].reshape(self.n_envelopes_, self._block)
        table[:, 0] = np.maximum(table[:, 0], self.eps)
        table[:, 1:k] = np.minimum(table[:, 1:k], -self.eps)
        table[:, k:] = np.maximum(table[:, k:], self.eps)
        return theta

    def _theta_table(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """θ^H of every envelope, shape (G, 2K − 1)."""
        return theta[: self.n_envelopes_ * self._block].reshape(self.n_envelopes_, self._block)

    def _unary_weights(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return theta[self.n_envelopes_ * self._block :]

    def _envelopes(self, theta: NDArray[np.float64]) -> list[LowerLinearEnvelope]:
        return [latent_envelope(row) for row in self._theta_table(theta)]

    def _active_lines(self, theta: NDArray[np.float64]) -> int:
        """Active lines summed over the envelopes, for the history."""
        return sum(e.n_active for e in self._envelopes(theta))

    # -- model --------------------------------------------------------------------------------
    def _joint_features(
        self, data: _Training, labels: NDArray[np.int8], theta: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """ψ(y, z) of every example with z completed for y under θ (eq. 4.25, 4.28), (N, d)."""
        batch, k = data.batch, self.n_lines
        values = batch.clique_values(labels)
        steps = self._theta_table(theta)[batch.envelope]  # (C, 2K − 1)
        z = (values[:, None] * steps[:, 1:k] + steps[:, k:] < 0).astype(np.float64)
        clique_features = np.concatenate([values[:, None], values[:, None] * z, z], axis=1)
        envelope_part = (data.clique_sum @ clique_features).reshape(batch.n_examples, -1)
        unary_part = data.node_sum @ (batch.features * labels[:, None])
        return np.concatenate([envelope_part, unary_part], axis=1)

    def _map(
        self, batch: SeparableBatch, theta: NDArray[np.float64], unary_diff: NDArray[np.float64]
    ) -> NDArray[np.int8]:
        # Redundant lines never beat the others (module docstring of seqpgm.mrf.separable),
        # so the reduced envelopes give the same minimum with fewer passes over the nodes.
        slopes, intercepts = stack_lines([e.reduced() for e in self._envelopes(theta)])
        clique_row = batch.envelope if self.n_envelopes_ > 1 else None
        return solve_lines(
            unary_diff,
            batch.weights,
            batch.clique,
            batch.n_cliques,
            slopes,
            intercepts,
            clique_row,
        ).labels

    def _truth_features(
        self, theta: NDArray[np.float64], data: _Training, labels: NDArray[np.int8]
    ) -> NDArray[np.float64]:
        """ψ(y*, z*) of every example, z* completed under θ (eq. 4.33), shape (N, d)."""
        return self._joint_features(data, labels, theta)

    def _most_violated(
        self, theta: NDArray[np.float64], data: _Training, labels: NDArray[np.int8]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Features (N, d) and Hamming losses (N,) of every example's loss-augmented MAP.

        min_y E(y) − Δ(y*, y) with Δ the Hamming loss normalised per example: the wrong label
        of every node costs 1/n_example less, i.e. d_i falls by (1 − 2y*_i)/n_example.
        """
        batch = data.batch
        unary_diff = batch.features @ self._unary_weights(theta)
        unary_diff = unary_diff - (1.0 - 2.0 * labels) / batch.example_sizes[batch.node_example]
        predicted = self._map(batch, theta, unary_diff)
        wrong = data.node_sum @ (predicted != labels).astype(np.float64)
        return self._joint_features(data, predicted, theta), wrong / batch.example_sizes

    def _initial_theta(self, data: _Training, labels: NDArray[np.int8]) -> NDArray:
        """Algorithm 5 on each envelope's ground-truth clique values; v starts at 0.

        v does not enter the first latent completion (eq. 4.28 reads θ^H only), so its start
        does not matter to CCCP.
        """
        rng = np.random.default_rng(self.random_state)
        batch = data.batch
        values = batch.clique_values(labels)
        blocks = [
            initial_envelope_theta(np.unique(values[batch.envelope == g]), self.n_lines, rng)
            for g in range(self.n_envelopes_)
        ]
        return self._project(np.concatenate([*blocks, np.zeros(self.n_features_in_)]))

    # -- estimator API ------------------------------------------------------------------------
    def _check_batch(self, batch: SeparableBatch, name: str = "batch") -> None:
        if not isinstance(batch, SeparableBatch):
            raise InputError(f"{name} must be a SeparableBatch, got {type(batch).__name__}")
        if batch.features is None:
            raise InputError(
                f"{name} has no features: build it with SeparableBatch(..., features=(M, F)), "
                "the node features that the unary map reads"
            )

    def fit(self, batch: SeparableBatch, labels: ArrayLike) -> SeparableLatentSSVM:
        """Learn the envelopes and the unary map from a batch and its ground truth.

        Parameters
        ----------
        batch : SeparableBatch
            With features (M, F); every example is one MRF (e.g. one time step).
        labels : array_like of {0, 1}, shape (M,)

        Returns
        -------
        self

        Warns
        -----
        ConvergenceWarning
            When it stops at ``max_outer``, after an inner loop cut at ``max_inner``, or on a
            rise of the latent objective (``converged_`` is then False).
        """
        self._validate_params()
        self._check_batch(batch)
        truth = batch.check_labels(labels)
        self.n_envelopes_ = batch.n_envelopes
        self.n_features_in_ = int(batch.features.shape[1])
        started = time.perf_counter()
        history: list[dict[str, float]] = []
        theta, outer, n_inner, reason = self._cccp(_Training.of(batch), truth, history, started)
        self.theta_ = theta
        self.envelopes_ = self._envelopes(theta)
        self.unary_weights_ = self._unary_weights(theta).copy()
        self.n_outer_ = outer
        self.n_inner_ = n_inner
        self.history_ = history
        self.converged_ = reason is None
        self.fit_seconds_ = time.perf_counter() - started
        self.fit_params_ = self.get_params(deep=False)
        if reason is not None:
            self._warn_not_converged(reason)
        return self

    def _fitted_theta(self, batch: SeparableBatch) -> NDArray[np.float64]:
        if not hasattr(self, "theta_"):
            raise NotFittedError(
                f"this {type(self).__name__} is not fitted yet; call fit(batch, labels) first"
            )
        self._check_batch(batch)
        if batch.features.shape[1] != self.n_features_in_:
            raise InputError(
                f"batch has {batch.features.shape[1]} features per node, the model was fitted "
                f"on {self.n_features_in_}"
            )
        if batch.n_envelopes != self.n_envelopes_:
            raise InputError(
                f"batch has {batch.n_envelopes} envelope ids, the model learned "
                f"{self.n_envelopes_} envelopes"
            )
        return self.theta_

    def unary_diff(self, batch: SeparableBatch) -> NDArray[np.float64]:
        """d_i = vᵀφ_i of every node under the learned map, shape (M,)."""
        fitted = self._as_fitted()  # set_params after fit waits for the next fit
        return batch.features @ fitted._unary_weights(self._fitted_theta(batch))

    def predict(self, batch: SeparableBatch) -> NDArray[np.int8]:
        """MAP labels of every node under the learned envelopes and unary map, shape (M,)."""
        theta = self._fitted_theta(batch)
        fitted = self._as_fitted()  # set_params after fit waits for the next fit
        return fitted._map(batch, theta, batch.features @ fitted._unary_weights(theta))

    def score(self, batch: SeparableBatch, labels: ArrayLike) -> float:
        """Node accuracy: the share of all nodes of the batch labelled correctly."""
        self._check_batch(batch)
        truth = batch.check_labels(labels)
        return float(np.mean(self.predict(batch) == truth))
