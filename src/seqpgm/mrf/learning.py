"""Learning lower linear envelope MRFs (thesis §4.3) and the Gould-2015 baseline.

Both learners follow the scikit-learn estimator contract and share one one-slack cutting-plane
core (:func:`_cutting_plane`); they differ only in their joint features, their parameter
constraints and how parameters become an envelope:

* :class:`LatentSSVM` (Algorithms 3/4): θ = [θ^H (eq. 4.24), θ^unary, θ^pairwise]; the latent z
  of every clique is completed by eq. 4.28; a CCCP outer loop imputes z* for the ground truth
  and an inner structural SVM (eq. 4.34) learns θ under Aθ ≥ ε (eq. 4.29/4.30).
* :class:`EnvelopeSSVM` (Gould 2015): the envelope sampled at W = k/K with linear
  interpolation features, concavity constraints, one structural SVM from θ = 0.

Energies are minimised, so a cut asks the loss-augmented labelling ŷ to cost at least Δ(y*, ŷ)
more than the ground truth, up to the slack ξ.

Pairwise edges: with ``learn_pairwise=True`` a learned weight θ^pairwise ≥ 0 multiplies the
MRFs' edge weights; with ``learn_pairwise=False`` (the default) the edges keep the weights they
were given (θ^pairwise = 1, not learned), and that fixed part of the energy enters every cut as
a constant. A learner that stops at an iteration cap warns with :class:`ConvergenceWarning`.
"""

from __future__ import annotations

import copy
import inspect
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import InputError, NotFittedError
from seqpgm.mrf._cliques import unary_pairwise
from seqpgm.mrf.envelope import LowerLinearEnvelope
from seqpgm.mrf.model import BinaryMRF
from seqpgm.mrf.qp import LinearConstraints, QPSolver, solve_svm_qp

__all__ = [
    "ConvergenceWarning",
    "EnvelopeSSVM",
    "LatentSSVM",
    "initial_envelope_theta",
    "latent_envelope",
]


class ConvergenceWarning(UserWarning):
    """A learner stopped at an iteration cap before its stopping criterion held.

    The fitted model is the best one found (``converged_`` is False); raise the cap
    (``max_iter``, ``max_inner``, ``max_outer``) or ``tol`` to let it finish. As in
    scikit-learn, silence it with ``warnings.simplefilter("ignore", ConvergenceWarning)``.
    """


# -- shared pieces ----------------------------------------------------------------------------
class _Estimator:
    """get_params / set_params / repr from the ``__init__`` signature (scikit-learn style).

    Hyper-parameters set after ``fit`` take effect at the next ``fit``: ``predict`` and the
    other methods that need learned state use the model as it was fitted
    (:meth:`_as_fitted`), as scikit-learn's estimators do.
    """

    fit_params_: dict[str, Any]

    @classmethod
    def _param_names(cls) -> list[str]:
        signature = inspect.signature(cls.__init__)
        return [name for name in signature.parameters if name != "self"]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Hyper-parameters as given to ``__init__``.

        Parameters
        ----------
        deep : bool
            Also those of the estimators among them, as ``name__parameter`` (e.g.
            ``learner__C``), scikit-learn's convention.

        Returns
        -------
        dict
        """
        params = {name: getattr(self, name) for name in self._param_names()}
        if deep:
            for name, value in list(params.items()):
                if isinstance(value, _Estimator):
                    inner = value.get_params(deep=True)
                    params.update({f"{name}__{key}": v for key, v in inner.items()})
        return params

    def set_params(self, **params: Any) -> _Estimator:
        """Set hyper-parameters, ``name__parameter`` for those of a nested estimator.

        Returns
        -------
        self

        Raises
        ------
        InputError
            For an unknown name, or ``name__…`` where ``name`` holds no estimator.
        """
        valid = set(self._param_names())
        nested: dict[str, dict[str, Any]] = {}
        for key, value in params.items():
            name, _, inner = key.partition("__")
            if name not in valid:
                raise InputError(
                    f"{type(self).__name__} has no parameter {name!r}; valid: {sorted(valid)}"
                )
            if inner:
                nested.setdefault(name, {})[inner] = value
            else:
                setattr(self, name, value)
        # after the plain ones, so that learner=X, learner__C=1 sets C of the new X
        for name, inner_params in nested.items():
            estimator = getattr(self, name)
            if not isinstance(estimator, _Estimator):
                raise InputError(
                    f"{type(self).__name__}.{name} is {estimator!r}, not an estimator, so "
                    f"{', '.join(f'{name}__{key}' for key in inner_params)} cannot be set; give "
                    f"{name}= an estimator first"
                )
            estimator.set_params(**inner_params)
        return self

    def _as_fitted(self) -> Any:
        """A shallow copy with the hyper-parameters of the last ``fit`` (call it once fitted)."""
        view = copy.copy(self)
        view.__dict__.update(self.fit_params_)
        return view

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"


class _CuttingPlaneLearner(_Estimator):
    """History records and the convergence warning of every cutting-plane learner."""

    verbose: bool
    tol: float
    history_: list[dict[str, float]]

    def _recorder(
        self, history: list[dict[str, float]], started: float, outer: int
    ) -> Callable[[dict[str, float]], None]:
        def record(entry: dict[str, float]) -> None:
            entry = {"outer": outer, **entry, "seconds": time.perf_counter() - started}
            history.append(entry)
            if self.verbose:
                print(
                    f"outer {outer} iteration {entry['iteration']}: objective "
                    f"{entry['objective']:.6g} violation {entry['violation']:.3g} "
                    f"lines {entry['active_lines']}"
                )

        return record

    def _warn_not_converged(self, reason: str) -> None:
        violation = self.history_[-1]["violation"] if self.history_ else float("nan")
        warnings.warn(
            f"{type(self).__name__} did not converge: {reason} (last cut violated by "
            f"{violation:.3g} beyond ξ, tol = {self.tol:g}); the fitted θ is the best found. "
            "Raise the iteration cap or tol.",
            ConvergenceWarning,
            stacklevel=3,
        )


class _EnvelopeLearner(_CuttingPlaneLearner):
    """predict / score shared by the learners; subclasses define how θ labels one MRF."""

    learn_pairwise: bool

    def _predict_one(
        self, mrf: BinaryMRF, theta: NDArray[np.float64], loss_augment: NDArray | None = None
    ) -> NDArray[np.int8]:
        raise NotImplementedError  # pragma: no cover - every learner overrides it

    def _joint_feature(
        self, mrf: BinaryMRF, y: NDArray[np.int8], theta: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        raise NotImplementedError  # pragma: no cover - every learner overrides it

    def _check_fit_input(
        self, mrfs: Sequence[BinaryMRF], labels: Sequence[ArrayLike]
    ) -> tuple[list[BinaryMRF], list[NDArray[np.int8]]]:
        mrf_list, label_list = _check_training_set(mrfs, labels)
        if not any(m.n_cliques for m in mrf_list):
            raise InputError("no training MRF has cliques, so there is no envelope to learn")
        if self.learn_pairwise and not any(m.n_edges for m in mrf_list):
            raise InputError("learn_pairwise=True but no training MRF has pairwise edges")
        return mrf_list, label_list

    def _fixed_energy(self, mrf: BinaryMRF, y: NDArray[np.int8]) -> float:
        """The part of the energy that θ does not weight: the pairwise term when not learned."""
        if self.learn_pairwise or not mrf.n_edges:
            return 0.0
        return _base_features(mrf, y)[1]

    def _most_violated(
        self, theta: NDArray[np.float64], mrfs: list[BinaryMRF], labels: list[NDArray[np.int8]]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Features and margins of every example's loss-augmented MAP labelling under θ.

        The margin a cut asks of θ is Δ(y*, ŷ) less the energy difference that θ does not
        weight (the fixed pairwise term, see :meth:`_fixed_energy`): θ·(ψ(ŷ) − ψ(y*)) +
        P(ŷ) − P(y*) ≥ Δ − ξ. Without fixed terms it is the normalised Hamming loss.
        """
        features, margins = [], []
        for mrf, y in zip(mrfs, labels, strict=True):
            y_hat = self._predict_one(mrf, theta, loss_augment=y)
            features.append(self._joint_feature(mrf, y_hat, theta))
            fixed = self._fixed_energy(mrf, y_hat) - self._fixed_energy(mrf, y)
            margins.append(np.mean(y_hat != y) - fixed)
        return np.array(features), np.array(margins)

    def _truth_features(
        self, theta: NDArray[np.float64], mrfs: list[BinaryMRF], labels: list[NDArray[np.int8]]
    ) -> NDArray[np.float64]:
        """ψ of every ground truth (with z completed under θ where the model is latent)."""
        return np.array(
            [self._joint_feature(m, y, theta) for m, y in zip(mrfs, labels, strict=True)]
        )

    def _fitted(self) -> tuple[_EnvelopeLearner, NDArray[np.float64]]:
        """The model as fitted (see :meth:`_as_fitted`) and its θ as inference takes it."""
        if not hasattr(self, "theta_"):
            raise NotFittedError(
                f"this {type(self).__name__} is not fitted yet; call fit(mrfs, labels) first"
            )
        fitted = self._as_fitted()
        return fitted, self.theta_ if fitted.learn_pairwise else self.theta_[:-1]

    def _predict_flat(self, mrfs: Sequence[BinaryMRF]) -> list[NDArray[np.int8]]:
        fitted, theta = self._fitted()
        mrf_list, _ = _check_training_set(mrfs, None)
        return [fitted._predict_one(m, theta) for m in mrf_list]

    def predict(self, mrfs: Sequence[BinaryMRF]) -> list[NDArray[np.int8]]:
        """MAP labels of each MRF under the learned parameters.

        Parameters
        ----------
        mrfs : list of BinaryMRF

        Returns
        -------
        list of ndarray of int8
            Shape ``mrf.grid_shape`` (H, W) for an image MRF (``BinaryMRF.grid``, the
            checkerboards), else (n_nodes,).
        """
        mrf_list, _ = _check_training_set(mrfs, None)
        return [
            labels if mrf.grid_shape is None else mrf.to_image(labels)
            for mrf, labels in zip(mrf_list, self._predict_flat(mrf_list), strict=True)
        ]

    def score(self, mrfs: Sequence[BinaryMRF], labels: Sequence[ArrayLike]) -> float:
        """Pixel accuracy: the share of all nodes of all MRFs labelled correctly."""
        mrf_list, label_list = _check_training_set(mrfs, labels)
        predictions = self._predict_flat(mrf_list)
        correct = sum(int(np.sum(p == y)) for p, y in zip(predictions, label_list, strict=True))
        return correct / sum(m.n_nodes for m in mrf_list)


def _check_number(name: str, value: object, *, integer: bool = False, strict: bool = True) -> None:
    """A hyper-parameter must be a finite number (an int where asked), > 0 (or ≥ 0)."""
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, kinds) or not np.isfinite(value):
        what = "an integer" if integer else "a finite number"
        raise InputError(f"{name} must be {what}, got {value!r}")
    if value < 0 or (strict and value == 0):
        raise InputError(f"{name} must be {'> 0' if strict else '≥ 0'}, got {value!r}")


def _check_training_set(
    mrfs: Sequence[BinaryMRF], labels: Sequence[ArrayLike] | None
) -> tuple[list[BinaryMRF], list[NDArray[np.int8]]]:
    if isinstance(mrfs, BinaryMRF):
        raise InputError("mrfs must be a list of BinaryMRF (wrap a single MRF in a list)")
    mrf_list = list(mrfs)
    if not mrf_list:
        raise InputError("mrfs is empty: at least one MRF is needed")
    for index, mrf in enumerate(mrf_list):
        if not isinstance(mrf, BinaryMRF):
            raise InputError(f"mrfs[{index}] must be a BinaryMRF, got {type(mrf).__name__}")
    if labels is None:
        return mrf_list, []
    label_list = list(labels)
    if len(label_list) != len(mrf_list):
        raise InputError(
            f"mrfs and labels must have the same length: {len(mrf_list)} MRFs, "
            f"{len(label_list)} label arrays"
        )
    checked = [
        mrf.check_labels(y, f"labels[{i}]")
        for i, (mrf, y) in enumerate(zip(mrf_list, label_list, strict=True))
    ]
    return mrf_list, checked


def _base_features(mrf: BinaryMRF, y: NDArray[np.int8]) -> tuple[float, float]:
    """ψ^unary = Σ_i U[i, y_i] and ψ^pairwise = Σ_(i,j) w_ij·[y_i ≠ y_j]."""
    unary, pairwise = unary_pairwise(mrf, y)
    return float(unary), float(pairwise)


@dataclass
class _Problem:
    """What the cutting-plane core needs from a learner, for the current outer iteration."""

    n_features: int
    constraints: LinearConstraints
    truth_features: NDArray[np.float64]  # (N, d), fixed during the inner loop
    # θ → for every example the loss-augmented labelling's features (N, d) and margins (N,)
    most_violated: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]]
    project: Callable[[NDArray[np.float64]], NDArray[np.float64]]
    describe: Callable[[NDArray[np.float64]], int]  # θ → active lines, for the history


def _cutting_plane(
    problem: _Problem,
    C: float,
    max_iter: int,
    tol: float,
    solver: QPSolver | None,
    record: Callable[[dict[str, float]], None],
) -> tuple[NDArray[np.float64], float, int, bool]:
    """One-slack cutting-plane structural SVM (Joachims et al. 2009), energies minimised.

    Returns θ, ξ, the number of iterations and whether it converged (no cut violated by more
    than ``tol`` beyond ξ, or θ unchanged between iterations).
    """
    d = problem.n_features
    cut_features = np.zeros((0, d))
    cut_losses = np.zeros(0)
    theta_previous: NDArray[np.float64] | None = None
    for iteration in range(1, max_iter + 1):
        theta, xi = solve_svm_qp(cut_features, cut_losses, problem.constraints, C, solver)
        theta = problem.project(theta)
        features, losses = problem.most_violated(theta)  # losses: the margins asked
        gradient = (features - problem.truth_features).mean(axis=0)
        loss = float(losses.mean())
        violation = loss - float(gradient @ theta)  # the slack this cut would need
        record(
            {
                "iteration": iteration,
                "objective": 0.5 * float(theta @ theta) + C * max(xi, violation, 0.0),
                "qp_objective": 0.5 * float(theta @ theta) + C * xi,
                "violation": violation - xi,
                "xi": xi,
                "active_lines": problem.describe(theta),
            }
        )
        unchanged = theta_previous is not None and np.allclose(
            theta, theta_previous, rtol=0.0, atol=tol * (1.0 + np.abs(theta).max())
        )
        if violation <= xi + tol or (unchanged and iteration > 1):
            return theta, xi, iteration, True
        theta_previous = theta
        cut_features = np.vstack([cut_features, gradient])
        cut_losses = np.append(cut_losses, loss)
    return theta, xi, max_iter, False


# -- latent structural SVM ---------------------------------------------------------------------
def latent_envelope(theta_h: ArrayLike) -> LowerLinearEnvelope:
    """The envelope equal to ``min_z θ^H·ψ^H(W, z)`` for any θ^H with Δa ≤ 0 and Δb ≥ 0.

    With z completed per line by eq. 4.28 the latent energy is
    ``a_1·W + Σ_k min(0, Δa_k·W + Δb_k)``: a sum of hinges, each switching on past its
    breakpoint −Δb_k/Δa_k. Taking the hinges in order of their breakpoints (which eq. 4.20
    assumes) turns that into K lines through :meth:`LowerLinearEnvelope.from_theta`; when the
    breakpoints are already ordered this is ``from_theta(theta_h)`` itself.
    """
    t = np.asarray(theta_h, dtype=np.float64)
    k = (t.size + 1) // 2
    slope_steps, intercept_steps = t[1:k], t[k:]
    with np.errstate(divide="ignore", invalid="ignore"):
        breakpoints = np.where(slope_steps < 0, intercept_steps / -slope_steps, np.inf)
    order = np.argsort(breakpoints, kind="stable")
    return LowerLinearEnvelope.from_theta(
        np.concatenate([t[:1], slope_steps[order], intercept_steps[order]])
    )


def initial_envelope_theta(
    values: NDArray[np.float64], n_lines: int, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Algorithm 5: θ^H of lines through sample points below the previous line, one per gap 1/K.

    Parameters
    ----------
    values : ndarray, shape (V,)
        The distinct ground-truth clique values W_c, increasing.
    n_lines : int
        K.
    rng : numpy Generator
        Draws a_1 ~ U(0, 10⁶) and each sample point's height.

    Returns
    -------
    ndarray, shape (2K − 1,)
        θ^H (eq. 4.24) before projection onto Aθ ≥ ε.
    """
    gap = 1.0 / n_lines
    slopes, intercepts = [rng.uniform(0.0, 1e6)], [0.0]
    point = (0.0, 0.0)
    while len(slopes) < n_lines:
        # the next value more than one gap beyond the last sample point (values increase)
        beyond = np.flatnonzero(values - point[0] > gap)
        if not beyond.size:
            break
        w = float(values[beyond[0]])
        upper = slopes[-1] * w + intercepts[-1]
        height = rng.uniform(upper - 0.5, upper)
        slope = (height - point[1]) / (w - point[0])
        slopes.append(slope)
        intercepts.append(point[1] - slope * point[0])
        point = (w, float(height))
    while len(slopes) < n_lines:  # the remaining lines repeat the last one
        slopes.append(slopes[-1])
        intercepts.append(intercepts[-1])
    return LowerLinearEnvelope(slopes, intercepts).theta


def _complete_latent(theta_h: NDArray[np.float64], values: NDArray[np.float64]) -> NDArray[np.int8]:
    """Eq. 4.28 per line in θ's own order: z_k = 1 iff Δa_k·W + Δb_k < 0, shape (C, K − 1)."""
    k = (theta_h.size + 1) // 2
    return (np.multiply.outer(values, theta_h[1:k]) + theta_h[k:] < 0).astype(np.int8)


class _LatentCCCP(_CuttingPlaneLearner):
    """The CCCP loop of Algorithms 3/4 around the one-slack inner SVM, for any latent model.

    A subclass defines the model through ``_initial_theta(data, labels)``,
    ``_truth_features(θ, data, labels)`` (ψ(y*, z*) with z* completed under θ, eq. 4.33),
    ``_most_violated(θ, data, labels)`` (features and margins of the loss-augmented MAP),
    ``_n_features``, ``_constraints``, ``_project`` and ``_active_lines(θ)``; ``data`` and
    ``labels`` are passed through untouched (lists of MRFs, or one batch of separable MRFs).
    """

    n_lines: int
    C: float
    max_outer: int
    max_inner: int
    eps: float
    qp_solver: QPSolver | None

    def _validate_params(self) -> None:
        """The settings both latent learners share (checked at fit)."""
        _check_number("n_lines", self.n_lines, integer=True)
        _check_number("C", self.C)
        _check_number("max_outer", self.max_outer, integer=True)
        _check_number("max_inner", self.max_inner, integer=True)
        _check_number("tol", self.tol, strict=False)
        _check_number("eps", self.eps, strict=False)

    def _cccp(
        self,
        data: Any,
        labels: Any,
        history: list[dict[str, float]],
        started: float,
    ) -> tuple[NDArray[np.float64], int, int, str | None]:
        """Algorithm 3's CCCP loop: θ, outer and inner iterations, why it did not converge."""
        theta = self._initial_theta(data, labels)
        n_inner = 0
        outer = 0
        best_objective = np.inf
        cut_short = f"its inner loop stopped at max_inner = {self.max_inner} iterations"
        for outer in range(1, self.max_outer + 1):
            # CCCP step 1: impute z* for the ground truth under the current θ (eq. 4.33).
            truth = self._truth_features(theta, data, labels)
            problem = _Problem(
                n_features=self._n_features(),
                constraints=self._constraints(),
                truth_features=truth,
                most_violated=lambda th: self._most_violated(th, data, labels),
                project=self._project,
                describe=self._active_lines,
            )

            # CCCP step 2: the structural SVM of eq. 4.34 with z* fixed.
            new_theta, _, iterations, inner_converged = _cutting_plane(
                problem,
                self.C,
                self.max_inner,
                self.tol,
                self.qp_solver,
                self._recorder(history, started, outer),
            )
            n_inner += iterations
            # The latent objective (eq. 4.32) at the new θ, with z* completed under it.
            objective = self._latent_objective(new_theta, data, labels)
            history[-1]["latent_objective"] = objective
            unchanged = np.allclose(
                new_theta, theta, rtol=0.0, atol=self.tol * (1.0 + np.abs(new_theta).max())
            )
            if objective > best_objective:
                # CCCP decreases the objective; a rise means the inner solve stalled. An inner
                # loop stops within tol of the loss, so its objective is only known to C·tol: a
                # rise within that is CCCP at rest, not a failure.
                if objective - best_objective <= self.C * self.tol:
                    reason = None if inner_converged else f"at outer iteration {outer} {cut_short}"
                    return theta, outer, n_inner, reason
                stop = "" if inner_converged else f"; {cut_short}"
                return theta, outer, n_inner, f"the latent objective rose at outer {outer}{stop}"
            stalled = best_objective - objective <= self.tol * max(1.0, abs(objective))
            theta, best_objective = new_theta, objective
            if unchanged or stalled:
                # an inner loop cut short by max_inner can leave θ "unchanged" without a solution
                reason = None if inner_converged else f"at outer iteration {outer} {cut_short}"
                return theta, outer, n_inner, reason
        return theta, outer, n_inner, f"it stopped at max_outer = {self.max_outer} CCCP iterations"

    def _latent_objective(self, theta: NDArray[np.float64], data: Any, labels: Any) -> float:
        """½‖θ‖² + C·max(0, mean_n Δ_n − E(ŷ_n) + min_z E(y_n, z)) (eq. 4.32, one slack)."""
        features, losses = self._most_violated(theta, data, labels)
        gradient = (features - self._truth_features(theta, data, labels)).mean(axis=0)
        return 0.5 * float(theta @ theta) + self.C * max(
            0.0, float(losses.mean() - gradient @ theta)
        )


class LatentSSVM(_LatentCCCP, _EnvelopeLearner):
    """Latent structural SVM for lower linear envelope MRFs (thesis §4.3, Algorithms 3-5).

    Parameters
    ----------
    n_lines : int
        K, the number of lines of the learned envelope (shared by all cliques).
    C : float
        Weight of the slack ξ in ½‖θ‖² + C·ξ.
    max_outer, max_inner : int
        Iteration caps of the CCCP loop and of each inner cutting-plane loop.
    tol : float
        Stop the inner loop when no cut is violated by more than ``tol`` beyond ξ (or θ is
        unchanged to within ``tol``); stop CCCP when θ is unchanged to within ``tol``.
    eps : float
        Margin ε of the concavity constraints Aθ ≥ ε (eq. 4.30).
    learn_pairwise : bool
        True: learn θ^pairwise ≥ 0, a weight multiplying the MRFs' edge weights (the training
        MRFs must have edges). False: the edges keep the weights they were given
        (θ^pairwise = 1, fixed, not learned); MRFs without edges are unaffected.
    random_state : int, numpy Generator or None
        Seeds the initialisation of Algorithm 5.
    verbose : bool
        Print one line per inner iteration.

    Attributes
    ----------
    theta_ : ndarray, shape (2K + 1,)
        [θ^H, θ^unary, θ^pairwise] (eq. 4.31); θ^pairwise = 1 when not learned.
    envelope_ : LowerLinearEnvelope
        The learned potential, ``latent_envelope(theta_[:2K − 1])``.
    unary_weight_, pairwise_weight_ : float
    n_outer_, n_inner_ : int
        CCCP iterations and inner iterations summed over them.
    history_ : list of dict
        One entry per inner iteration: outer, iteration, objective, violation, xi,
        active_lines, seconds (since fit began).
    converged_ : bool
        True when CCCP stopped by its own criterion (θ unchanged or the latent objective no
        longer decreasing by more than ``tol``) after an inner loop that converged (no cut
        violated by more than ``tol`` beyond ξ). False when it stopped at ``max_outer``, when
        its last inner loop stopped at ``max_inner``, or when the latent objective rose; fit
        then warns with :class:`ConvergenceWarning`.
    fit_seconds_ : float
        Wall time of ``fit``.

    Warns
    -----
    ConvergenceWarning
        When ``fit`` ends with ``converged_`` False.
    """

    def __init__(
        self,
        n_lines: int = 10,
        C: float = 1000.0,
        max_outer: int = 100,
        max_inner: int = 100,
        tol: float = 1e-7,
        eps: float = 1e-15,
        learn_pairwise: bool = False,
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
        self.learn_pairwise = learn_pairwise
        self.random_state = random_state
        self.verbose = verbose
        self.qp_solver = qp_solver

    def _n_features(self) -> int:
        return 2 * self.n_lines + (1 if self.learn_pairwise else 0)

    def _constraints(self) -> LinearConstraints:
        """Aθ ≥ ε (eq. 4.30): a_1 ≥ ε, Δa_k ≤ −ε, Δb_k ≥ ε, and θ^pairwise ≥ 0."""
        k, d = self.n_lines, self._n_features()
        rows, bounds, names = [], [], []

        def add(index: int, sign: float, bound: float, name: str) -> None:
            row = np.zeros(d)
            row[index] = sign
            rows.append(row)
            bounds.append(bound)
            names.append(name)

        add(0, 1.0, self.eps, "a_1 ≥ ε")
        for j in range(1, k):
            add(j, -1.0, self.eps, f"a_{j + 1} − a_{j} ≤ −ε")
        for j in range(k, 2 * k - 1):
            add(j, 1.0, self.eps, f"b_{j - k + 2} − b_{j - k + 1} ≥ ε")
        if self.learn_pairwise:
            add(2 * k, 1.0, 0.0, "θ^pairwise ≥ 0")
        return LinearConstraints(np.array(rows), np.array(bounds), tuple(names))

    def _project(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """Clip solver round-off so that θ satisfies Aθ ≥ ε exactly."""
        k = self.n_lines
        theta = theta.copy()
        theta[0] = max(theta[0], self.eps)
        theta[1:k] = np.minimum(theta[1:k], -self.eps)
        theta[k : 2 * k - 1] = np.maximum(theta[k : 2 * k - 1], self.eps)
        if self.learn_pairwise:
            theta[2 * k] = max(theta[2 * k], 0.0)
        return theta

    def _split(self, theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], float, float]:
        k = self.n_lines
        pairwise = float(theta[2 * k]) if self.learn_pairwise else 1.0
        return theta[: 2 * k - 1], float(theta[2 * k - 1]), pairwise

    # -- model --------------------------------------------------------------------------------
    def _joint_feature(
        self, mrf: BinaryMRF, y: NDArray[np.int8], theta: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """ψ(y, z) with z completed for y under θ^H (eq. 4.25, 4.28, 4.31)."""
        values = mrf.clique_index.values(y)
        z = _complete_latent(self._split(theta)[0], values)
        unary, pairwise = _base_features(mrf, y)
        parts = [
            [values.sum()],
            values @ z,
            z.sum(axis=0),
            [unary],
        ]
        if self.learn_pairwise:
            parts.append([pairwise])
        return np.concatenate(parts)

    def _predict_one(
        self, mrf: BinaryMRF, theta: NDArray[np.float64], loss_augment: NDArray | None = None
    ) -> NDArray[np.int8]:
        theta_h, unary_weight, pairwise_weight = self._split(theta)
        model = mrf._reweighted(unary_weight, pairwise_weight)
        envelope = latent_envelope(theta_h) if mrf.n_cliques else None
        return model.map(envelope, loss_augment=loss_augment).labels

    def _initial_theta(self, mrfs: list[BinaryMRF], labels: list[NDArray[np.int8]]) -> NDArray:
        """Algorithm 5 on the ground truth's clique values; θ^unary (and θ^pairwise) start at 1."""
        rng = np.random.default_rng(self.random_state)
        values = np.unique(
            np.concatenate([m.clique_index.values(y) for m, y in zip(mrfs, labels, strict=True)])
        )
        theta_h = initial_envelope_theta(values, self.n_lines, rng)
        theta = np.concatenate([theta_h, [1.0], [1.0] if self.learn_pairwise else []])
        return self._project(theta)

    def _active_lines(self, theta: NDArray[np.float64]) -> int:
        """Active lines of the envelope that θ gives, for the history."""
        return latent_envelope(self._split(theta)[0]).n_active

    # -- estimator API ------------------------------------------------------------------------
    def fit(self, mrfs: Sequence[BinaryMRF], labels: Sequence[ArrayLike]) -> LatentSSVM:
        """Learn θ from MRFs (their unary costs are the features) and ground-truth labels.

        Parameters
        ----------
        mrfs : list of BinaryMRF
            At least one with cliques (and with edges when ``learn_pairwise``).
        labels : list of array_like of {0, 1}, each shape (n_nodes,) (or the MRF's grid_shape)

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
        mrf_list, label_list = self._check_fit_input(mrfs, labels)
        started = time.perf_counter()
        history: list[dict[str, float]] = []
        theta, outer, n_inner, reason = self._cccp(mrf_list, label_list, history, started)
        self.theta_ = np.concatenate([theta, [] if self.learn_pairwise else [1.0]])
        theta_h, self.unary_weight_, self.pairwise_weight_ = self._split(theta)
        self.envelope_ = latent_envelope(theta_h)
        self.n_outer_ = outer
        self.n_inner_ = n_inner
        self.history_ = history
        self.converged_ = reason is None
        self.fit_seconds_ = time.perf_counter() - started
        self.fit_params_ = self.get_params(deep=False)
        if reason is not None:
            self._warn_not_converged(reason)
        return self


# -- Gould 2015 --------------------------------------------------------------------------------
def _interpolation_features(values: NDArray[np.float64], n_samples: int) -> NDArray[np.float64]:
    """Σ_c of the linear-interpolation weights of W_c on the grid k/K, shape (K + 1,)."""
    scaled = values * n_samples
    k = np.minimum(np.floor(scaled).astype(np.int64), n_samples - 1)
    features = np.zeros(n_samples + 1)
    np.add.at(features, k, k - scaled + 1.0)
    np.add.at(features, k + 1, scaled - k)
    return features


def sampled_envelope(samples: ArrayLike) -> LowerLinearEnvelope:
    """Lines through consecutive samples θ_k = ψ(k/K): a_k = K(θ_k − θ_{k−1})."""
    s = np.asarray(samples, dtype=np.float64)
    n = s.size - 1
    slopes = n * np.diff(s)
    intercepts = s[:-1] - slopes * np.arange(n) / n
    return LowerLinearEnvelope(slopes, intercepts)


class EnvelopeSSVM(_EnvelopeLearner):
    """Gould (2015) structural SVM for lower linear envelope MRFs: the baseline of §4.4.

    The envelope is represented by its values θ_0 … θ_K at W = k/K (K = ``n_samples``), with
    linear interpolation features, concavity constraints −θ_{k−1} + 2θ_k − θ_{k+1} ≥ 0 and
    θ^pairwise ≥ 0, learned by one one-slack cutting-plane SVM from θ = 0.

    Parameters
    ----------
    n_samples : int
        K, the number of intervals (K + 1 sampled values; up to K lines).
    C, max_iter, tol, learn_pairwise, verbose
        As for :class:`LatentSSVM`.

    Attributes
    ----------
    theta_ : ndarray, shape (K + 3,)
        [θ_0 … θ_K, θ^unary, θ^pairwise] (θ^pairwise = 1 when not learned).
    envelope_ : LowerLinearEnvelope
        The interpolated envelope as K lines.
    unary_weight_, pairwise_weight_ : float
    n_outer_ : int
        Always 1 (no latent variables, no CCCP).
    n_inner_ : int
        Cutting-plane iterations.
    history_ : list of dict
        One entry per iteration, as for :class:`LatentSSVM`.
    converged_ : bool
        True when the cutting-plane loop stopped because no cut was violated by more than
        ``tol`` beyond ξ (or θ stopped changing); False when it stopped at ``max_iter``, and
        fit then warns with :class:`ConvergenceWarning`.
    fit_seconds_ : float

    Warns
    -----
    ConvergenceWarning
        When ``fit`` stops at ``max_iter``.
    """

    def __init__(
        self,
        n_samples: int = 10,
        C: float = 1000.0,
        max_iter: int = 100,
        tol: float = 1e-7,
        learn_pairwise: bool = False,
        verbose: bool = False,
        qp_solver: QPSolver | None = None,
    ) -> None:
        self.n_samples = n_samples
        self.C = C
        self.max_iter = max_iter
        self.tol = tol
        self.learn_pairwise = learn_pairwise
        self.verbose = verbose
        self.qp_solver = qp_solver

    def _n_features(self) -> int:
        return self.n_samples + 2 + (1 if self.learn_pairwise else 0)

    def _constraints(self) -> LinearConstraints:
        k, d = self.n_samples, self._n_features()
        rows, names = [], []
        for j in range(1, k):
            row = np.zeros(d)
            row[j - 1 : j + 2] = [-1.0, 2.0, -1.0]
            rows.append(row)
            names.append(f"concavity at W = {j}/{k}")
        if self.learn_pairwise:
            row = np.zeros(d)
            row[k + 2] = 1.0
            rows.append(row)
            names.append("θ^pairwise ≥ 0")
        matrix = np.array(rows) if rows else np.zeros((0, d))
        return LinearConstraints(matrix, np.zeros(len(rows)), tuple(names))

    def _project(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """Clip solver round-off so that θ^pairwise ≥ 0 exactly."""
        if not self.learn_pairwise:
            return theta
        theta = theta.copy()
        theta[self.n_samples + 2] = max(theta[self.n_samples + 2], 0.0)
        return theta

    def _split(self, theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], float, float]:
        k = self.n_samples
        pairwise = float(theta[k + 2]) if self.learn_pairwise else 1.0
        return theta[: k + 1], float(theta[k + 1]), pairwise

    def _joint_feature(
        self, mrf: BinaryMRF, y: NDArray[np.int8], theta: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Interpolation features of eq. (Gould 2015) with ψ^unary and ψ^pairwise; no latent."""
        unary, pairwise = _base_features(mrf, y)
        parts = [_interpolation_features(mrf.clique_index.values(y), self.n_samples), [unary]]
        if self.learn_pairwise:
            parts.append([pairwise])
        return np.concatenate(parts)

    def _predict_one(
        self, mrf: BinaryMRF, theta: NDArray[np.float64], loss_augment: NDArray | None = None
    ) -> NDArray[np.int8]:
        samples, unary_weight, pairwise_weight = self._split(theta)
        model = mrf._reweighted(unary_weight, pairwise_weight)
        envelope = sampled_envelope(samples) if mrf.n_cliques else None
        return model.map(envelope, loss_augment=loss_augment).labels

    def fit(self, mrfs: Sequence[BinaryMRF], labels: Sequence[ArrayLike]) -> EnvelopeSSVM:
        """Learn the sampled envelope and the unary (and pairwise) weights; returns self.

        Parameters
        ----------
        mrfs : list of BinaryMRF
            At least one with cliques (and with edges when ``learn_pairwise``).
        labels : list of array_like of {0, 1}, each shape (n_nodes,) (or the MRF's grid_shape)

        Warns
        -----
        ConvergenceWarning
            When it stops at ``max_iter`` (``converged_`` is then False).
        """
        _check_number("n_samples", self.n_samples, integer=True)
        _check_number("C", self.C)
        _check_number("max_iter", self.max_iter, integer=True)
        _check_number("tol", self.tol, strict=False)
        mrf_list, label_list = self._check_fit_input(mrfs, labels)
        started = time.perf_counter()
        history: list[dict[str, float]] = []
        start = np.zeros(self._n_features())
        problem = _Problem(
            n_features=self._n_features(),
            constraints=self._constraints(),
            truth_features=self._truth_features(start, mrf_list, label_list),
            most_violated=lambda th: self._most_violated(th, mrf_list, label_list),
            project=self._project,
            describe=lambda th: sampled_envelope(self._split(th)[0]).n_active,
        )
        theta, _, iterations, converged = _cutting_plane(
            problem,
            self.C,
            self.max_iter,
            self.tol,
            self.qp_solver,
            self._recorder(history, started, 1),
        )
        self.theta_ = np.concatenate([theta, [] if self.learn_pairwise else [1.0]])
        samples, self.unary_weight_, self.pairwise_weight_ = self._split(theta)
        self.envelope_ = sampled_envelope(samples)
        self.n_outer_ = 1
        self.n_inner_ = iterations
        self.history_ = history
        self.converged_ = converged
        self.fit_seconds_ = time.perf_counter() - started
        self.fit_params_ = self.get_params(deep=False)
        if not converged:
            self._warn_not_converged(f"it stopped at max_iter = {self.max_iter} iterations")
        return self
