"""Synthetic checkerboards of thesis §4.4.

A board of ``size × size`` pixels is cut into squares of ``square × square`` pixels, each square a
clique with uniform weights. The noisy unary costs follow eq. 4.35:
``U[i] = [0, x_i]`` with ``x_i = η0·[y*_i = 0] − η1·[y*_i = 1] + δ_i``, ``δ_i ~ U(−1, 1)``, so a
positive x_i favours label 0.

Kinds: 'monotonous' (fig. 4.6), 'unbalanced' (fig. 4.8), 'uniform' (fig. 4.10 as the text
describes it: the white share of each square uniform in [0, 1]) and 'banded' (fig. 4.10 as the
author's code generated it: six bands of squares with 90 / 80 / 60 / 40 / 30 / ≈ 20 % ones).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from seqpgm.errors import InputError
from seqpgm.mrf.model import BinaryMRF

__all__ = ["CHECKERBOARD_KINDS", "banded_shares", "checkerboard", "square_cliques"]

CHECKERBOARD_KINDS = ("monotonous", "unbalanced", "uniform", "banded")
CheckerboardKind = Literal["monotonous", "unbalanced", "uniform", "banded"]

# The author's "uniform" board (Instance('gaussian_portions', portion_miu=(.1, .2, .4, .6, .7,
# .8), is_gaussian=False)): six row-major bands of 10/10/10/10/10/14 of the 64 squares. The
# generator writes the portion as the share of 0s, so the bands hold 90/80/60/40/30 % ones and,
# in the last band, 1 − N(0.8, 0.05) per square (see docs/deviations.md for what we assumed).
BANDED_SQUARES = (10, 10, 10, 10, 10, 14)
BANDED_ONES = (0.9, 0.8, 0.6, 0.4, 0.3)
BANDED_LAST_ZEROS = (0.8, 0.05)  # mean and standard deviation of the last band's share of 0s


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


def banded_shares(n_squares: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """Share of ones of each square (row-major) of the 'banded' board, shape (n_squares,).

    The six bands keep their proportions 10/10/10/10/10/14 of 64 for other numbers of squares
    (band ends rounded to whole squares); the last band's shares are drawn per square as
    ``1 − N(0.8, 0.05)`` clipped to [0, 1].
    """
    ends = np.rint(np.cumsum(BANDED_SQUARES) / sum(BANDED_SQUARES) * n_squares).astype(np.int64)
    band = np.searchsorted(ends, np.arange(n_squares), side="right")
    shares = np.r_[BANDED_ONES, np.nan][band]
    last = band == len(BANDED_ONES)
    mean, std = BANDED_LAST_ZEROS
    shares[last] = 1.0 - np.clip(rng.normal(mean, std, size=int(last.sum())), 0.0, 1.0)
    return shares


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
    if kind == "banded":
        # fig. 4.10 as the author generated it (docs/deviations.md)
        return _squares_with_white_share(banded_shares(n_squares, rng), square, rng)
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
    kind : {'monotonous', 'unbalanced', 'uniform', 'banded'}
        'monotonous': every square all black (0) or all white (1), alternating (fig. 4.6).
        'unbalanced': a share ``black_majority`` of the squares (at random places) has more
        than 85 % black pixels, the others more than 85 % white (fig. 4.8); the minority share
        of each square is uniform in [0, 0.15) and its pixels sit at random.
        'uniform': the white share of each square is uniform in [0, 1] (fig. 4.10 as the text
        describes it).
        'banded': fig. 4.10 as the author's code generated it: the squares, in row-major
        order, form six bands of 10/10/10/10/10/14 (of 64) whose squares hold 90, 80, 60, 40,
        30 and 1 − N(0.8, 0.05) % ones (:func:`banded_shares`), at random positions.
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
