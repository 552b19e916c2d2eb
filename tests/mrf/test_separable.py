"""Batched closed-form MAP of separable MRFs against brute force and st-mincut."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seqpgm.errors import InputError
from seqpgm.mrf import BinaryMRF, LowerLinearEnvelope, exhaustive_map
from seqpgm.mrf._cliques import clique_envelopes, energy
from seqpgm.mrf.separable import SeparableBatch, separable_energy, separable_map


def _random_problem(rng, n_examples, max_cliques, max_size, n_envelopes, dyadic):
    """A batch of separable MRFs, their unary differences and one envelope per id.

    Dyadic data (unaries in quarters, weights in eighths, integer slopes, intercepts in
    quarters) keeps every sum exact in floating point, so energies can be compared with ==.
    Weights of 0 and slopes and intercepts of any sign (redundant lines too) occur.
    """
    cliques, weights, example, envelope = [], [], [], []
    for n in range(n_examples):
        for _ in range(int(rng.integers(1, max_cliques + 1))):
            size = int(rng.integers(1, max_size + 1))
            if dyadic:
                w = rng.multinomial(8, rng.dirichlet(np.ones(size)))
            else:
                w = rng.uniform(0.0, 1.0, size) * (rng.random(size) > 0.2)
                w[rng.integers(size)] += 0.1
            cliques.append(np.full(size, len(example)))
            weights.append(w)
            example.append(n)
            envelope.append(int(rng.integers(n_envelopes)))
    clique = np.concatenate(cliques)
    if dyadic:
        unary_diff = rng.integers(-12, 13, clique.size) / 4.0
    else:
        unary_diff = rng.normal(scale=1.5, size=clique.size)
    envelopes = []
    for _ in range(n_envelopes):
        k = int(rng.integers(1, 6))
        if dyadic:
            envelopes.append(
                LowerLinearEnvelope(rng.integers(-4, 5, k), rng.integers(-8, 9, k) / 4.0)
            )
        else:
            envelopes.append(LowerLinearEnvelope(rng.normal(0, 3, k), rng.normal(0, 1.5, k)))
    order = rng.permutation(clique.size)  # nodes of a clique need not be contiguous
    batch = SeparableBatch(
        clique[order],
        np.concatenate(weights)[order],
        example=np.array(example),
        envelope=np.array(envelope),
        n_envelopes=n_envelopes,
    )
    return batch, unary_diff[order], envelopes


def _example_mrf(batch, unary_diff, envelopes, n):
    """Example n of the batch as a BinaryMRF (unary [0, d]), its envelopes and node ids."""
    nodes = np.flatnonzero(batch.node_example == n)
    local = {int(node): i for i, node in enumerate(nodes)}
    cliques, weights, clique_envelope = [], [], []
    for c in np.flatnonzero(batch.example == n):
        members = np.flatnonzero(batch.clique == c)
        cliques.append(np.array([local[int(m)] for m in members]))
        weights.append(batch.weights[members])
        clique_envelope.append(envelopes[batch.envelope[c]])
    unary = np.column_stack([np.zeros(nodes.size), unary_diff[nodes]])
    return BinaryMRF(unary, cliques=cliques, clique_weights=weights), clique_envelope, nodes


def _example_energies(batch, clique_energy):
    return np.bincount(batch.example, weights=clique_energy, minlength=batch.n_examples)


@given(seed=st.integers(0, 2**32 - 1), n_envelopes=st.integers(1, 3))
@settings(max_examples=120, deadline=None)
def test_batched_map_equals_brute_force_exactly(seed, n_envelopes):
    rng = np.random.default_rng(seed)
    batch, unary_diff, envelopes = _random_problem(rng, 3, 3, 4, n_envelopes, dyadic=True)
    result = separable_map(unary_diff, batch, envelopes)
    assert result.labels.dtype == np.int8 and result.labels.shape == (batch.n_nodes,)
    # the reported clique energies are the energies of the returned labels
    assert np.array_equal(
        result.energy, separable_energy(unary_diff, batch, envelopes, result.labels)
    )
    totals = _example_energies(batch, result.energy)
    for n in range(batch.n_examples):
        mrf, clique_envelope, nodes = _example_mrf(batch, unary_diff, envelopes, n)
        codes = np.arange(2**mrf.n_nodes)
        every = ((codes[:, None] >> np.arange(mrf.n_nodes)) & 1).astype(np.int8)
        all_energies = energy(mrf, every, clique_envelopes(clique_envelope))
        best = all_energies.min()
        assert totals[n] == best
        assert mrf.energy(result.labels[nodes], clique_envelope) == best
        if np.sum(all_energies == best) == 1:  # a unique optimum: the labelling itself
            assert np.array_equal(result.labels[nodes], every[np.argmin(all_energies)])


@pytest.mark.parametrize("dyadic", [True, False])
def test_batched_map_equals_mincut_on_many_graphs(dyadic):
    """One call over 150 random MRFs of up to 40 nodes; each checked against st-mincut."""
    rng = np.random.default_rng(11 + dyadic)
    batch, unary_diff, envelopes = _random_problem(rng, 150, 5, 8, 3, dyadic=dyadic)
    result = separable_map(unary_diff, batch, envelopes)
    totals = _example_energies(batch, result.energy)
    for n in range(batch.n_examples):
        mrf, clique_envelope, nodes = _example_mrf(batch, unary_diff, envelopes, n)
        ours = mrf.energy(result.labels[nodes], clique_envelope)
        for backend in ("pymaxflow", "scipy"):
            cut = mrf.map(clique_envelope, backend=backend)
            if dyadic and backend == "pymaxflow":
                assert ours == cut.energy and totals[n] == ours
            else:
                slack = 1e-9 * max(1.0, abs(cut.energy)) + cut.energy_error_bound
                assert ours <= cut.energy + slack
                assert totals[n] == pytest.approx(ours, rel=1e-12, abs=1e-12)


def test_batched_map_matches_the_loss_augmented_brute_force():
    """Loss augmentation is a shift of d; the closed form must minimise E − Δ too."""
    rng = np.random.default_rng(5)
    batch, unary_diff, envelopes = _random_problem(rng, 1, 3, 4, 1, dyadic=True)
    truth = rng.integers(0, 2, batch.n_nodes)
    shifted = unary_diff - (1.0 - 2.0 * truth) / batch.n_nodes
    result = separable_map(shifted, batch, envelopes)
    mrf, clique_envelope, nodes = _example_mrf(batch, unary_diff, envelopes, 0)
    _, best = exhaustive_map(mrf, clique_envelope, loss_augment=truth[nodes])
    labels = result.labels[nodes]
    objective = mrf.energy(labels, clique_envelope) - np.mean(labels != truth[nodes])
    assert objective == pytest.approx(best, abs=1e-12)


def test_ties_take_label_zero_and_zero_weights_follow_their_unary():
    # one clique: nodes 0, 1 weigh 1/2 each, node 2 weighs 0
    batch = SeparableBatch(np.zeros(3, dtype=int), [1.0, 1.0, 0.0])
    linear = LowerLinearEnvelope([4.0], [0.0])  # ψ(W) = 4W: node i pays d_i + 2 for label 1
    # d_0 + 4·½ = 0 is a tie, which takes label 0; node 2 has weight 0 and d < 0: label 1
    assert separable_map([-2.0, 5.0, -1e-9], batch, linear).labels.tolist() == [0, 0, 1]
    assert separable_map([-2.0 - 1e-9, 5.0, 1e-9], batch, linear).labels.tolist() == [1, 0, 0]
    # of two equally good lines the first is read
    twice = LowerLinearEnvelope([4.0, 4.0], [0.0, 0.0])
    assert separable_map([-3.0, 5.0, 0.0], batch, twice).line.tolist() == [0]
    # ψ(W) = 4·min(W, 1 − W): together the two nodes of d = −3 win (−6 + ψ(1) = −6 against
    # −3 + ψ(½) = −1 for one of them), and a zero-weight node ignores the envelope
    consistency = LowerLinearEnvelope([4.0, -4.0], [0.0, 4.0])
    result = separable_map([-3.0, -3.0, 0.5], batch, consistency)
    assert result.labels.tolist() == [1, 1, 0]
    assert result.line.tolist() == [1] and result.energy.tolist() == [-6.0]


def test_per_envelope_rows_are_read_per_clique():
    """Two identical cliques with different envelopes must get different labellings."""
    batch = SeparableBatch([0, 0, 1, 1], envelope=[0, 1])
    flat = LowerLinearEnvelope([0.0], [0.0])
    consistency = LowerLinearEnvelope([10.0, -10.0], [0.0, 10.0])
    result = separable_map([-1.0, 1.0, -1.0, 1.0], batch, [flat, consistency])
    assert result.labels.tolist() == [1, 0, 0, 0]
    swapped = separable_map([-1.0, 1.0, -1.0, 1.0], batch, [consistency, flat])
    assert swapped.labels.tolist() == [0, 0, 1, 0]


def test_weights_are_normalised_within_each_clique():
    batch = SeparableBatch([1, 0, 1, 0], [2.0, 1.0, 6.0, 3.0], example=[0, 0])
    assert batch.weights.tolist() == [0.25, 0.25, 0.75, 0.75]
    assert batch.clique_values(np.array([1, 0, 0, 1])).tolist() == [0.75, 0.25]
    assert batch.example_sizes.tolist() == [4]
    assert not batch.weights.flags.writeable


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"clique": [[0, 1]]}, "non-empty 1-D"),
        ({"clique": [0.0, 1.0]}, "integer ids"),
        ({"clique": [0, 2]}, "clique 1 has no member"),
        ({"clique": [0, -1]}, "must be ≥ 0"),
        ({"clique": [0, 1], "weights": [1.0, -1.0]}, r"weights\[1\] = -1.0"),
        ({"clique": [0, 0, 1], "weights": [0.0, 0.0, 1.0]}, "clique 0 sum to 0"),
        ({"clique": [0, 1], "weights": [1.0, np.nan]}, "must be finite"),
        ({"clique": [0, 1], "weights": [1.0]}, r"shape \(2,\)"),
        ({"clique": [0, 1], "example": [0]}, r"example must have shape \(2,\)"),
        ({"clique": [0, 1], "example": [1, 1]}, "example 0 has no member"),
        ({"clique": [0, 1], "envelope": [0, 3], "n_envelopes": 2}, "must be ≥ 4"),
        ({"clique": [0, 1], "features": np.ones((3, 2))}, r"features must have shape \(2, F\)"),
        ({"clique": [0, 1], "features": [[1.0], [np.inf]]}, r"features\[1, 0\] = inf"),
    ],
)
def test_bad_batches_are_rejected(kwargs, message):
    with pytest.raises(InputError, match=message):
        SeparableBatch(**kwargs)


def test_bad_map_arguments_are_rejected():
    batch = SeparableBatch([0, 0, 1], envelope=[0, 1])
    envelope = LowerLinearEnvelope([1.0], [0.0])
    with pytest.raises(InputError, match=r"unary_diff must have shape \(3,\)"):
        separable_map([0.0, 1.0], batch, [envelope, envelope])
    with pytest.raises(InputError, match="unary_diff must be finite"):
        separable_map([0.0, np.nan, 1.0], batch, [envelope, envelope])
    with pytest.raises(InputError, match="one LowerLinearEnvelope per clique"):
        separable_map([0.0, 1.0, 2.0], batch, [envelope])
    with pytest.raises(InputError, match="only 0 and 1"):
        separable_energy([0.0, 1.0, 2.0], batch, envelope, [0, 2, 1])
