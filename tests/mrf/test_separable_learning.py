"""The batched latent structural SVM against the per-MRF LatentSSVM, and its contract."""

import warnings

import numpy as np
import pytest

from seqpgm.errors import InputError, NotFittedError
from seqpgm.mrf import BinaryMRF, ConvergenceWarning, LatentSSVM
from seqpgm.mrf.separable import SeparableBatch
from seqpgm.mrf.separable_learning import SeparableLatentSSVM, _Training


def _sector_like_problem(seed, n_mrfs=8, n_cliques=3):
    """MRFs of disjoint weighted cliques whose labels agree within a clique 85 % of the time,
    with noisy unary differences d; as BinaryMRFs (unary [0, d]) and as one batch (F = 1)."""
    rng = np.random.default_rng(seed)
    mrfs, labels, clique, example, unary_diff, weights = [], [], [], [], [], []
    for n in range(n_mrfs):
        sizes = rng.integers(2, 6, size=n_cliques)
        direction = rng.random(n_cliques) < 0.5
        y = np.concatenate(
            [
                np.where(rng.random(s) < 0.85, d, 1 - d)
                for s, d in zip(sizes, direction, strict=True)
            ]
        ).astype(np.int8)
        d = -(2.0 * y - 1.0) * 0.5 + rng.normal(size=y.size)
        starts = np.cumsum(sizes) - sizes
        members = [np.arange(a, a + s) for a, s in zip(starts, sizes, strict=True)]
        w = [rng.uniform(0.2, 1.0, s) for s in sizes]
        mrfs.append(
            BinaryMRF(np.column_stack([np.zeros(y.size), d]), cliques=members, clique_weights=w)
        )
        labels.append(y)
        clique.append(np.repeat(np.arange(n_cliques), sizes) + n * n_cliques)
        example += [n] * n_cliques
        unary_diff.append(d)
        weights.append(np.concatenate(w))
    batch = SeparableBatch(
        np.concatenate(clique),
        np.concatenate(weights),
        example=np.array(example),
        features=np.concatenate(unary_diff)[:, None],
    )
    return mrfs, labels, batch, np.concatenate(labels)


def test_batched_learner_follows_latent_ssvm_step_for_step():
    """With φ_i = d_i the batched model is LatentSSVM's (ψ^unary = Σ_i y_i d_i): same init,
    same cuts, same CCCP, so the same θ = [θ^H, θ^unary] and the same iteration counts."""
    mrfs, labels, batch, truth = _sector_like_problem(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        reference = LatentSSVM(n_lines=3, C=10.0, random_state=0).fit(mrfs, labels)
        batched = SeparableLatentSSVM(n_lines=3, C=10.0, random_state=0).fit(batch, truth)
    assert reference.n_outer_ > 1  # CCCP re-imputed z* at least once
    assert (batched.n_outer_, batched.n_inner_) == (reference.n_outer_, reference.n_inner_)
    np.testing.assert_allclose(batched.theta_, reference.theta_[:-1], rtol=0, atol=1e-8)
    assert batched.unary_weights_ == pytest.approx([reference.unary_weight_], abs=1e-8)
    predicted = batched.predict(batch)
    assert np.array_equal(predicted, np.concatenate(reference.predict(mrfs)))
    assert batched.score(batch, truth) == pytest.approx(reference.score(mrfs, labels))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_loss_augmented_features_and_losses_equal_latent_ssvm(seed):
    """At any feasible θ: every example's ψ(ŷ, ẑ), its Hamming loss and ψ(y*, z*)."""
    mrfs, labels, batch, truth = _sector_like_problem(seed, n_mrfs=5)
    rng = np.random.default_rng(seed)
    k = 4
    theta = np.concatenate(
        [[rng.uniform(0.1, 3)], -rng.uniform(0.1, 4, k - 1), rng.uniform(0.05, 2, k - 1)]
    )
    theta = np.append(theta, rng.uniform(0.2, 2.0))  # θ^unary
    reference = LatentSSVM(n_lines=k)
    batched = SeparableLatentSSVM(n_lines=k)
    batched.n_envelopes_, batched.n_features_in_ = 1, 1
    data = _Training.of(batch)
    ref_features, ref_losses = reference._most_violated(theta, mrfs, labels)
    features, losses = batched._most_violated(theta, data, truth)
    np.testing.assert_allclose(features, ref_features, rtol=0, atol=1e-12)
    np.testing.assert_allclose(losses, ref_losses, rtol=0, atol=1e-15)
    np.testing.assert_allclose(
        batched._truth_features(theta, data, truth),
        reference._truth_features(theta, mrfs, labels),
        rtol=0,
        atol=1e-12,
    )


def test_per_envelope_features_go_to_their_own_block():
    """A clique of envelope g adds its ψ^H to block g of its example only."""
    batch = SeparableBatch(
        [0, 0, 1, 2],
        [1.0, 3.0, 1.0, 1.0],
        example=[0, 0, 1],
        envelope=[1, 0, 1],
        features=[[1.0], [2.0], [4.0], [8.0]],
    )
    model = SeparableLatentSSVM(n_lines=2)
    model.n_envelopes_, model.n_features_in_ = 2, 1
    # θ^H = [a_1, Δa, Δb] per envelope: z = 1 iff Δa·W + Δb < 0
    theta = np.array([1.0, -2.0, 0.5, 1.0, -2.0, 1.5, 0.0])
    features = model._joint_features(_Training.of(batch), np.array([0, 1, 1, 0], np.int8), theta)
    # example 0: clique 0 (envelope 1, W = ¾, −2·¾ + 1.5 = 0 is not < 0: z = 0) and
    #            clique 1 (envelope 0, W = 1, −2 + 0.5 < 0: z = 1); unary part 2 + 4
    # example 1: clique 2 (envelope 1, W = 0: z = 0); unary part 0
    expected = np.array([[1.0, 1.0, 1.0, 0.75, 0.0, 0.0, 6.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(features, expected)


def test_fit_warns_at_the_iteration_cap_and_keeps_its_contract():
    _, _, batch, truth = _sector_like_problem(4)
    model = SeparableLatentSSVM(n_lines=3, C=10.0, max_inner=2, random_state=0)
    with pytest.warns(ConvergenceWarning, match="max_inner = 2"):
        model.fit(batch, truth)
    assert not model.converged_
    assert model.theta_.shape == (2 * 3 - 1 + 1,) and len(model.envelopes_) == 1
    assert model.get_params()["max_inner"] == 2
    assert {"outer", "iteration", "objective", "violation", "seconds"} <= set(model.history_[0])
    predicted = model.predict(batch)
    assert predicted.dtype == np.int8 and predicted.shape == (batch.n_nodes,)
    # parameters set after fit wait for the next fit (n_lines splits θ: 5 would misread it)
    model.set_params(C=5.0, n_lines=5)
    np.testing.assert_array_equal(model.predict(batch), predicted)
    np.testing.assert_array_equal(model.unary_diff(batch), batch.features @ model.unary_weights_)


def test_bad_learner_input_is_rejected():
    _, _, batch, truth = _sector_like_problem(5, n_mrfs=2)
    with pytest.raises(NotFittedError, match="not fitted yet"):
        SeparableLatentSSVM().predict(batch)
    with pytest.raises(InputError, match="has no features"):
        SeparableLatentSSVM().fit(SeparableBatch(batch.clique), truth)
    with pytest.raises(InputError, match="must be a SeparableBatch"):
        SeparableLatentSSVM().fit([batch], truth)
    with pytest.raises(InputError, match="one label per node"):
        SeparableLatentSSVM().fit(batch, truth[:-1])
    with pytest.raises(InputError, match="n_lines must be > 0"):
        SeparableLatentSSVM(n_lines=0).fit(batch, truth)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = SeparableLatentSSVM(n_lines=2, C=1.0, random_state=0).fit(batch, truth)
    two_features = SeparableBatch(batch.clique, features=np.ones((batch.n_nodes, 2)))
    with pytest.raises(InputError, match="fitted on 1"):
        model.predict(two_features)
    per_envelope = SeparableBatch(
        batch.clique, features=batch.features, envelope=np.arange(batch.n_cliques) % 2
    )
    with pytest.raises(InputError, match="learned 1 envelopes"):
        model.predict(per_envelope)


@pytest.mark.parametrize(("rise", "converged"), [(0.5, True), (2.0, False)])
def test_cccp_rests_on_a_rise_within_the_inner_accuracy(monkeypatch, rise, converged):
    """An inner loop knows its objective to C·tol: a smaller rise ends CCCP converged with the
    earlier θ, a larger one is reported as a rise."""
    from seqpgm.mrf import learning

    _, _, batch, truth = _sector_like_problem(6, n_mrfs=2)
    model = SeparableLatentSSVM(n_lines=2, C=100.0, tol=1e-3, random_state=0)
    thetas = iter([np.full(4, 1.0), np.full(4, 2.0)])
    objectives = iter([10.0, 10.0 + rise * model.C * model.tol])

    def scripted_inner(problem, C, max_iter, tol, solver, record):
        record({"iteration": 1, "objective": 0.0, "violation": 0.0, "xi": 0.0, "active_lines": 1})
        return next(thetas), 0.0, 1, True

    monkeypatch.setattr(learning, "_cutting_plane", scripted_inner)
    monkeypatch.setattr(SeparableLatentSSVM, "_latent_objective", lambda *a: next(objectives))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        model.fit(batch, truth)
    assert model.converged_ is converged and model.n_outer_ == 2
    assert len(caught) == (0 if converged else 1)
    np.testing.assert_array_equal(model.theta_, np.full(4, 1.0))  # the lower objective's θ
