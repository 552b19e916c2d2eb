"""The one quadratic program of one-slack structural SVM learning, behind a tiny interface.

    min_{θ, ξ}  ½‖θ‖² + C·ξ
    s.t.        g_jᵀθ + ξ ≥ l_j   for every cut j,     ξ ≥ 0,     Aθ ≥ b.

The default solver is Clarabel (an interior-point method) through qpsolvers: the Hessian
diag(1, …, 1, 0) is only positive semi-definite, which rules out solvers such as quadprog that
need it strictly positive definite.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from seqpgm.errors import DependencyError, SolverError

__all__ = ["ClarabelQP", "LinearConstraints", "QPSolver", "solve_svm_qp"]


@dataclass(frozen=True)
class LinearConstraints:
    """Rows of ``matrix @ θ ≥ bound``, each with a name for error messages.

    Attributes
    ----------
    matrix : ndarray, shape (m, d)
    bound : ndarray, shape (m,)
    names : tuple of str, length m
    """

    matrix: NDArray[np.float64]
    bound: NDArray[np.float64]
    names: tuple[str, ...]

    def violations(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """How far each row is from holding (0 where it holds), shape (m,)."""
        return np.maximum(0.0, self.bound - self.matrix @ theta)


class QPSolver(Protocol):
    """Solves ``min ½xᵀPx + qᵀx s.t. Gx ≤ h``; returns x or None when it fails."""

    def __call__(
        self,
        P: NDArray[np.float64],
        q: NDArray[np.float64],
        G: NDArray[np.float64],
        h: NDArray[np.float64],
    ) -> NDArray[np.float64] | None: ...


class ClarabelQP:
    """Clarabel through qpsolvers (dense matrices: these QPs have ≤ a few hundred rows)."""

    def __init__(self, tol: float = 1e-10) -> None:
        self.tol = tol

    def __call__(
        self,
        P: NDArray[np.float64],
        q: NDArray[np.float64],
        G: NDArray[np.float64],
        h: NDArray[np.float64],
    ) -> NDArray[np.float64] | None:
        try:
            from qpsolvers import solve_qp
            from scipy.sparse import csc_matrix
        except ImportError:
            raise DependencyError(
                "MRF learning needs qpsolvers with clarabel: pip install 'seqpgm[mrf]'"
            ) from None
        return solve_qp(
            csc_matrix(P),
            q,
            csc_matrix(G),
            h,
            solver="clarabel",
            tol_gap_abs=self.tol,
            tol_gap_rel=self.tol,
            tol_feas=self.tol,
        )


def solve_svm_qp(
    cut_features: NDArray[np.float64],
    cut_losses: NDArray[np.float64],
    constraints: LinearConstraints,
    C: float,
    solver: QPSolver | None = None,
) -> tuple[NDArray[np.float64], float]:
    """Solve the one-slack QP over the cuts collected so far.

    Parameters
    ----------
    cut_features : ndarray, shape (n_cuts, d)
        g_j: the mean feature difference ψ(ŷ) − ψ(y*) of cut j (energies: ŷ must cost more).
    cut_losses : ndarray, shape (n_cuts,)
        l_j: the mean loss of cut j.
    constraints : LinearConstraints
        Aθ ≥ b on the parameters.
    C : float
        Weight of the slack.
    solver : QPSolver, optional
        Clarabel by default.

    Returns
    -------
    theta : ndarray, shape (d,)
    xi : float
        The slack, ≥ 0.

    Raises
    ------
    SolverError
        When the solver fails twice (the second time with a tiny proximal term on ξ that makes
        the problem strictly convex).
    """
    solver = solver or ClarabelQP()
    d = constraints.matrix.shape[1]
    n_cuts = cut_features.shape[0]
    P = np.zeros((d + 1, d + 1))
    P[:d, :d] = np.eye(d)
    q = np.zeros(d + 1)
    q[d] = C
    # G x ≤ h with x = [θ, ξ]
    rows = [
        np.hstack([-cut_features, -np.ones((n_cuts, 1))]),
        np.hstack([np.zeros((1, d)), -np.ones((1, 1))]),
        np.hstack([-constraints.matrix, np.zeros((constraints.matrix.shape[0], 1))]),
    ]
    G = np.vstack(rows)
    h = np.concatenate([-cut_losses, [0.0], -constraints.bound])
    for attempt in range(2):
        if attempt:
            P[d, d] = 1e-9  # retry strictly convex
        x = solver(P, q, G, h)
        if x is not None and np.all(np.isfinite(x)):
            return np.asarray(x[:d], dtype=np.float64), max(float(x[d]), 0.0)
    raise SolverError(
        f"the structural SVM quadratic program with {n_cuts} cuts and {d} parameters failed "
        "twice; try a smaller C or rescale the unary features"
    )
