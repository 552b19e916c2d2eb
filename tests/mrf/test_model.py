import numpy as np
import pytest

from seqpgm.errors import InputError, SeqpgmError
from seqpgm.mrf import BinaryMRF, LowerLinearEnvelope

ENV = LowerLinearEnvelope([2.0, -2.0], [0.0, 2.0])


def small_mrf(**overrides):
    args = {
        "unary": np.array([[0.0, 1.0], [0.5, 0.0], [0.2, 0.3]]),
        "edges": np.array([[0, 1], [1, 2]]),
        "edge_weights": np.array([0.7, 0.1]),
        "cliques": [np.array([0, 1, 2]), np.array([1, 2])],
        "clique_weights": [np.array([1.0, 1.0, 2.0]), np.array([3.0, 1.0])],
    }
    args.update(overrides)
    return BinaryMRF(**args)


def test_energy_by_hand():
    mrf = small_mrf()
    y = np.array([1, 0, 1])
    unary = 1.0 + 0.5 + 0.3
    pairwise = 0.7 + 0.1
    w1 = (1 * 1 + 0 * 1 + 1 * 2) / 4  # weights normalised per clique
    w2 = (0 * 3 + 1 * 1) / 4
    clique = min(2 * w1, 2 - 2 * w1) + min(2 * w2, 2 - 2 * w2)
    assert mrf.energy(y, ENV) == pytest.approx(unary + pairwise + clique)
    np.testing.assert_allclose(mrf.clique_values(y), [w1, w2])
    per_clique = [ENV, LowerLinearEnvelope([1.0], [0.0])]
    assert mrf.energy(y, per_clique) == pytest.approx(
        unary + pairwise + min(2 * w1, 2 - 2 * w1) + w2
    )


def test_clique_weights_are_normalised_and_default_uniform():
    mrf = small_mrf()
    np.testing.assert_allclose(mrf.clique_weights[0], [0.25, 0.25, 0.5])
    uniform = small_mrf(clique_weights=None)
    np.testing.assert_allclose(uniform.clique_weights[1], [0.5, 0.5])
    assert BinaryMRF(np.zeros((2, 2)), edges=[[0, 1]]).edge_weights.tolist() == [1.0]


def test_arrays_are_validated_copies():
    unary = np.zeros((3, 2))
    mrf = small_mrf(unary=unary)
    unary[0, 0] = 9.0
    assert mrf.unary[0, 0] == 0.0
    with pytest.raises(ValueError):
        mrf.unary[0, 0] = 1.0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"unary": np.zeros((3, 3))}, "unary must have shape"),
        ({"unary": np.zeros((0, 2))}, "unary must have shape"),
        (
            {"unary": np.array([[0.0, np.nan], [0, 0], [0, 0]])},
            r"unary must be finite; unary\[0, 1\]",
        ),
        ({"unary": np.array([[0.0, np.inf], [0, 0], [0, 0]])}, "unary must be finite"),
        ({"unary": np.array([["a", "b"]] * 3)}, "real numbers"),
        ({"edges": np.array([[0, 1, 2]])}, r"edges must have shape \(m, 2\)"),
        ({"edges": np.array([[0, 3]]), "edge_weights": [1.0]}, "outside"),
        ({"edges": np.array([[0, -1]]), "edge_weights": [1.0]}, "outside"),
        ({"edges": np.array([[0.0, 1.0]]), "edge_weights": [1.0]}, "integer node indices"),
        ({"edges": np.array([[1, 1]]), "edge_weights": [1.0]}, "to itself"),
        ({"edge_weights": np.array([0.7, -0.1])}, "non-submodular"),
        ({"edge_weights": np.array([0.7])}, r"edge_weights must have shape \(2,\)"),
        ({"edge_weights": np.array([0.7, np.nan])}, "edge_weights must be finite"),
        ({"edges": None}, "edge_weights was given without edges"),
        ({"cliques": [np.array([0, 1, 2]), np.array([], dtype=int)]}, "non-empty"),
        ({"cliques": [np.array([0, 1, 5]), np.array([1, 2])]}, r"cliques\[0\] holds node index 5"),
        ({"cliques": [np.array([0, 1, 1]), np.array([1, 2])]}, "more than once"),
        ({"clique_weights": [np.array([1.0, -1.0, 1.0]), np.array([1.0, 1.0])]}, "≥ 0"),
        ({"clique_weights": [np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0])]}, "sums to 0"),
        ({"clique_weights": [np.array([1.0, 1.0]), np.array([1.0, 1.0])]}, "must have shape"),
        ({"clique_weights": [np.array([1.0, np.inf, 1.0]), np.array([1.0, 1.0])]}, "finite"),
        ({"clique_weights": [np.array([1.0, 1.0, 1.0])]}, "one array per clique"),
        ({"cliques": None}, "clique_weights was given without cliques"),
    ],
)
def test_bad_input_raises_named_error(overrides, message):
    with pytest.raises(InputError, match=message):
        small_mrf(**overrides)


def test_bad_grid_shape():
    with pytest.raises(InputError, match="grid_shape"):
        BinaryMRF(np.zeros((6, 2)), grid_shape=(2, 2))


@pytest.mark.parametrize(
    ("labels", "message"),
    [
        (np.array([0, 1]), r"shape \(3,\)"),
        (np.array([0, 1, 2]), "only 0 and 1"),
        (np.array([0, 1, 0.5]), "only 0 and 1"),
        (np.array(["0", "1", "0"]), "labels 0 and 1"),
    ],
)
def test_bad_labels(labels, message):
    with pytest.raises(InputError, match=message):
        small_mrf().energy(labels, ENV)


def test_envelope_argument_is_checked():
    mrf = small_mrf()
    y = np.zeros(3, dtype=int)
    with pytest.raises(InputError, match="an envelope is required"):
        mrf.energy(y)
    with pytest.raises(InputError, match="2 cliques, the sequence 3 envelopes"):
        mrf.energy(y, [ENV, ENV, ENV])
    with pytest.raises(InputError, match=r"envelope\[1\] must be a LowerLinearEnvelope"):
        mrf.map([ENV, "line"])
    with pytest.raises(SeqpgmError, match="LowerLinearEnvelope or a sequence"):
        mrf.map(3.0)


def test_separability():
    assert not small_mrf().is_separable  # overlapping cliques and pairwise edges
    assert small_mrf(
        edges=None, edge_weights=None, cliques=[[0], [1, 2]], clique_weights=None
    ).is_separable
    zero_edges = small_mrf(edge_weights=[0.0, 0.0], cliques=[[0, 1], [2]], clique_weights=None)
    assert zero_edges.is_separable


def test_help_of_map_documents_its_parameters():
    import pydoc

    text = pydoc.render_doc(BinaryMRF.map, renderer=pydoc.plaintext)
    for name in ("envelope", "backend", "loss_augment", "backend_options", "Returns"):
        assert f"{name}" in text.split("Parameters", 1)[1], name
    assert "MapResult" in text
