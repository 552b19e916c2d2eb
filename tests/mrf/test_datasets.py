import numpy as np
import pytest

from seqpgm.errors import InputError
from seqpgm.mrf import LowerLinearEnvelope
from seqpgm.mrf.datasets import banded_shares, checkerboard, square_cliques


def test_square_cliques_tile_the_grid():
    cliques = square_cliques(4, 2)
    assert cliques.tolist() == [[0, 1, 4, 5], [2, 3, 6, 7], [8, 9, 12, 13], [10, 11, 14, 15]]


def test_monotonous_board_matches_eq_4_35():
    mrf, truth = checkerboard(size=32, square=8, eta=(0.5, 0.1), seed=3)
    assert mrf.n_nodes == 32 * 32 and mrf.n_cliques == 16 and mrf.n_edges == 0
    assert mrf.grid_shape == (32, 32)
    board = truth.reshape(32, 32)
    assert board[0, 0] == 0 and board[0, 8] == 1 and board[8, 0] == 1 and board[8, 8] == 0
    for clique in mrf.cliques:  # every square is one colour
        assert np.unique(truth[clique]).size == 1
    np.testing.assert_array_equal(mrf.unary[:, 0], 0.0)
    x = mrf.unary[:, 1]
    black, white = truth == 0, truth == 1
    assert np.all((x[black] >= 0.5 - 1) & (x[black] <= 0.5 + 1))
    assert np.all((x[white] >= -0.1 - 1) & (x[white] <= -0.1 + 1))
    assert abs(x[black].mean() - 0.5) < 0.05 and abs(x[white].mean() + 0.1) < 0.05
    for weights in mrf.clique_weights:
        np.testing.assert_allclose(weights, 1 / 64)


def test_seed_gives_the_same_board():
    a, _ = checkerboard(size=32, square=8, seed=1)
    b, _ = checkerboard(size=32, square=8, seed=1)
    c, _ = checkerboard(size=32, square=8, seed=2)
    np.testing.assert_array_equal(a.unary, b.unary)
    assert not np.array_equal(a.unary, c.unary)


def test_consistency_envelope_recovers_the_default_board():
    mrf, truth = checkerboard()
    result = mrf.map(LowerLinearEnvelope([300.0, -300.0], [0.0, 300.0]))
    assert np.mean(result.labels == truth) == 1.0
    assert np.mean((mrf.unary[:, 1] < 0) == truth) < 0.6  # the unaries alone are poor


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"size": 100}, "multiple of square"),
        ({"size": 0}, "positive integer"),
        ({"square": 2.5}, "positive integer"),
        ({"eta": (0.1,)}, "two finite numbers"),
        ({"eta": (0.1, np.nan)}, "two finite numbers"),
        ({"kind": "striped"}, "kind must be one of"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(InputError, match=message):
        checkerboard(**kwargs)


def _square_white_shares(mrf, truth):
    return np.array([truth[c].mean() for c in mrf.cliques])


def test_unbalanced_board_matches_fig_4_8():
    mrf, truth = checkerboard("unbalanced", seed=0)
    share = _square_white_shares(mrf, truth)
    mostly_black = share < 0.15
    mostly_white = share > 0.85
    assert np.all(mostly_black | mostly_white)
    assert mostly_black.sum() == 48 and mostly_white.sum() == 16  # 75 % / 25 % of 64
    reverse, truth_b = checkerboard("unbalanced", seed=0, black_majority=0.25)
    assert (_square_white_shares(reverse, truth_b) < 0.15).sum() == 16
    # minority pixels are scattered, not a block: some square has a mixed first row
    assert 0 < share[mostly_black].max() < 0.15


def test_uniform_board_matches_fig_4_10():
    mrf, truth = checkerboard("uniform", size=256, seed=0)
    share = _square_white_shares(mrf, truth)
    assert share.min() < 0.05 and share.max() > 0.95
    # uniform in [0, 1]: each quarter of the range holds roughly a quarter of the 256 squares
    counts = np.histogram(share, bins=4, range=(0, 1))[0]
    assert np.all(counts > 40)
    np.testing.assert_allclose(mrf.clique_values(truth), share)


def test_black_majority_is_checked():
    with pytest.raises(InputError, match="black_majority"):
        checkerboard("unbalanced", black_majority=1.5)


def test_banded_board_is_the_authors_uniform_board():
    """Six row-major bands of 10/10/10/10/10/14 squares with 90/80/60/40/30/≈20 % ones."""
    mrf, truth = checkerboard("banded", seed=0)
    share = _square_white_shares(mrf, truth)
    pixels = 16 * 16
    np.testing.assert_array_equal(share[:10], np.rint(0.9 * pixels) / pixels)
    np.testing.assert_array_equal(share[10:20], np.rint(0.8 * pixels) / pixels)
    np.testing.assert_array_equal(share[20:30], np.rint(0.6 * pixels) / pixels)
    np.testing.assert_array_equal(share[30:40], np.rint(0.4 * pixels) / pixels)
    np.testing.assert_array_equal(share[40:50], np.rint(0.3 * pixels) / pixels)
    last = share[50:]
    assert last.size == 14 and np.unique(last).size > 5  # drawn per square
    assert last.min() > 0.1 and last.max() < 0.35 and abs(last.mean() - 0.2) < 0.04
    # pixels at random positions: no square is a solid block of rows
    square = truth[mrf.cliques[0]].reshape(16, 16)
    assert 0 < square[:2].sum() < 32 and 0 < square[-2:].sum() < 32
    # the unaries follow eq. 4.35 as for every kind
    x = mrf.unary[:, 1]
    assert abs(x[truth == 0].mean() - 0.1) < 0.03 and abs(x[truth == 1].mean() + 0.1) < 0.03
    # the reference labellings of docs/reproduction.md: ≈ 26 % minority, ≈ 51 % one colour
    minority = np.minimum(share, 1 - share).mean()
    assert 0.25 < minority < 0.275
    assert 0.5 < max(truth.mean(), 1 - truth.mean()) < 0.53


def test_banded_shares_scale_to_other_boards():
    rng = np.random.default_rng(0)
    shares = banded_shares(16, rng)
    # band ends round(16·[10, 20, 30, 40, 50, 64]/64) = [2, 5, 8, 10, 12, 16]
    np.testing.assert_array_equal(
        shares[:12], [0.9] * 2 + [0.8] * 3 + [0.6] * 3 + [0.4] * 2 + [0.3] * 2
    )
    assert np.all((shares[12:] > 0.0) & (shares[12:] < 0.5))
    small, truth = checkerboard("banded", size=32, square=8, seed=1)
    assert small.n_cliques == 16
    again, truth_again = checkerboard("banded", size=32, square=8, seed=1)
    np.testing.assert_array_equal(truth, truth_again)
    np.testing.assert_array_equal(small.unary, again.unary)
