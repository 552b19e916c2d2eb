import functools
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seqpgm.errors import InputError, NotFittedError, SeqpgmError, SolverError
from seqpgm.mrf import BinaryMRF, ConvergenceWarning, LowerLinearEnvelope
from seqpgm.mrf.datasets import checkerboard
from seqpgm.mrf.learning import (
    EnvelopeSSVM,
    LatentSSVM,
    _complete_latent,
    _interpolation_features,
    latent_envelope,
    sampled_envelope,
)
from seqpgm.mrf.qp import ClarabelQP

from .strategies import mrfs

HISTORY_KEYS = {"outer", "iteration", "objective", "violation", "xi", "active_lines", "seconds"}


@functools.cache
def _board(kind="monotonous", size=64, square=16, seed=0):
    """Boards are read-only, so tests share them."""
    return checkerboard(kind, size=size, square=square, seed=seed)


def _grid_edges(size):
    """4-neighbour edges of a size × size grid in row-major order, shape (2·size·(size−1), 2)."""
    index = np.arange(size * size).reshape(size, size)
    right = np.column_stack([index[:, :-1].ravel(), index[:, 1:].ravel()])
    down = np.column_stack([index[:-1, :].ravel(), index[1:, :].ravel()])
    return np.concatenate([right, down])


def _with_grid_edges(mrf, size):
    edges = _grid_edges(size)
    return BinaryMRF(mrf.unary, edges, np.ones(len(edges)), mrf.cliques, mrf.clique_weights)


def _random_theta_h(rng, k):
    """θ^H with a_1 > 0, Δa < 0, Δb > 0; breakpoints Δb/−Δa in random order, some beyond 1."""
    slope_steps = -rng.uniform(0.01, 5.0, size=k - 1)
    intercept_steps = rng.uniform(0.01, 3.0, size=k - 1)
    return np.concatenate([[rng.uniform(0.01, 5.0)], slope_steps, intercept_steps])


def _random_concave_samples(rng, k):
    """K + 1 values at W = j/K with non-increasing increments (concave), any offset."""
    increments = np.sort(rng.normal(scale=2.0, size=k))[::-1]
    return rng.normal() + np.concatenate([[0.0], np.cumsum(increments)])


def _hinge_energy(theta_h, W):
    """theta_h[0]·W + Σ_k min(0, Δa_k·W + Δb_k), written out independently of the library."""
    k = (len(theta_h) + 1) // 2
    total = theta_h[0] * W
    for j in range(1, k):
        total = total + np.minimum(0.0, theta_h[j] * W + theta_h[k - 1 + j])
    return total


def _scaled_mrf(mrf, unary_weight, pairwise_weight):
    """The MRF with θ^unary and θ^pairwise applied, built through the public constructor."""
    if mrf.n_edges:
        edges, weights = mrf.edges, mrf.edge_weights * pairwise_weight
    else:
        edges = weights = None
    cliques = list(mrf.cliques) if mrf.n_cliques else None
    clique_weights = list(mrf.clique_weights) if mrf.n_cliques else None
    return BinaryMRF(mrf.unary * unary_weight, edges, weights, cliques, clique_weights)


@pytest.fixture(scope="module")
def latent_fit():
    mrf, truth = _board(seed=0)
    estimator = LatentSSVM(random_state=0)
    return estimator, estimator.fit([mrf], [truth])


@pytest.fixture(scope="module")
def envelope_fit():
    mrf, truth = _board(seed=0)
    estimator = EnvelopeSSVM()
    return estimator, estimator.fit([mrf], [truth])


def _check_history(fitted):
    assert len(fitted.history_) == fitted.n_inner_ >= 1
    for entry in fitted.history_:
        assert set(entry) >= HISTORY_KEYS
        assert 1 <= entry["outer"] <= fitted.n_outer_
        assert entry["xi"] >= 0.0
    outers = [entry["outer"] for entry in fitted.history_]
    assert outers == sorted(outers) and outers[-1] == fitted.n_outer_
    seconds = [entry["seconds"] for entry in fitted.history_]
    assert seconds == sorted(seconds)
    assert 0.0 <= seconds[-1] <= fitted.fit_seconds_


# -- learning the monotonous board ------------------------------------------------------------
def test_latent_ssvm_learns_the_monotonous_board(latent_fit):
    estimator, fitted = latent_fit
    assert fitted is estimator
    test_mrf, test_truth = _board(seed=1)
    assert fitted.score([test_mrf], [test_truth]) >= 0.99
    k = fitted.n_lines
    assert fitted.theta_.shape == (2 * k + 1,)
    assert isinstance(fitted.envelope_, LowerLinearEnvelope)
    assert fitted.envelope_.n_active <= 3
    assert fitted.envelope_ == latent_envelope(fitted.theta_[: 2 * k - 1])
    assert fitted.unary_weight_ == fitted.theta_[2 * k - 1] > 0
    assert fitted.pairwise_weight_ == fitted.theta_[2 * k] == 1.0  # fixed, not learned
    assert fitted.converged_ is True
    assert fitted.n_outer_ >= 1 and fitted.n_inner_ >= fitted.n_outer_
    _check_history(fitted)
    # Aθ ≥ ε exactly (eq. 4.30)
    assert fitted.theta_[0] >= fitted.eps
    assert np.all(fitted.theta_[1:k] <= -fitted.eps)
    assert np.all(fitted.theta_[k : 2 * k - 1] >= fitted.eps)
    (labels,) = fitted.predict([test_mrf])  # a board: an (H, W) image, as the README says
    assert labels.dtype == np.int8 and labels.shape == test_mrf.grid_shape
    assert np.mean(labels.ravel() == test_truth) == fitted.score([test_mrf], [test_truth])


def test_envelope_ssvm_learns_the_monotonous_board(envelope_fit):
    estimator, fitted = envelope_fit
    assert fitted is estimator
    test_mrf, test_truth = _board(seed=1)
    assert fitted.score([test_mrf], [test_truth]) >= 0.99
    k = fitted.n_samples
    assert fitted.theta_.shape == (k + 3,)
    samples = fitted.theta_[: k + 1]
    assert fitted.envelope_ == sampled_envelope(samples)
    np.testing.assert_allclose(fitted.envelope_(np.arange(k + 1) / k), samples, atol=1e-12)
    assert fitted.unary_weight_ == fitted.theta_[k + 1] > 0
    assert fitted.pairwise_weight_ == fitted.theta_[k + 2] == 1.0  # fixed, not learned
    assert fitted.n_outer_ == 1 and fitted.converged_ is True
    _check_history(fitted)
    concavity = -samples[:-2] + 2 * samples[1:-1] - samples[2:]
    assert np.all(concavity >= -1e-7)
    (labels,) = fitted.predict([test_mrf])
    assert labels.dtype == np.int8 and labels.shape == test_mrf.grid_shape


def test_verbose_prints_one_line_per_inner_iteration(capsys):
    mrf, truth = _board(size=32, square=8)
    for estimator in [LatentSSVM(random_state=0, verbose=True), EnvelopeSSVM(verbose=True)]:
        estimator.fit([mrf], [truth])
        lines = capsys.readouterr().out.splitlines()
        assert len(lines) == len(estimator.history_)
        assert all("objective" in line for line in lines)
    LatentSSVM(random_state=0).fit([mrf], [truth])
    assert capsys.readouterr().out == ""


# -- the latent energy ------------------------------------------------------------------------
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 8))
@settings(max_examples=200, deadline=None)
def test_latent_energy_is_the_sum_of_hinges(seed, k):
    rng = np.random.default_rng(seed)
    theta_h = _random_theta_h(rng, k)
    breakpoints = theta_h[k:] / -theta_h[1:k]
    W = np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 50), breakpoints[breakpoints <= 1]])
    expected = _hinge_energy(theta_h, W)
    np.testing.assert_allclose(latent_envelope(theta_h)(W), expected, rtol=1e-12, atol=1e-12)
    # θ^H·ψ^H(W, z) with ψ^H = [W, W·z_2 … W·z_K, z_2 … z_K] and z completed by eq. 4.28
    z = _complete_latent(theta_h, W)
    assert z.shape == (W.size, k - 1) and set(np.unique(z)) <= {0, 1}
    features = np.column_stack([W, W[:, None] * z, z])
    np.testing.assert_allclose(features @ theta_h, expected, rtol=1e-12, atol=1e-12)


def test_latent_envelope_of_ordered_lines_is_from_theta():
    env = LowerLinearEnvelope.tangents(2.0, 5)  # Δa < 0, Δb > 0, breakpoints increasing
    theta_h = env.theta
    assert latent_envelope(theta_h) == LowerLinearEnvelope.from_theta(theta_h)
    W = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(latent_envelope(theta_h)(W), env(W) - env.b[0], atol=1e-12)


def test_latent_envelope_orders_unordered_hinges():
    # hinge 1 switches on at W = 0.8, hinge 2 at W = 0.2: from_theta alone would be wrong
    theta_h = np.array([1.0, -1.0, -2.0, 0.8, 0.4])
    W = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(latent_envelope(theta_h)(W), _hinge_energy(theta_h, W), atol=1e-12)
    assert not np.allclose(LowerLinearEnvelope.from_theta(theta_h)(W), _hinge_energy(theta_h, W))
    assert latent_envelope(theta_h).n_active == 3


@given(mrf=mrfs(max_nodes=10), seed=st.integers(0, 2**32 - 1), k=st.integers(1, 6))
@settings(max_examples=150, deadline=None)
def test_latent_joint_feature_gives_the_energy(mrf, seed, k):
    """θ·ψ(y, z*) = E(y) of the MRF with the latent envelope and the scaled unary/pairwise."""
    rng = np.random.default_rng(seed)
    estimator = LatentSSVM(n_lines=k, learn_pairwise=True)
    theta_h = _random_theta_h(rng, k)
    unary_weight, pairwise_weight = rng.normal(), rng.uniform(0.0, 2.0)
    theta = np.concatenate([theta_h, [unary_weight, pairwise_weight]])
    y = rng.integers(0, 2, size=mrf.n_nodes).astype(np.int8)
    feature = estimator._joint_feature(mrf, y, theta)
    assert feature.shape == (2 * k + 1,)
    envelope = latent_envelope(theta_h) if mrf.n_cliques else None
    expected = _scaled_mrf(mrf, unary_weight, pairwise_weight).energy(y, envelope)
    assert feature @ theta == pytest.approx(expected, rel=1e-9, abs=1e-9)


@given(mrf=mrfs(max_nodes=10), seed=st.integers(0, 2**32 - 1), k=st.integers(1, 8))
@settings(max_examples=150, deadline=None)
def test_envelope_joint_feature_gives_the_energy(mrf, seed, k):
    """For concave samples θ·ψ(y) = E(y) with the sampled envelope (interpolation = min)."""
    rng = np.random.default_rng(seed)
    estimator = EnvelopeSSVM(n_samples=k, learn_pairwise=True)
    samples = _random_concave_samples(rng, k)
    unary_weight, pairwise_weight = rng.normal(), rng.uniform(0.0, 2.0)
    theta = np.concatenate([samples, [unary_weight, pairwise_weight]])
    y = rng.integers(0, 2, size=mrf.n_nodes).astype(np.int8)
    feature = estimator._joint_feature(mrf, y)
    assert feature.shape == (k + 3,)
    envelope = sampled_envelope(samples) if mrf.n_cliques else None
    expected = _scaled_mrf(mrf, unary_weight, pairwise_weight).energy(y, envelope)
    assert feature @ theta == pytest.approx(expected, rel=1e-9, abs=1e-9)


# -- the sampled envelope of Gould 2015 -------------------------------------------------------
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 12))
@settings(max_examples=200, deadline=None)
def test_sampled_envelope_passes_through_concave_samples(seed, k):
    rng = np.random.default_rng(seed)
    samples = _random_concave_samples(rng, k)
    env = sampled_envelope(samples)
    grid = np.arange(k + 1) / k
    assert env.n_lines == k
    np.testing.assert_allclose(env(grid), samples, rtol=1e-12, atol=1e-9)
    W = rng.uniform(0.0, 1.0, 50)
    np.testing.assert_allclose(env(W), np.interp(W, grid, samples), rtol=1e-12, atol=1e-9)


@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 12))
@settings(max_examples=200, deadline=None)
def test_interpolation_features_sum_the_interpolated_values(seed, k):
    rng = np.random.default_rng(seed)
    samples = rng.normal(size=k + 1)  # any samples, concave or not
    grid = np.arange(k + 1) / k
    values = np.concatenate([[0.0, 1.0, 1.0], grid, rng.uniform(0.0, 1.0, 20)])
    rng.shuffle(values)
    features = _interpolation_features(values, k)
    assert features.shape == (k + 1,)
    assert np.all(features >= -1e-12)
    assert features.sum() == pytest.approx(values.size)
    expected = np.interp(values, grid, samples).sum()
    assert features @ samples == pytest.approx(expected, rel=1e-12, abs=1e-9)


def test_interpolation_features_of_the_ends():
    np.testing.assert_allclose(_interpolation_features(np.array([0.0]), 4), [1, 0, 0, 0, 0])
    np.testing.assert_allclose(_interpolation_features(np.array([1.0]), 4), [0, 0, 0, 0, 1])
    np.testing.assert_allclose(_interpolation_features(np.array([0.375]), 4), [0, 0.5, 0.5, 0, 0])
    np.testing.assert_allclose(_interpolation_features(np.zeros(0), 3), np.zeros(4))


# -- estimator contract ----------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore::seqpgm.mrf.ConvergenceWarning")  # not what this tests
def test_same_random_state_gives_the_same_fit():
    # on the uniform board W takes many values, so the initialisation changes the result
    mrf, truth = _board("uniform", size=32, square=8)
    first = LatentSSVM(random_state=7).fit([mrf], [truth])
    second = LatentSSVM(random_state=7).fit([mrf], [truth])
    np.testing.assert_array_equal(first.theta_, second.theta_)
    assert first.n_inner_ == second.n_inner_
    assert [h["objective"] for h in first.history_] == [h["objective"] for h in second.history_]


def test_random_state_seeds_the_initialisation():
    mrf, truth = _board("uniform", size=32, square=8)

    def initial(random_state):
        return LatentSSVM(random_state=random_state)._initial_theta([mrf], [truth])

    np.testing.assert_array_equal(initial(3), initial(3))
    assert not np.array_equal(initial(3), initial(4))
    k = 10
    theta = initial(3)
    assert theta.shape == (2 * k,)
    assert theta[0] > 0 and np.all(theta[1:k] < 0) and np.all(theta[k : 2 * k - 1] > 0)


@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
def test_get_params_and_set_params_round_trip(cls):
    estimator = cls(C=10.0, tol=1e-5, learn_pairwise=True)
    params = estimator.get_params()
    assert params["C"] == 10.0 and params["tol"] == 1e-5 and params["learn_pairwise"] is True
    clone = cls(**params)
    assert clone.get_params() == params
    assert repr(clone) == repr(estimator)
    assert clone.set_params(C=3.0, verbose=True) is clone
    assert clone.get_params() == {**params, "C": 3.0, "verbose": True}
    assert cls().set_params(**params).get_params() == params


@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
def test_set_params_rejects_unknown_names(cls):
    estimator = cls()
    with pytest.raises(SeqpgmError, match="bogus"):
        estimator.set_params(bogus=1)
    assert not hasattr(estimator, "bogus")


def test_repr_shows_parameters():
    text = repr(LatentSSVM(n_lines=3, C=10.0, random_state=5))
    assert text.startswith("LatentSSVM(")
    for part in ["n_lines=3", "C=10.0", "random_state=5", "max_outer=100", "eps=1e-15"]:
        assert part in text
    text = repr(EnvelopeSSVM(n_samples=4))
    assert text.startswith("EnvelopeSSVM(") and "n_samples=4" in text and "max_iter=100" in text


# -- bad input --------------------------------------------------------------------------------
def _bad_training_sets():
    mrf, truth = _board(size=32, square=8)
    no_cliques = BinaryMRF(mrf.unary)
    return {
        "label 2": ([mrf], [np.where(truth == 1, 2, 0)], r"only 0 and 1.*= 2"),
        "wrong length": ([mrf], [truth[:-1]], r"shape \(1024,\)"),
        "list lengths": ([mrf, mrf], [truth], "same length"),
        "empty": ([], [], "empty"),
        "bare MRF": (mrf, [truth], "list of BinaryMRF"),
        "not an MRF": ([mrf, "board"], [truth, truth], r"mrfs\[1\] must be a BinaryMRF"),
        "no cliques": ([no_cliques], [truth], "cliques"),
    }


@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
@pytest.mark.parametrize("case", list(_bad_training_sets()))
def test_bad_training_set_raises(cls, case):
    mrfs_arg, labels, message = _bad_training_sets()[case]
    with pytest.raises(SeqpgmError, match=message):
        cls().fit(mrfs_arg, labels)


@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
def test_learn_pairwise_needs_edges(cls):
    mrf, truth = _board(size=32, square=8)
    with pytest.raises(SeqpgmError, match=r"learn_pairwise.*edges"):
        cls(learn_pairwise=True).fit([mrf], [truth])


@pytest.mark.parametrize(
    ("cls", "params", "message"),
    [
        (LatentSSVM, {"n_lines": 0}, "n_lines must be > 0"),
        (LatentSSVM, {"n_lines": 2.0}, "n_lines must be an integer"),
        (LatentSSVM, {"n_lines": True}, "n_lines must be an integer"),
        (LatentSSVM, {"C": -1}, "C must be > 0"),
        (LatentSSVM, {"C": 0.0}, "C must be > 0"),
        (LatentSSVM, {"C": float("inf")}, "C must be a finite number"),
        (LatentSSVM, {"max_inner": 1.5}, "max_inner must be an integer"),
        (LatentSSVM, {"max_outer": 0}, "max_outer must be > 0"),
        (LatentSSVM, {"tol": float("nan")}, "tol must be a finite number"),
        (LatentSSVM, {"tol": -1e-3}, "tol must be ≥ 0"),
        (LatentSSVM, {"eps": -1.0}, "eps must be ≥ 0"),
        (EnvelopeSSVM, {"n_samples": 0}, "n_samples must be > 0"),
        (EnvelopeSSVM, {"C": -1}, "C must be > 0"),
        (EnvelopeSSVM, {"max_iter": 1.5}, "max_iter must be an integer"),
        (EnvelopeSSVM, {"tol": float("nan")}, "tol must be a finite number"),
    ],
)
def test_bad_hyper_parameters_raise(cls, params, message):
    mrf, truth = _board(size=32, square=8)
    with pytest.raises(SeqpgmError, match=message):
        cls(**params).fit([mrf], [truth])


@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
def test_predict_before_fit_raises_not_fitted(cls):
    mrf, truth = _board(size=32, square=8)
    estimator = cls()
    with pytest.raises(NotFittedError, match="not fitted"):
        estimator.predict([mrf])
    with pytest.raises(SeqpgmError, match="not fitted"):
        estimator.score([mrf], [truth])
    assert issubclass(NotFittedError, SeqpgmError)


def test_predict_and_score_check_their_input(latent_fit):
    _, fitted = latent_fit
    mrf, truth = _board(seed=1)
    with pytest.raises(InputError, match="list of BinaryMRF"):
        fitted.predict(mrf)
    with pytest.raises(InputError, match="same length"):
        fitted.score([mrf, mrf], [truth])
    with pytest.raises(InputError, match="only 0 and 1"):
        fitted.score([mrf], [truth * 3])


# -- pairwise edges ---------------------------------------------------------------------------
@pytest.mark.parametrize("fixture", ["latent_fit", "envelope_fit"])
def test_unlearned_pairwise_edges_keep_their_weights_in_predict(request, fixture):
    """learn_pairwise=False: a user's edges keep their own weights (θ^pairwise = 1)."""
    _, fitted = request.getfixturevalue(fixture)
    assert fitted.learn_pairwise is False and fitted.pairwise_weight_ == 1.0
    mrf, _ = _board(size=32, square=8, seed=3)
    edges = _grid_edges(32)
    strong = BinaryMRF(mrf.unary, edges, np.full(len(edges), 50.0), mrf.cliques)
    (labels,) = fitted.predict([strong])  # strong has no grid_shape: one label per node
    expected = _scaled_mrf(strong, fitted.unary_weight_, 1.0).map(fitted.envelope_).labels
    np.testing.assert_array_equal(labels, expected)
    # the edges matter here: without them the prediction is another labelling
    without = _scaled_mrf(mrf, fitted.unary_weight_, 1.0).map(fitted.envelope_).labels
    assert not np.array_equal(labels, without)
    np.testing.assert_array_equal(fitted.predict([mrf])[0], mrf.to_image(without))


@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
def test_unlearned_pairwise_term_enters_the_cut_as_a_constant(cls):
    """The margin asked of θ is Δ(y*, ŷ) − (P(ŷ) − P(y*)), ŷ inferred with the edges."""
    mrf, truth = _board(size=16, square=8, seed=2)
    edges = _grid_edges(16)
    rng = np.random.default_rng(0)
    grid_mrf = BinaryMRF(mrf.unary, edges, rng.uniform(0.0, 0.3, len(edges)), mrf.cliques)
    estimator = cls(random_state=0) if cls is LatentSSVM else cls(n_samples=4)
    if cls is LatentSSVM:
        theta = estimator._initial_theta([grid_mrf], [truth])
        envelope = latent_envelope(theta[:-1])
    else:
        theta = np.concatenate([_random_concave_samples(rng, 4), [1.5]])
        envelope = sampled_envelope(theta[:-1])
    unary_weight = theta[-1]
    features, margins = estimator._most_violated(theta, [grid_mrf], [truth])
    scaled = _scaled_mrf(grid_mrf, unary_weight, 1.0)
    y_hat = scaled.map(envelope, loss_augment=truth).labels
    pairwise = BinaryMRF(np.zeros((grid_mrf.n_nodes, 2)), edges, grid_mrf.edge_weights)
    expected = np.mean(y_hat != truth) - (pairwise.energy(y_hat) - pairwise.energy(truth))
    assert pairwise.energy(y_hat) != pairwise.energy(truth)
    assert margins[0] == pytest.approx(expected, abs=1e-12)
    np.testing.assert_allclose(features[0], estimator._joint_feature(grid_mrf, y_hat, theta))


def test_latent_ssvm_learns_pairwise_weight_on_a_grid():
    mrf, truth = _board(size=32, square=8)
    grid_mrf = _with_grid_edges(mrf, 32)
    fitted = LatentSSVM(learn_pairwise=True, random_state=0).fit([grid_mrf], [truth])
    k = fitted.n_lines
    assert fitted.theta_.shape == (2 * k + 1,)
    assert fitted.pairwise_weight_ == fitted.theta_[2 * k] >= 0.0
    assert fitted.unary_weight_ == fitted.theta_[2 * k - 1]
    assert fitted.score([grid_mrf], [truth]) >= 0.99


def test_envelope_ssvm_learns_pairwise_weight_on_a_grid():
    mrf, truth = _board(size=32, square=8)
    grid_mrf = _with_grid_edges(mrf, 32)
    fitted = EnvelopeSSVM(learn_pairwise=True).fit([grid_mrf], [truth])
    k = fitted.n_samples
    assert fitted.theta_.shape == (k + 3,)
    assert fitted.pairwise_weight_ == fitted.theta_[k + 2] >= -1e-9
    assert fitted.score([grid_mrf], [truth]) >= 0.99


class _RoundOffQP:
    """Clarabel, then θ^pairwise pushed 1e-12 below what it returned (solver round-off)."""

    def __init__(self, index):
        self.index = index

    def __call__(self, P, q, G, h):
        x = np.array(ClarabelQP()(P, q, G, h))
        x[self.index] -= 1e-12
        return x


def test_latent_ssvm_projects_solver_round_off_onto_the_constraints():
    mrf, truth = _board(size=32, square=8)
    grid_mrf = _with_grid_edges(mrf, 32)
    k = 4
    estimator = LatentSSVM(n_lines=k, learn_pairwise=True, random_state=0)
    fitted = estimator.set_params(qp_solver=_RoundOffQP(2 * k)).fit([grid_mrf], [truth])
    assert fitted.pairwise_weight_ >= 0.0
    assert np.all(fitted._constraints().violations(fitted.theta_) == 0.0)


def test_envelope_ssvm_keeps_pairwise_weight_non_negative_despite_round_off():
    mrf, truth = _board(size=32, square=8)
    grid_mrf = _with_grid_edges(mrf, 32)
    k = 4
    estimator = EnvelopeSSVM(n_samples=k, learn_pairwise=True, qp_solver=_RoundOffQP(k + 2))
    fitted = estimator.fit([grid_mrf], [truth])
    assert fitted.pairwise_weight_ >= 0.0


# -- the QP solver ----------------------------------------------------------------------------
@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
@pytest.mark.parametrize("answer", [None, np.nan])
def test_failing_qp_solver_raises_solver_error(cls, answer):
    mrf, truth = _board(size=32, square=8)
    calls = []

    def failing(P, q, G, h):
        calls.append(P.copy())
        return None if answer is None else np.full(q.size, answer)

    with pytest.raises(SolverError, match="failed twice"):
        cls(qp_solver=failing).fit([mrf], [truth])
    assert len(calls) == 2  # one retry, then the error
    assert calls[0][-1, -1] == 0.0 and calls[1][-1, -1] > 0.0  # the retry is strictly convex
    with pytest.raises(SolverError):
        cls(qp_solver=lambda P, q, G, h: None).fit([mrf], [truth])


def test_qp_solver_failing_once_is_retried():
    mrf, truth = _board(size=32, square=8)
    solver = ClarabelQP()
    calls = []

    def flaky(P, q, G, h):
        calls.append(None)
        return None if len(calls) % 2 else solver(P, q, G, h)

    fitted = LatentSSVM(random_state=0, qp_solver=flaky).fit([mrf], [truth])
    assert len(calls) == 2 * fitted.n_inner_
    assert fitted.score([mrf], [truth]) >= 0.99


# -- convergence flags and warnings -----------------------------------------------------------
def test_convergence_warning_is_a_user_warning():
    assert issubclass(ConvergenceWarning, UserWarning)
    assert not issubclass(ConvergenceWarning, SeqpgmError)


def test_envelope_ssvm_truncated_is_not_converged_and_warns():
    mrf, truth = _board(size=32, square=8)
    with pytest.warns(ConvergenceWarning, match=r"EnvelopeSSVM did not converge.*max_iter = 2"):
        fitted = EnvelopeSSVM(max_iter=2).fit([mrf], [truth])
    assert fitted.converged_ is False
    assert fitted.n_inner_ == len(fitted.history_) == 2


def test_latent_ssvm_truncated_outer_loop_is_not_converged_and_warns():
    mrf, truth = _board(size=32, square=8)
    with pytest.warns(ConvergenceWarning, match=r"LatentSSVM did not converge.*max_outer = 1"):
        fitted = LatentSSVM(max_outer=1, random_state=0).fit([mrf], [truth])
    assert fitted.n_outer_ == 1 and fitted.converged_ is False
    assert {h["outer"] for h in fitted.history_} == {1}


def test_latent_ssvm_truncated_inner_loop_is_not_converged_and_warns():
    mrf, truth = _board(size=32, square=8)
    with pytest.warns(ConvergenceWarning, match=r"max_inner = 1 iterations") as caught:
        fitted = LatentSSVM(max_inner=1, random_state=0).fit([mrf], [truth])
    assert fitted.converged_ is False
    assert len([w for w in caught if w.category is ConvergenceWarning]) == 1
    assert caught[0].filename == __file__  # attributed to the caller of fit


@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
def test_converged_fit_does_not_warn(cls):
    mrf, truth = _board(size=32, square=8)
    estimator = cls(random_state=0) if cls is LatentSSVM else cls()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        fitted = estimator.fit([mrf], [truth])
    assert fitted.converged_ is True


@pytest.mark.parametrize("fixture", ["latent_fit", "envelope_fit"])
def test_parameters_set_after_fit_wait_for_the_next_fit(request, fixture):
    """scikit-learn's contract: set_params after fit leaves predict and score to the fitted
    model (n_lines / n_samples shape θ, so the new value would misread it)."""
    _, fitted = request.getfixturevalue(fixture)
    mrf, truth = _board(seed=1)
    clone = type(fitted)(**fitted.get_params())
    clone.__dict__.update({k: v for k, v in fitted.__dict__.items() if k.endswith("_")})
    before = clone.predict([mrf])[0]
    accuracy = clone.score([mrf], [truth])
    name = "n_lines" if isinstance(fitted, LatentSSVM) else "n_samples"
    assert clone.set_params(**{name: 5, "learn_pairwise": True}) is clone
    assert getattr(clone, name) == 5  # the parameter is set ...
    np.testing.assert_array_equal(clone.predict([mrf])[0], before)  # ... predict is as fitted
    assert clone.score([mrf], [truth]) == accuracy


# -- several training MRFs --------------------------------------------------------------------
@pytest.mark.parametrize("cls", [LatentSSVM, EnvelopeSSVM])
def test_two_boards_train_together_and_score_pools_pixels(cls):
    small, small_truth = _board(size=32, square=8, seed=0)
    large, large_truth = _board(size=64, square=16, seed=1)
    estimator = cls(random_state=0) if cls is LatentSSVM else cls()
    fitted = estimator.fit([small, large], [small_truth, large_truth])
    assert fitted.score([small], [small_truth]) >= 0.99
    assert fitted.score([large], [large_truth]) >= 0.99
    # boards of different sizes and accuracies tell pooling from averaging per board
    boards = [_board(size=32, square=8, seed=5), _board("unbalanced", size=64, square=16, seed=5)]
    mrf_list = [m for m, _ in boards]
    truth_list = [t for _, t in boards]
    predictions = fitted.predict(mrf_list)
    assert len(predictions) == 2
    correct = [np.sum(p.ravel() == t) for p, t in zip(predictions, truth_list, strict=True)]
    pooled = sum(correct) / sum(t.size for t in truth_list)
    per_board = np.mean([c / t.size for c, t in zip(correct, truth_list, strict=True)])
    assert pooled != pytest.approx(per_board)
    assert fitted.score(mrf_list, truth_list) == pytest.approx(pooled)
