"""Weighted lower linear envelope potentials (thesis §4.2.1).

A lower linear envelope is the concave, piecewise linear function

    ψ(W) = min_k  a_k · W + b_k            (eq. 4.13 / 4.16)

of the weighted clique value ``W = Σ_i w_i y_i ∈ [0, 1]``. Learning works on the latent
parameterisation θ^H of eq. 4.24, which :attr:`LowerLinearEnvelope.theta` and
:meth:`LowerLinearEnvelope.from_theta` convert to and from.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from seqpgm.errors import InputError

__all__ = ["LowerLinearEnvelope"]


def _finite_vector(value: ArrayLike, name: str) -> NDArray[np.float64]:
    try:
        array = np.array(value, dtype=np.float64)  # a copy: the caller's array stays writeable
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be an array of real numbers: {exc}") from None
    if array.ndim == 0:
        array = array.reshape(1)
    if array.ndim != 1:
        raise InputError(f"{name} must be one-dimensional, got shape {array.shape}")
    if array.size == 0:
        raise InputError(f"{name} must hold at least one value")
    if not np.all(np.isfinite(array)):
        bad = int(np.flatnonzero(~np.isfinite(array))[0])
        raise InputError(f"{name} must be finite; {name}[{bad}] = {array[bad]}")
    return array


def _decreasing_slope_order(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.intp]:
    """Permutation that sorts lines by decreasing slope, ties by increasing intercept."""
    return np.lexsort((b, -a))


class LowerLinearEnvelope:
    """ψ(W) = min_k a_k·W + b_k, a concave piecewise linear potential (eq. 4.13).

    Parameters
    ----------
    a, b : array_like, shape (K,)
        Slopes and intercepts of the K ≥ 1 lines; any real values. The lines are kept as given
        (copied, read-only) in :attr:`a` and :attr:`b`.

    Notes
    -----
    Only W ∈ [0, 1] matters for a clique potential, because clique weights are non-negative and
    sum to one. :meth:`reduced` drops the lines that are never the unique minimum on (0, 1)
    (eq. 4.18), which leaves ψ unchanged on [0, 1].
    """

    __slots__ = ("_a", "_b")

    def __init__(self, a: ArrayLike, b: ArrayLike) -> None:
        a_arr = _finite_vector(a, "a")
        b_arr = _finite_vector(b, "b")
        if a_arr.shape != b_arr.shape:
            raise InputError(
                f"a and b must have the same length (one slope and one intercept per line), "
                f"got {a_arr.size} slopes and {b_arr.size} intercepts"
            )
        a_arr.flags.writeable = False
        b_arr.flags.writeable = False
        self._a = a_arr
        self._b = b_arr

    # -- basic properties ---------------------------------------------------------------------
    @property
    def a(self) -> NDArray[np.float64]:
        """Slopes, shape (K,), read-only."""
        return self._a

    @property
    def b(self) -> NDArray[np.float64]:
        """Intercepts, shape (K,), read-only."""
        return self._b

    @property
    def n_lines(self) -> int:
        """Number of lines K, redundant ones included."""
        return int(self._a.size)

    def __repr__(self) -> str:
        return f"LowerLinearEnvelope(a={self._a.tolist()!r}, b={self._b.tolist()!r})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LowerLinearEnvelope):
            return NotImplemented
        return bool(np.array_equal(self._a, other._a) and np.array_equal(self._b, other._b))

    def __hash__(self) -> int:
        return hash((self._a.tobytes(), self._b.tobytes()))

    # -- evaluation ---------------------------------------------------------------------------
    def __call__(self, W: ArrayLike) -> NDArray[np.float64] | float:
        """Evaluate ψ(W) element-wise.

        Parameters
        ----------
        W : array_like, any shape
            Weighted clique values, usually in [0, 1].

        Returns
        -------
        float or ndarray
            ψ(W), of the shape of ``W`` (a float for a scalar).
        """
        w = np.asarray(W, dtype=np.float64)
        values = np.min(np.multiply.outer(w, self._a) + self._b, axis=-1)
        return float(values) if values.ndim == 0 else values

    # -- structure ----------------------------------------------------------------------------
    def reduced(self) -> LowerLinearEnvelope:
        """The same potential on [0, 1] without redundant lines.

        Returns
        -------
        LowerLinearEnvelope
            Lines sorted by decreasing slope whose breakpoints
            ``(b_k − b_{k−1}) / (a_{k−1} − a_k)`` are strictly increasing inside (0, 1)
            (eq. 4.18). Every kept line is the unique minimum on an interval of positive length
            within [0, 1]; equal-slope duplicates keep the lowest intercept.
        """
        order = _decreasing_slope_order(self._a, self._b)
        a, b = self._a[order], self._b[order]
        # Of lines with equal slope only the lowest intercept can be active (first after lexsort).
        keep = np.ones(a.size, dtype=bool)
        keep[1:] = a[1:] != a[:-1]
        a, b = a[keep], b[keep]
        hull = _lower_hull(a, b)
        a, b = a[hull], b[hull]
        # Clip to [0, 1]: a leading line whose region ends at W ≤ 0, or a trailing line whose
        # region starts at W ≥ 1, is never the unique minimum inside (0, 1).
        first, last = 0, a.size - 1
        while first < last and _crossing(a, b, first) <= 0.0:
            first += 1
        while last > first and _crossing(a, b, last - 1) >= 1.0:
            last -= 1
        return LowerLinearEnvelope(a[first : last + 1], b[first : last + 1])

    @property
    def n_active(self) -> int:
        """Number of lines that are active somewhere in (0, 1) (the size of :meth:`reduced`)."""
        return self.reduced().n_lines

    @property
    def breakpoints(self) -> NDArray[np.float64]:
        """W in (0, 1) where the active line changes, shape (K_active − 1,), increasing."""
        red = self.reduced()
        return (red.b[1:] - red.b[:-1]) / (red.a[:-1] - red.a[1:])

    # -- the latent parameterisation of eq. 4.24 ------------------------------------------------
    @property
    def theta(self) -> NDArray[np.float64]:
        """θ^H of eq. 4.24, shape (2K − 1,).

        The lines are taken in decreasing order of slope and shifted vertically so that b_1 = 0
        (eq. 4.19): ``θ = [a_1, a_2 − a_1, …, a_K − a_{K−1}, b_2 − b_1, …, b_K − b_{K−1}]``.
        The shift changes ψ by the constant −b_1 and no minimiser.
        """
        order = _decreasing_slope_order(self._a, self._b)
        a, b = self._a[order], self._b[order]
        return np.concatenate([a[:1], np.diff(a), np.diff(b)])

    @classmethod
    def from_theta(cls, theta: ArrayLike) -> LowerLinearEnvelope:
        """Lines from θ^H of eq. 4.24 (with b_1 = 0).

        Parameters
        ----------
        theta : array_like, shape (2K − 1,)

        Returns
        -------
        LowerLinearEnvelope
            K lines, ``a_k = θ_1 + Σ_{j=2..k} θ_j`` and ``b_k = Σ_{j=K+1..K+k−1} θ_j``.
        """
        t = _finite_vector(theta, "theta")
        if t.size % 2 != 1:
            raise InputError(f"theta must have odd length 2K − 1 (K lines), got length {t.size}")
        k = (t.size + 1) // 2
        a = np.cumsum(t[:k])
        b = np.concatenate([[0.0], np.cumsum(t[k:])])
        return cls(a, b)

    def latent(self, W: ArrayLike) -> NDArray[np.int8]:
        """Latent completion z of eq. 4.28 for clique values W.

        Parameters
        ----------
        W : array_like, shape (C,)
            Weighted clique values.

        Returns
        -------
        ndarray of int8, shape (C, K − 1)
            ``z_k = 1`` iff ``(a_{k+1} − a_k)·W + (b_{k+1} − b_k) < 0``, the lines taken in
            decreasing order of slope (the order of :attr:`theta`).
        """
        order = _decreasing_slope_order(self._a, self._b)
        a, b = self._a[order], self._b[order]
        w = np.asarray(W, dtype=np.float64).reshape(-1)
        return (np.multiply.outer(w, np.diff(a)) + np.diff(b) < 0).astype(np.int8)

    @classmethod
    def tangents(cls, height: float, n_lines: int) -> LowerLinearEnvelope:
        """K lines tangent to ``4·height·W·(1 − W)`` at ``W = (k − ½)/K``; all K are active.

        A convenient consistency potential: ``height/K²`` at W = 0 and W = 1, largest
        (≈ height) at W = ½; consecutive tangents meet at ``W = k/K``.
        """
        if not np.isfinite(height):
            raise InputError(f"height must be finite, got {height}")
        if n_lines < 1:
            raise InputError(f"n_lines must be at least 1, got {n_lines}")
        x = (np.arange(n_lines) + 0.5) / n_lines
        slope = 4.0 * height * (1.0 - 2.0 * x)
        intercept = 4.0 * height * x * x
        return cls(slope, intercept)


def _crossing(a: NDArray[np.float64], b: NDArray[np.float64], k: int) -> float:
    """W at which line k+1 (smaller slope) meets line k."""
    return float((b[k + 1] - b[k]) / (a[k] - a[k + 1]))


def _lower_hull(a: NDArray[np.float64], b: NDArray[np.float64]) -> list[int]:
    """Indices of the lines on the lower envelope over all W, for distinct decreasing slopes.

    A stack walk over the lines (a loop over K, not over pixels): line j is dropped when its
    successor overtakes its predecessor no later than j does.
    """
    hull: list[int] = []
    for k in range(a.size):
        while len(hull) >= 2:
            i, j = hull[-2], hull[-1]
            x_ij = (b[j] - b[i]) / (a[i] - a[j])
            x_ik = (b[k] - b[i]) / (a[i] - a[k])
            if x_ik <= x_ij:
                hull.pop()
            else:
                break
        hull.append(k)
    return hull


def as_envelope_list(
    envelope: LowerLinearEnvelope | Iterable[LowerLinearEnvelope], n_cliques: int
) -> list[LowerLinearEnvelope]:
    """One envelope per clique, validated: a shared envelope is repeated."""
    if isinstance(envelope, LowerLinearEnvelope):
        return [envelope] * n_cliques
    if envelope is None or isinstance(envelope, str | bytes) or not isinstance(envelope, Iterable):
        raise InputError(
            "envelope must be a LowerLinearEnvelope or a sequence with one per clique, "
            f"got {type(envelope).__name__}"
        )
    envelopes = list(envelope)
    if len(envelopes) != n_cliques:
        raise InputError(
            f"envelope sequence must hold one LowerLinearEnvelope per clique: the MRF has "
            f"{n_cliques} cliques, the sequence {len(envelopes)} envelopes"
        )
    for index, item in enumerate(envelopes):
        if not isinstance(item, LowerLinearEnvelope):
            raise InputError(
                f"envelope[{index}] must be a LowerLinearEnvelope, got {type(item).__name__}"
            )
    return envelopes


def stack_lines(
    envelopes: list[LowerLinearEnvelope],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lines of many envelopes as (C, K_max) slope and intercept arrays.

    Envelopes with fewer lines are padded with the line 0·W + ∞, which never attains the minimum.
    """
    k_max = max(e.n_lines for e in envelopes)
    slopes = np.zeros((len(envelopes), k_max))
    intercepts = np.full((len(envelopes), k_max), np.inf)
    for row, env in enumerate(envelopes):
        slopes[row, : env.n_lines] = env.a
        intercepts[row, : env.n_lines] = env.b
    return slopes, intercepts
