"""scikit-learn's estimator checks, as far as they apply to the structured MRF learners.

scikit-learn is not a dependency of seqpgm, so ``check_estimator`` cannot run; the checks that
apply are written here after its ``sklearn.utils.estimator_checks`` (same names), for every
learner: LatentSSVM, EnvelopeSSVM (lists of BinaryMRF), SeparableLatentSSVM (a SeparableBatch)
and the market's SectorMRFHead ((T, S, F) features). :data:`NOT_APPLICABLE` names the checks
that do not apply and why.
"""

from __future__ import annotations

import inspect
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from seqpgm.errors import InputError, NotFittedError
from seqpgm.market.mrf_head import SectorMRFHead
from seqpgm.mrf import EnvelopeSSVM, LatentSSVM, SeparableLatentSSVM
from seqpgm.mrf.datasets import checkerboard
from tests.mrf.test_separable_learning import _sector_like_problem

NOT_APPLICABLE = {
    # the inputs are MRFs, clique batches or (T, S, F) panels, never a numeric 2-D X
    "check_estimators_dtypes": "X is a list of BinaryMRF (or a SeparableBatch), not an array",
    "check_dtype_object": "no object-dtype X: the model defines the features (ψ(y, z))",
    "check_complex_data": "no numeric X to make complex",
    "check_estimator_sparse_array": "no sparse X",
    "check_estimator_sparse_matrix": "no sparse X",
    "check_fit2d_1sample": "a sample is an MRF with its own nodes, not a row",
    "check_fit2d_1feature": "the joint feature map is fixed by the model, not by X's columns",
    "check_fit1d": "no 1-D X: an MRF carries its own unary costs",
    "check_fit2d_predict1d": "no 2-D X: MRFs in, labellings out",
    "check_estimators_nan_inf": "NaN is refused where an MRF is built (BinaryMRF), not in fit",
    "check_n_features_in": "n_features_in_ is a column count of X; an MRF has nodes instead "
    "(SectorMRFHead and SeparableLatentSSVM do set it, for their feature axis)",
    "check_n_features_in_after_fitting": "as check_n_features_in",
    "check_pipeline_consistency": "a Pipeline passes arrays between steps, not MRFs",
    "check_sample_weights_pandas_series": "fit takes no sample_weight",
    "check_sample_weights_not_an_array": "fit takes no sample_weight",
    "check_sample_weights_list": "fit takes no sample_weight",
    "check_sample_weights_shape": "fit takes no sample_weight",
    "check_sample_weight_equivalence": "fit takes no sample_weight",
    "check_classifiers_train": "y is a structured labelling per MRF, not a class per row",
    "check_classifiers_one_label": "as check_classifiers_train",
    "check_classifiers_classes": "as check_classifiers_train (no classes_)",
    "check_supervised_y_2d": "y is one labelling per MRF of its own size, not a 2-D target",
    "check_decision_proba_consistency": "no decision_function or predict_proba: MAP labellings",
    "check_estimators_partial_fit_n_features": "no partial_fit",
    "check_transformer_general": "not a transformer",
    "check_mixin_order": "no scikit-learn mixins (scikit-learn is not a dependency)",
    "check_estimator_tags_renamed": "no __sklearn_tags__ (scikit-learn is not a dependency)",
    "check_valid_tag_types": "no __sklearn_tags__",
    "check_requires_y_none": "y is required: there is no unsupervised MRF learner",
}


@dataclass
class Case:
    """An estimator class, hyper-parameters for a quick fit, and data to fit and predict."""

    make: Callable[..., Any]
    params: dict[str, Any]
    fit_args: tuple
    predict_arg: Any
    unfitted_method: str = "predict"

    def estimator(self) -> Any:
        return self.make(**self.params)


def _boards() -> tuple:
    train, y_train = checkerboard("monotonous", size=16, square=4, seed=0)
    test, _ = checkerboard("monotonous", size=16, square=4, seed=1)
    other, _ = checkerboard("unbalanced", size=16, square=4, seed=2)
    return ([train], [y_train]), [test, other]


def _panel() -> tuple:
    rng = np.random.default_rng(0)
    features = rng.normal(size=(24, 6, 1))
    labels = (features[..., 0] + 0.3 * rng.normal(size=(24, 6)) > 0).astype(np.int8)
    return (features, labels, ["a", "a", "a", "b", "b", "b"]), features


def _cases() -> dict[str, Case]:
    fit_mrfs, predict_mrfs = _boards()
    _, _, batch, truth = _sector_like_problem(0, n_mrfs=4)
    fit_panel, predict_panel = _panel()
    learner = SectorMRFHead.default_learner(n_lines=3, C=10.0, random_state=0)
    return {
        "LatentSSVM": Case(
            LatentSSVM, {"n_lines": 3, "C": 100.0, "random_state": 0}, fit_mrfs, predict_mrfs
        ),
        "EnvelopeSSVM": Case(EnvelopeSSVM, {"n_samples": 4}, fit_mrfs, predict_mrfs),
        "SeparableLatentSSVM": Case(
            SeparableLatentSSVM,
            {"n_lines": 3, "C": 10.0, "max_inner": 200, "random_state": 0},
            (batch, truth),
            batch,
        ),
        "SectorMRFHead": Case(
            SectorMRFHead, {"learner": learner, "envelopes": "shared"}, fit_panel, predict_panel
        ),
    }


CASES = _cases()


@pytest.fixture(params=list(CASES), scope="module")
def case(request) -> Case:
    return CASES[request.param]


@pytest.fixture(scope="module")
def fitted(case) -> Any:
    return case.estimator().fit(*case.fit_args)


def _same(a: Any, b: Any) -> None:
    if isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    else:
        np.testing.assert_array_equal(a, b)


def test_the_checks_left_out_say_why():
    applied = {name.removeprefix("test_") for name in globals() if name.startswith("test_check")}
    assert len(applied) >= 12 and not applied & set(NOT_APPLICABLE)
    assert all(len(reason) > 10 for reason in NOT_APPLICABLE.values())


def test_check_parameters_default_constructible(case):
    estimator = case.make()
    params = estimator.get_params(deep=False)
    signature_defaults = {
        name: p.default for name, p in inspect.signature(case.make).parameters.items()
    }
    assert params == signature_defaults


def test_check_no_attributes_set_in_init(case):
    estimator = case.estimator()
    assert set(vars(estimator)) == set(estimator.get_params(deep=False))
    for name, value in case.params.items():
        assert getattr(estimator, name) is value  # stored as given, not copied or coerced


def test_check_do_not_raise_errors_in_init_or_set_params(case):
    estimator = case.make(**dict.fromkeys(case.params, -1))  # nonsense, checked in fit
    estimator.set_params(**dict.fromkeys(case.params, "nonsense"))
    with pytest.raises((InputError, TypeError)):
        estimator.fit(*case.fit_args)


def test_check_get_params_invariance(case):
    estimator = case.estimator()
    shallow, deep = estimator.get_params(deep=False), estimator.get_params(deep=True)
    assert shallow.items() <= deep.items()


def test_check_set_params(case):
    estimator = case.estimator()
    params = estimator.get_params(deep=False)
    assert estimator.set_params(**params) is estimator
    assert estimator.get_params(deep=False) == params
    with pytest.raises(InputError, match="has no parameter 'no_such'"):
        estimator.set_params(no_such=1)


def test_check_estimator_repr(case):
    text = repr(case.estimator())
    assert text.startswith(f"{case.make.__name__}(") and text.endswith(")")


def test_check_estimators_unfitted(case):
    with pytest.raises(NotFittedError, match="not fitted yet"):
        getattr(case.estimator(), case.unfitted_method)(case.predict_arg)


def test_check_estimators_fit_returns_self(case, fitted):
    estimator = case.estimator()
    assert estimator.fit(*case.fit_args) is estimator


def test_check_estimators_overwrite_params(case):
    estimator = case.estimator()
    before = estimator.get_params(deep=True)
    estimator.fit(*case.fit_args)
    after = estimator.get_params(deep=True)
    assert after.keys() == before.keys()
    assert all(after[name] is before[name] or after[name] == before[name] for name in before)


def test_check_dont_overwrite_parameters(case):
    estimator = case.estimator()
    before = dict(vars(estimator))
    estimator.fit(*case.fit_args)
    added = set(vars(estimator)) - set(before)
    assert added and all(name.endswith("_") for name in added), added
    assert all(vars(estimator)[name] is value for name, value in before.items())


def test_check_fit_check_is_fitted(case, fitted):
    assert not [name for name in vars(case.estimator()) if name.endswith("_")]
    assert [name for name in vars(fitted) if name.endswith("_")]


def test_check_fit_idempotent(case, fitted):
    again = case.estimator().fit(*case.fit_args)
    _same(again.predict(case.predict_arg), fitted.predict(case.predict_arg))
    refit = case.estimator()
    refit.fit(*case.fit_args)
    refit.fit(*case.fit_args)  # a second fit starts from scratch
    _same(refit.predict(case.predict_arg), fitted.predict(case.predict_arg))


def test_check_estimators_pickle(case, fitted):
    restored = pickle.loads(pickle.dumps(fitted))
    _same(restored.predict(case.predict_arg), fitted.predict(case.predict_arg))


def test_check_dict_unchanged(case, fitted):
    before = dict(vars(fitted))
    fitted.predict(case.predict_arg)
    assert vars(fitted).keys() == before.keys()
    assert all(vars(fitted)[k] is v for k, v in before.items())


def test_check_methods_subset_invariance(case, fitted):
    """A prediction of one sample does not depend on the others predicted with it (an MRF of
    a list; a time step of a panel). A SeparableBatch is one joint sample: not split."""
    if isinstance(fitted, SeparableLatentSSVM):
        pytest.skip("a SeparableBatch's examples are predicted as one batch")
    whole = fitted.predict(case.predict_arg)
    if isinstance(fitted, SectorMRFHead):
        _same(fitted.predict(case.predict_arg[:5]), whole[:5])
    else:
        _same([fitted.predict([mrf])[0] for mrf in case.predict_arg], whole)


def test_check_methods_sample_order_invariance(case, fitted):
    if isinstance(fitted, SeparableLatentSSVM):
        pytest.skip("a SeparableBatch's examples are predicted as one batch")
    whole = fitted.predict(case.predict_arg)
    _same(fitted.predict(case.predict_arg[::-1]), whole[::-1])


def test_check_estimators_empty_data_messages(case):
    if isinstance(case.predict_arg, list):
        with pytest.raises(InputError, match="mrfs is empty"):
            case.estimator().fit([], [])
    elif isinstance(case.predict_arg, np.ndarray):
        empty = np.zeros((0, 6, 1))
        with pytest.raises(InputError):
            case.estimator().fit(empty, np.zeros((0, 6)), case.fit_args[2])
    else:
        pytest.skip("a SeparableBatch cannot be built without nodes")


def test_check_set_params_after_fit_keeps_predict(case, fitted):
    """sklearn's check_is_fitted looks at fitted attributes only: a hyper-parameter set after
    fit waits for the next fit, and predict stays that of the fitted model."""
    estimator = pickle.loads(pickle.dumps(fitted))
    if isinstance(fitted, SectorMRFHead):
        changes = {"learner__n_lines": 7, "envelopes": "per_sector", "fit_intercept": False}
    else:  # n_lines / n_samples shape θ: predicting with the new value would misread it
        changes = {"n_lines" if "n_lines" in fitted.get_params() else "n_samples": 7}
    estimator.set_params(**changes)
    _same(estimator.predict(case.predict_arg), fitted.predict(case.predict_arg))


# -- the nested parameters of the sector head --------------------------------------------------
def test_nested_parameters_of_the_head():
    head = SectorMRFHead()
    assert head.get_params()["learner"] is None
    with pytest.raises(InputError, match="learner is None, not an estimator"):
        head.set_params(learner__C=10.0)
    learner = SectorMRFHead.default_learner(n_lines=3)
    head.set_params(learner=learner, learner__C=10.0)  # the new learner's C
    params = head.get_params(deep=True)
    assert params["learner"] is learner and learner.C == 10.0
    assert params["learner__C"] == 10.0 and params["learner__n_lines"] == 3
    assert params["learner__max_inner"] == 1000  # the head's default caps
    with pytest.raises(InputError, match="has no parameter 'Cee'"):
        head.set_params(learner__Cee=1.0)


def test_the_head_fits_a_copy_of_its_learner():
    features, labels, sectors = _panel()[0]
    learner = SectorMRFHead.default_learner(n_lines=3, C=10.0, random_state=0)
    head = SectorMRFHead(learner).fit(features, labels, sectors)
    assert head.learner_ is not learner and not hasattr(learner, "theta_")
    assert head.learner_.get_params() == learner.get_params()
    with pytest.raises(InputError, match="learner must be a SeparableLatentSSVM"):
        SectorMRFHead(LatentSSVM()).fit(features, labels, sectors)


def test_grid_predictions_are_images_and_others_flat():
    (train,), (y_train,) = _boards()[0]
    fitted = EnvelopeSSVM(n_samples=4).fit([train], [y_train])
    flat = type(train)(train.unary, cliques=train.cliques)  # the same MRF without grid_shape
    image, labels = fitted.predict([train, flat])
    assert image.shape == train.grid_shape == (16, 16) and labels.shape == (256,)
    np.testing.assert_array_equal(image.ravel(), labels)


def test_the_head_predicts_with_its_fitted_envelope_sharing():
    features, labels, sectors = _panel()[0]
    learner = SectorMRFHead.default_learner(n_lines=3, C=10.0, random_state=0)
    head = SectorMRFHead(learner, envelopes="per_sector").fit(features, labels, sectors)
    before = head.predict(features)
    np.testing.assert_array_equal(head.set_params(envelopes="shared").predict(features), before)
