"""Synthetic checkerboards of thesis §4.4.

A board of ``size × size`` pixels is cut into squares of ``square × square`` pixels, each square a
clique with uniform weights. The noisy unary costs follow eq. 4.35:
``U[i] = [0, x_i]`` with ``x_i = η0·[y*_i = 0] − η1·[y*_i = 1] + δ_i``, ``δ_i ~ U(−1, 1)``, so a
positive x_i favours label 0.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from seqpgm.errors import InputError
from seqpgm.mrf.model import BinaryMRF

__all__ = ["CHECKERBOARD_KINDS", "checkerboard", "square_cliques"]

CHECKERBOARD_KINDS = ("monotonous", "unbalanced", "uniform")
CheckerboardKind = Literal["monotonous", "unbalanced", "uniform"]


def square_cliques(size: int, square: int) -> NDArray[np.int64]:
    """Row-major node indices of each ``square × square`` block of a ``size × size`` grid.

    Returns
    -------
    ndarray of int64, shape ((size // square)², square²)
        Row r of the result is the clique of block r (blocks in row-major order).
    """
    blocks = size // square
    grid = np.arange(size * size, dtype=np.int64).reshape(blocks, square, blocks, square)
    return grid.transpose(0, 2, 1, 3).reshape(blocks * blocks, square * square)


def _check_geometry(size: int, square: int) -> None:
    for name, value in (("size", size), ("square", square)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise InputError(f"{name} must be a positive integer, got {value!r}")
    if size % square:
        raise InputError(
            f"size must be a multiple of square so the squares tile the board; "
            f"got size={size}, square={square}"
        )


def _squares_with_white_share(
    share: NDArray[np.float64], square: int, rng: np.random.Generator
) -> NDArray[np.int8]:
    """Blocks whose white pixels (round(share·square²) of them) sit at random places."""
    blocks = round(np.sqrt(share.size))
    pixels = square * square
    n_white = np.rint(share * pixels).astype(np.int64)
    # a random rank per pixel: the n_white lowest ranks of each square are white
    ranks = np.argsort(rng.random((share.size, pixels)), axis=1).argsort(axis=1)
    squares = (ranks < n_white[:, None]).astype(np.int8).reshape(blocks, blocks, square, square)
    return squares.transpose(0, 2, 1, 3).reshape(blocks * square, blocks * square)


def _truth(
    kind: str, blocks: int, square: int, black_majority: float, rng: np.random.Generator
) -> NDArray[np.int8]:
    if kind == "monotonous":
        colour = (np.add.outer(np.arange(blocks), np.arange(blocks)) % 2).astype(np.int8)
        return np.kron(colour, np.ones((square, square), dtype=np.int8))
    n_squares = blocks * blocks
    if kind == "unbalanced":
        # fig. 4.8: a share of the squares has > 85 % black pixels, the rest > 85 % white
        minority = rng.uniform(0.0, 0.15, size=n_squares)
        mostly_black = np.zeros(n_squares, dtype=bool)
        mostly_black[rng.permutation(n_squares)[: round(black_majority * n_squares)]] = True
        share = np.where(mostly_black, minority, 1.0 - minority)
        return _squares_with_white_share(share, square, rng)
    if kind == "uniform":
        # fig. 4.10: the white share of every square uniform in [0, 1]
        return _squares_with_white_share(rng.uniform(0.0, 1.0, size=n_squares), square, rng)
    raise InputError(f"kind must be one of {', '.join(CHECKERBOARD_KINDS)}; got {kind!r}")


def checkerboard(
    kind: CheckerboardKind = "monotonous",
    size: int = 128,
    square: int = 16,
    eta: tuple[float, float] = (0.1, 0.1),
    seed: int | None = 0,
    *,
    black_majority: float = 0.75,
) -> tuple[BinaryMRF, NDArray[np.int8]]:
    """A noisy checkerboard MRF and its ground truth (thesis §4.4.1).

    Parameters
    ----------
    kind : {'monotonous', 'unbalanced', 'uniform'}
        'monotonous': every square all black (0) or all white (1), alternating (fig. 4.6).
        'unbalanced': a share ``black_majority`` of the squares (at random places) has more
        than 85 % black pixels, the others more than 85 % white (fig. 4.8); the minority share
        of each square is uniform in [0, 0.15) and its pixels sit at random.
        'uniform': the white share of each square is uniform in [0, 1] (fig. 4.10).
    size : int
        Board side in pixels; a multiple of ``square``.
    square : int
        Square side in pixels; each square is one clique of ``square²`` nodes.
    eta : (float, float)
        Signal-to-noise ratios (η0, η1) of black and white pixels (eq. 4.35).
    seed : int or None
        Seed of the noise (and of the square contents for the random kinds).
    black_majority : float
        For 'unbalanced': the share of mostly-black squares (0.75 is fig. 4.8 (a), 0.25 (b)).

    Returns
    -------
    mrf : BinaryMRF
        ``size²`` nodes in row-major order (``grid_shape = (size, size)``), unary costs
        ``[0, x_i]``, no pairwise edges, one uniformly weighted clique per square.
    truth : ndarray of int8, shape (size²,)
        The ground-truth labels.
    """
    _check_geometry(size, square)
    eta_arr = np.asarray(eta, dtype=np.float64)
    if eta_arr.shape != (2,) or not np.all(np.isfinite(eta_arr)):
        raise InputError(f"eta must be two finite numbers (η0, η1), got {eta!r}")
    if not 0.0 <= black_majority <= 1.0:
        raise InputError(f"black_majority must be in [0, 1], got {black_majority!r}")
    rng = np.random.default_rng(seed)
    truth = _truth(kind, size // square, square, black_majority, rng).reshape(-1)
    noise = rng.uniform(-1.0, 1.0, size=truth.size)
    x = np.where(truth == 0, eta_arr[0], -eta_arr[1]) + noise
    unary = np.column_stack([np.zeros(truth.size), x])
    mrf = BinaryMRF(unary, cliques=square_cliques(size, square), grid_shape=(size, size))
    return mrf, truth
