"""The sector MRF head: it must find planted sector agreement, and only where it is."""

import warnings

import numpy as np
import pytest

from seqpgm.errors import DataError, InputError, NotFittedError
from seqpgm.market.data.panel import Sectors
from seqpgm.market.mrf_head import SectorMRFHead, sector_assignment, sector_batch
from seqpgm.mrf import BinaryMRF, ConvergenceWarning

N_GROUPS, PER_GROUP = 6, 4


def _planted(n_steps, seed, agreement=0.9, groups=N_GROUPS, per_group=PER_GROUP, signal=0.5):
    """Labels that follow their group's per-step direction with probability ``agreement``
    (else a fair coin), one noisy feature per node whose mean is ±signal by its own label.
    The best rule on the feature alone is its sign; a group holds the rest of the evidence."""
    rng = np.random.default_rng(seed)
    group = np.repeat(np.arange(groups), per_group)
    agreement = np.broadcast_to(np.asarray(agreement, dtype=float), (groups,))
    direction = rng.random((n_steps, groups)) < 0.5
    follows = rng.random((n_steps, group.size)) < agreement[group]
    coin = rng.random((n_steps, group.size)) < 0.5
    labels = np.where(follows, direction[:, group], coin).astype(np.int8)
    features = (2.0 * labels - 1.0) * signal + rng.normal(size=labels.shape)
    return features[..., None], labels, group


def _sign_accuracy(features, labels):
    return float(np.mean((features[..., 0] > 0) == labels))


def _fit(features, labels, sectors, **params):
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)  # these fits must converge
        return (
            SectorMRFHead(SectorMRFHead.default_learner(n_lines=4, random_state=0))
            .set_params(**params)
            .fit(features, labels, sectors)
        )


@pytest.fixture(scope="module")
def planted():
    train = _planted(1500, seed=0)
    test = _planted(1500, seed=1)
    return train, test


def test_planted_sector_agreement_beats_the_unaries_alone(planted):
    (features, labels, groups), (test_features, test_labels, _) = planted
    head = _fit(features, labels, groups)
    baseline = _sign_accuracy(test_features, test_labels)
    # a group of 4 that agrees 90 % of the time carries far more than the node's own signal
    assert head.score(test_features, test_labels) >= baseline + 0.08
    assert head.converged_ and head.n_outer_ >= 1
    envelope = head.envelopes_[0]
    # consistency: mixed sectors cost more than the chord between all-down and all-up
    assert envelope(0.5) > (envelope(0.0) + envelope(1.0)) / 2 + 0.05


def test_shuffled_sectors_give_no_gain(planted):
    (features, labels, groups), (test_features, test_labels, _) = planted
    baseline = _sign_accuracy(test_features, test_labels)
    shuffled = np.random.default_rng(0).permutation(groups)
    # a random relabelling keeps a few same-group pairs in a sector by chance: little gain
    assert _fit(features, labels, shuffled).score(test_features, test_labels) <= baseline + 0.02
    # one member of every group in each sector: no structure left to find at all
    crossed = np.tile(np.arange(PER_GROUP), N_GROUPS)
    assert _fit(features, labels, crossed).score(test_features, test_labels) <= baseline + 0.005


def test_per_sector_envelopes_learn_where_sectors_agree():
    features, labels, groups = _planted(1500, seed=2, agreement=[0.95, 0.95, 0.5, 0.5], groups=4)
    names = np.array(["a", "b", "c", "d"])[groups]
    head = _fit(features, labels, names, envelopes="per_sector", learner__C=10.0)
    assert head.sector_names_ == ("a", "b", "c", "d") and len(head.envelopes_) == 4
    humps = [e(0.5) - (e(0.0) + e(1.0)) / 2 for e in head.envelopes_]
    # sectors that agree get a consistency hump at least twice that of independent ones
    assert min(humps[:2]) > 2 * max(humps[2:])


def test_weights_are_renormalised_over_the_symbols_present():
    sectors = np.array([0, 0, 0, 1, 1])
    index_weights = np.array([0.6, 0.3, 0.1, 2.0, 0.0])
    mask = np.array(
        [
            [True, True, True, True, True],
            [False, True, True, False, True],  # sector 1: only a weight-0 symbol is present
            [False, False, False, True, False],  # sector 0 absent: no clique, no empty one
        ]
    )
    built = sector_batch(mask, sectors, index_weights)
    batch = built.batch
    assert built.clique_step.tolist() == [0, 0, 1, 1, 2]
    assert built.clique_sector.tolist() == [0, 1, 0, 1, 1]
    assert batch.example.tolist() == [0, 0, 1, 1, 2] and batch.n_examples == 3
    assert built.step.tolist() == [0, 0, 0, 0, 0, 1, 1, 1, 2]
    assert built.symbol.tolist() == [0, 1, 2, 3, 4, 1, 2, 4, 3]
    np.testing.assert_allclose(
        batch.weights, [0.6, 0.3, 0.1, 1.0, 0.0, 0.75, 0.25, 1.0, 1.0], rtol=1e-15
    )
    assert built.n_uniform_cliques == 1  # step 1, sector 1: the weight-0 symbol alone
    assert batch.envelope.tolist() == [0] * 5
    per_sector = sector_batch(mask, sectors, index_weights, per_sector_envelopes=True)
    assert per_sector.batch.envelope.tolist() == [0, 1, 0, 1, 1]
    assert per_sector.batch.n_envelopes == 2


@pytest.mark.parametrize("envelopes", ["shared", "per_sector"])
def test_predictions_are_the_mincut_map_of_every_step(envelopes):
    """Each step's prediction has the st-mincut's energy on a BinaryMRF built by hand from
    the present symbols (BinaryMRF normalises the index weights over the clique it is given)."""
    rng = np.random.default_rng(3)
    features, labels, groups = _planted(60, seed=3, groups=3, per_group=4)
    index_weights = rng.uniform(0.0, 1.0, groups.size)
    mask = rng.random(labels.shape) > 0.3
    features[~mask] = np.nan  # absent nodes may hold anything
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        head = SectorMRFHead(
            SectorMRFHead.default_learner(n_lines=4, C=10.0, random_state=0), envelopes
        )
        head.fit(features, labels, groups, index_weights, mask)
    predicted = head.predict(features, mask)
    assert predicted.dtype == np.int8 and np.all(predicted[~mask] == -1)
    unary_diff = head.unary_diff(features, mask)
    for t in range(labels.shape[0]):
        present = np.flatnonzero(mask[t])
        if not present.size:
            continue
        cliques, weights, potentials = [], [], []
        for g in np.unique(groups[present]):
            members = np.flatnonzero(groups[present] == g)
            if index_weights[present[members]].sum() == 0:
                continue  # the uniform fallback; not what this test checks
            cliques.append(members)
            weights.append(index_weights[present[members]])
            potentials.append(head.envelopes_[g if envelopes == "per_sector" else 0])
        if len(cliques) < np.unique(groups[present]).size:
            continue
        unary = np.column_stack([np.zeros(present.size), unary_diff[t, present]])
        mrf = BinaryMRF(unary, cliques=cliques, clique_weights=weights)
        cut = mrf.map(potentials, backend="pymaxflow")
        ours = mrf.energy(predicted[t, present], potentials)
        assert ours == pytest.approx(cut.energy, rel=1e-9, abs=1e-9)


def test_sector_assignment_from_a_sectors_file():
    sectors = Sectors(
        names=("tech", "banks"),
        members=(("A", "B"), ("C",)),
        weights=(np.array([0.25, 0.75]), np.array([1.0])),
        unassigned=(),
        unknown=(),
        source="sectors.csv",
    )
    names, weights = sector_assignment(sectors, ["C", "A", "B"])
    assert names == ("banks", "tech", "tech") and weights.tolist() == [1.0, 0.25, 0.75]
    with pytest.raises(DataError, match=r"belong to no sector.*first: D"):
        sector_assignment(sectors, ["A", "D"])
    overlapping = Sectors(
        ("tech", "banks"), (("A", "B"), ("A",)), (np.ones(2) / 2, np.ones(1)), (), (), "s.csv"
    )
    with pytest.raises(DataError, match=r"several sectors.*A in tech, banks"):
        sector_assignment(overlapping, ["A", "B"])


@pytest.fixture(scope="module")
def small_head():
    features, labels, groups = _planted(40, seed=4, groups=2, per_group=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        head = SectorMRFHead(SectorMRFHead.default_learner(n_lines=3, random_state=0)).fit(
            features, labels, groups
        )
    return head, features, labels, groups


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda f, y, s, w, m: (f[:, :, 0], y[:-1], s, w, m), r"labels must have shape \(40, 6\)"),
        (lambda f, y, s, w, m: (f, y, s[:-1], w, m), "one sector per symbol, 6 in all"),
        (lambda f, y, s, w, m: (f, y, [0, 0, None, 1, 1, 1], w, m), r"sectors\[2\] is None"),
        (lambda f, y, s, w, m: (f, y, ["a", "", "a", "b", "b", "b"], w, m), r"sectors\[1\]"),
        (lambda f, y, s, w, m: (f, y, s, -w, m), r"index_weights\[0\] = -1.0"),
        (lambda f, y, s, w, m: (f, y, s, w[:2], m), "6 real numbers"),
        (lambda f, y, s, w, m: (f, y, s, w, m[:, :2]), r"mask must have shape \(40, 6\)"),
        (lambda f, y, s, w, m: (f, y, s, w, m * 2), "mask must hold booleans"),
        (lambda f, y, s, w, m: (f, y, s, w, ~m), "no node to learn from"),
        (lambda f, y, s, w, m: (f, y * 2, s, w, m), r"labels must be 0 or 1.*labels\[1, 3\] = 2"),
        (lambda f, y, s, w, m: (f[None], y, s, w, m), r"features must have shape \(T, S, F\)"),
        (lambda f, y, s, w, m: (f.astype(str), y, s, w, m), "features must hold real numbers"),
    ],
)
def test_bad_fit_input_is_rejected(small_head, change, message):
    _, features, labels, groups = small_head
    args = change(features, labels, groups, np.ones(6), np.ones(labels.shape, dtype=bool))
    with pytest.raises(InputError, match=message):
        SectorMRFHead(SectorMRFHead.default_learner(n_lines=2)).fit(*args)


def test_nan_features_are_an_error_only_where_present(small_head):
    head, features, labels, _ = small_head
    holes = features.copy()
    holes[5, 2, 0] = np.nan
    with pytest.raises(InputError, match=r"features\[5, 2, 0\] = nan \(1 non-finite"):
        head.predict(holes)
    mask = np.ones(labels.shape, dtype=bool)
    mask[5, 2] = False
    predicted = head.predict(holes, mask)
    assert predicted[5, 2] == -1 and np.all(predicted[mask] >= 0)


def test_predict_checks_the_fitted_layout(small_head):
    head, features, labels, groups = small_head
    with pytest.raises(NotFittedError, match="not fitted yet"):
        SectorMRFHead().predict(features)
    with pytest.raises(InputError, match=r"shape \(T, 6, 1\)"):
        head.predict(features[:, :5])
    with pytest.raises(InputError, match="'shared' or 'per_sector'"):
        SectorMRFHead(envelopes="each").fit(features, labels, groups)
    assert head.score(features, labels) == pytest.approx(np.mean(head.predict(features) == labels))
