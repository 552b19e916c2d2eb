"""BinaryMRF.grid: image MRFs with 4/8-neighbour edges and block or segment cliques."""

import itertools

import numpy as np
import pytest

from seqpgm.errors import InputError
from seqpgm.mrf import BinaryMRF, LowerLinearEnvelope, MapResult, exhaustive_map
from seqpgm.mrf.datasets import checkerboard, square_cliques

ENV = LowerLinearEnvelope.tangents(2.0, 3)


def _neighbour_pairs(height, width, neighbours):
    """Every unordered pair of pixels at a king's (8) or rook's (4) step, by brute force."""
    pixels = list(itertools.product(range(height), range(width)))
    pairs = set()
    for (r1, c1), (r2, c2) in itertools.combinations(pixels, 2):
        dr, dc = abs(r1 - r2), abs(c1 - c2)
        if (dr + dc == 1) or (neighbours == 8 and dr == dc == 1):
            pairs.add(frozenset((r1 * width + c1, r2 * width + c2)))
    return pairs


@pytest.mark.parametrize("neighbours", [4, 8])
@pytest.mark.parametrize(("height", "width"), [(1, 1), (1, 5), (4, 1), (3, 4), (5, 7)])
def test_edges_are_exactly_the_neighbour_pairs(height, width, neighbours):
    mrf = BinaryMRF.grid(np.zeros((height, width)), neighbours=neighbours, pairwise=0.5)
    expected = height * (width - 1) + (height - 1) * width
    if neighbours == 8:
        expected += 2 * (height - 1) * (width - 1)
    assert mrf.n_edges == expected
    pairs = {frozenset(e) for e in mrf.edges.tolist()}
    assert len(pairs) == mrf.n_edges  # no edge twice
    assert pairs == _neighbour_pairs(height, width, neighbours)
    np.testing.assert_array_equal(mrf.edge_weights, np.full(expected, 0.5))
    assert mrf.grid_shape == (height, width) and mrf.n_nodes == height * width


def test_8_neighbour_count_on_a_larger_image():
    mrf = BinaryMRF.grid(np.zeros((10, 13)), neighbours=8)
    assert mrf.n_edges == 10 * 12 + 9 * 13 + 2 * 9 * 12 == 453
    assert BinaryMRF.grid(np.zeros((10, 13))).n_edges == 237
    assert BinaryMRF.grid(np.zeros((10, 13)), neighbours=0).n_edges == 0


def test_unary_image_shapes():
    x = np.arange(6.0).reshape(2, 3) - 2.5
    mrf = BinaryMRF.grid(x, neighbours=0)
    np.testing.assert_array_equal(mrf.unary, np.column_stack([np.zeros(6), x.ravel()]))
    costs = np.stack([x, -x], axis=2)
    two = BinaryMRF.grid(costs, neighbours=0)
    np.testing.assert_array_equal(two.unary, np.column_stack([x.ravel(), -x.ravel()]))
    # node r·W + c is pixel (r, c)
    assert two.unary[1 * 3 + 2, 0] == x[1, 2]


def test_block_cliques_match_the_checkerboard():
    board, _ = checkerboard(size=32, square=8, seed=0)
    x = board.unary[:, 1].reshape(32, 32)
    mrf = BinaryMRF.grid(x, neighbours=0, block=8)
    assert mrf.n_cliques == 16
    for got, want in zip(mrf.cliques, square_cliques(32, 8), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(mrf.unary, board.unary)
    assert mrf.is_separable
    env = LowerLinearEnvelope.tangents(300.0, 10)
    np.testing.assert_array_equal(mrf.map(env).labels, board.map(env).labels)


def test_blocks_at_the_border_are_cut():
    mrf = BinaryMRF.grid(np.zeros((3, 5)), block=(2, 3))
    # block rows {0, 1}, {2}; block columns {0, 1, 2}, {3, 4}
    assert [c.tolist() for c in mrf.cliques] == [
        [0, 1, 2, 5, 6, 7],
        [3, 4, 8, 9],
        [10, 11, 12],
        [13, 14],
    ]
    np.testing.assert_allclose(mrf.clique_weights[1], 0.25)
    assert BinaryMRF.grid(np.zeros((3, 5)), block=10).cliques[0].tolist() == list(range(15))


def test_segment_cliques():
    segments = np.array([[2, 2, -1], [0, 2, 5], [0, 0, 5]])
    mrf = BinaryMRF.grid(np.zeros((3, 3)), segments=segments)
    assert [c.tolist() for c in mrf.cliques] == [[3, 6, 7], [0, 1, 4], [5, 8]]
    for weights, clique in zip(mrf.clique_weights, mrf.cliques, strict=True):
        np.testing.assert_allclose(weights, 1.0 / clique.size)
    assert BinaryMRF.grid(np.zeros((2, 2)), segments=np.full((2, 2), -1)).n_cliques == 0


@pytest.mark.parametrize("neighbours", [4, 8])
@pytest.mark.parametrize("cliques", ["block", "segments"])
def test_map_on_a_tiny_grid_equals_brute_force(neighbours, cliques):
    rng = np.random.default_rng(neighbours)
    costs = rng.normal(size=(3, 4, 2))
    segments = rng.integers(-1, 3, size=(3, 4))
    options = {"block": 2} if cliques == "block" else {"segments": segments}
    mrf = BinaryMRF.grid(costs, neighbours=neighbours, pairwise=0.4, **options)
    assert mrf.n_nodes == 12 and not mrf.is_separable
    for envelope in [ENV, LowerLinearEnvelope([3.0, -1.0], [0.0, 1.5])]:
        labels, best = exhaustive_map(mrf, envelope)
        for backend in ["pymaxflow", "scipy"]:
            result = mrf.map(envelope, backend=backend)
            assert result.energy == pytest.approx(best, abs=1e-9 + result.energy_error_bound)
        assert mrf.energy(labels.reshape(3, 4), envelope) == pytest.approx(best)
    # the edges count: strong ones make the optimal labelling uniform
    strong = BinaryMRF.grid(costs, neighbours=neighbours, pairwise=100.0, **options)
    labels, _ = exhaustive_map(strong, ENV)
    assert np.unique(labels).size == 1
    assert strong.map(ENV).labels.tolist() == labels.tolist()


def test_labels_as_images():
    x = np.array([[1.0, -1.0, -1.0], [1.0, 1.0, -1.0]])
    mrf = BinaryMRF.grid(x, pairwise=0.0)
    result = mrf.map()
    assert result.grid_shape == (2, 3)
    np.testing.assert_array_equal(result.image, [[0, 1, 1], [0, 0, 1]])
    np.testing.assert_array_equal(mrf.to_image(result.labels), result.image)
    assert mrf.energy(result.image) == mrf.energy(result.labels) == -3.0
    loss = mrf.map(loss_augment=result.image)
    assert loss.loss == 0.0
    with pytest.raises(InputError, match=r"shape \(6,\), one label per node or \(2, 3\)"):
        mrf.energy(np.zeros((3, 2), dtype=int))
    with pytest.raises(InputError, match=r"values must have shape \(6,\)"):
        mrf.to_image(np.zeros(5))
    plain = BinaryMRF(np.zeros((2, 2)))
    with pytest.raises(InputError, match="no grid_shape"):
        plain.to_image(np.zeros(2))
    with pytest.raises(InputError, match="no grid_shape"):
        _ = plain.map().image


def test_map_result_repr_is_one_line():
    mrf, _ = checkerboard(size=64)
    result = mrf.map(LowerLinearEnvelope.tangents(300.0, 10), loss_augment=np.zeros(64 * 64))
    text = repr(result)
    assert "\n" not in text and len(text) < 200
    assert text.startswith("MapResult(n_nodes=4096, n_ones=")
    assert "backend='separable'" in text and "grid_shape=(64, 64)" in text and "loss=" in text
    assert f"energy={result.energy:.6g}" in text
    bare = MapResult(np.zeros(3, dtype=np.int8), 1.5, np.zeros((0, 0), np.int8), "scipy", 0, 0)
    assert repr(bare) == ("MapResult(n_nodes=3, n_ones=0, energy=1.5, backend='scipy', seconds=0)")


@pytest.mark.parametrize(
    ("args", "options", "message"),
    [
        (np.zeros(4), {}, r"unary_image must have shape \(H, W\).*got shape \(4,\)"),
        (np.zeros((2, 2, 3)), {}, r"got shape \(2, 2, 3\)"),
        (np.zeros((0, 3)), {}, "H, W ≥ 1"),
        (np.array([[0.0, np.nan]]), {}, r"unary_image must be finite; unary_image\[0, 1\]"),
        (np.array([["a"]]), {}, "real numbers"),
        (np.zeros((2, 2)), {"neighbours": 6}, "neighbours must be 4, 8 or 0"),
        (np.zeros((2, 2)), {"neighbours": True}, "neighbours must be 4, 8 or 0"),
        (np.zeros((2, 2)), {"pairwise": -1.0}, "pairwise must be a finite number ≥ 0"),
        (np.zeros((2, 2)), {"pairwise": np.inf}, "pairwise must be a finite number ≥ 0"),
        (np.zeros((2, 2)), {"pairwise": "1"}, "pairwise must be a finite number ≥ 0"),
        (np.zeros((2, 2)), {"block": 0}, "block must be a positive integer"),
        (np.zeros((2, 2)), {"block": 1.5}, "block must be a positive integer"),
        (np.zeros((2, 2)), {"block": (1, 2, 3)}, "block must be a positive integer"),
        (np.zeros((2, 2)), {"segments": np.zeros((2, 3), int)}, r"shape of the image \(2, 2\)"),
        (np.zeros((2, 2)), {"segments": np.zeros((2, 2))}, "integer segment labels"),
        (np.zeros((2, 2)), {"segments": [[0, -2], [0, 0]]}, r"segments\[0, 1\] = -2"),
        (np.zeros((2, 2)), {"block": 1, "segments": np.zeros((2, 2), int)}, "not both"),
    ],
)
def test_bad_grid_input_raises(args, options, message):
    with pytest.raises(InputError, match=message):
        BinaryMRF.grid(args, **options)


def test_learners_take_label_images():
    from seqpgm.mrf import EnvelopeSSVM

    board, truth = checkerboard(size=32, square=8, seed=0)
    flat = EnvelopeSSVM(n_samples=4).fit([board], [truth])
    image = EnvelopeSSVM(n_samples=4).fit([board], [truth.reshape(32, 32)])
    np.testing.assert_array_equal(image.theta_, flat.theta_)
    assert image.score([board], [truth.reshape(32, 32)]) == flat.score([board], [truth])
    (labels,) = image.predict([board])
    assert labels.shape == (32, 32)
    np.testing.assert_array_equal(labels, board.to_image(flat.predict([board])[0].ravel()))
