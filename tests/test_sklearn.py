"""SWGMM against scikit-learn's estimator contract (``parametrize_with_checks``).

The checks that cannot apply to a density over (θ, ρ) are expected failures,
each with its reason (:func:`expected_failed_checks`); most feed data with
another number of features than 2, and :func:`test_declared_checks_pass_on_theta_rho`
runs them again on the same data cut to two columns, where they pass.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import warnings

import numpy as np
import pytest
import sklearn.utils.estimator_checks as estimator_checks
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import GridSearchCV, KFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer
from sklearn.utils.estimator_checks import check_estimator, parametrize_with_checks

from cliffmap import SWGMM
from conftest import flow

ESTIMATORS = [SWGMM(), SWGMM(method="paper")]

#: Why a check fails that feeds X with another number of columns than 2.
FEATURES = "feeds X with {} columns; SWGMM's X is exactly 2, (θ, ρ)"

#: The checks that fail for their data's number of columns only, and that number.
FEATURE_COUNT = {
    "check_fit_score_takes_y": 3,
    "check_dont_overwrite_parameters": 3,
    "check_n_features_in_after_fitting": 4,
    "check_positive_only_tag_during_fit": 4,
    "check_estimators_dtypes": 5,
    "check_sample_weights_list": 3,
    "check_all_zero_sample_weights_error": 20,
    "check_dtype_object": 10,
    "check_pipeline_consistency": 3,
    "check_estimators_nan_inf": 3,
    "check_estimators_pickle": 3,
    "check_f_contiguous_array_estimator": 3,
    "check_methods_sample_order_invariance": 3,
    "check_methods_subset_invariance": 3,
    "check_dict_unchanged": 3,
    "check_fit2d_predict1d": 3,
}

#: The checks that fail for another reason, with it.
NOT_FEATURES = {
    "check_fit_non_negative": (
        "fits [[-1, 1], [-1, 1]] expecting an error for the negative values, but those "
        "are orientations θ = -1 rad, valid; only speeds (column 1) must be >= 0"
    ),
}


def expected_failed_checks(estimator: SWGMM) -> dict[str, str]:
    """The checks that cannot apply to ``estimator``, each with its reason."""
    failing = {name: FEATURES.format(k) for name, k in FEATURE_COUNT.items()}
    failing |= NOT_FEATURES
    failing["check_sample_weight_equivalence_on_dense_data"] = FEATURES.format(30) + (
        "; and method='shrinkage' counts rows, not weights, to set its prior's strength, "
        "so a weight of 2 is not two rows"
        if estimator.method == "shrinkage"
        else ""
    )
    return failing


# the checks warn, when they are collected, that SWGMM does not inherit from
# sklearn.base.BaseEstimator (deliberately: importing it costs most of a second)
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", "Estimator SWGMM does not inherit", UserWarning)
    _checks = parametrize_with_checks(ESTIMATORS, expected_failed_checks=expected_failed_checks)


@_checks
def test_sklearn_check(estimator, check):
    check(estimator)


@pytest.mark.filterwarnings("ignore:Estimator SWGMM does not inherit:UserWarning")
@pytest.mark.parametrize("estimator", ESTIMATORS, ids=repr)
def test_declared_checks_pass_on_theta_rho(estimator, monkeypatch):
    """The checks declared for their feature count pass on their data cut to (θ, ρ).

    scikit-learn's checks pass their data through ``_enforce_estimator_tags_X``
    (which applies the ``positive_only`` tag); cutting its result to the first
    two columns leaves only the failures of :data:`NOT_FEATURES`, and the weight
    equivalence check, whose 30 columns do not pass through it
    (:func:`test_integer_weights_are_repetitions` checks that property).
    """
    enforce = estimator_checks._enforce_estimator_tags_X

    def cut(X):
        return X[:, :2] if np.ndim(X) == 2 else X

    def two_columns(*args, **kwargs):
        out = enforce(*args, **kwargs)  # X, or (X, X_test)
        return tuple(map(cut, out)) if isinstance(out, tuple) else cut(out)

    monkeypatch.setattr(estimator_checks, "_enforce_estimator_tags_X", two_columns)
    results = check_estimator(estimator, on_fail=None, on_skip=None)
    failed = {r["check_name"]: r["exception"] for r in results if r["status"] == "failed"}
    passed = {r["check_name"] for r in results if r["status"] == "passed"}
    assert set(failed) == {*NOT_FEATURES, "check_sample_weight_equivalence_on_dense_data"}, failed
    assert set(FEATURE_COUNT) <= passed


# ------------------------------------------------------------ behaviour
def two_flows(rng, n=150):
    """Two flows of ``n`` observations each, 30 tracks of 5 per flow."""
    X = np.vstack([flow(rng, n, 0.5, 1.0), flow(rng, n, 3.5, 0.6, 0.3, 0.15)])
    return X, np.repeat(np.arange(2 * n // 5), 5)


@pytest.mark.parametrize(
    "grid", [{"prior_scale": [0.5, 2.0, 8.0]}, {"method": ["shrinkage", "paper"]}], ids=str
)
def test_grid_search_picks_the_best_held_out_score(rng, grid):
    X, _ = two_flows(rng)
    cv = KFold(3, shuffle=True, random_state=0)
    search = GridSearchCV(SWGMM(), grid, cv=cv).fit(X)
    ((name, values),) = grid.items()
    held_out = [
        np.mean([SWGMM(**{name: v}).fit(X[train]).score(X[test]) for train, test in cv.split(X)])
        for v in values
    ]
    np.testing.assert_allclose(search.cv_results_["mean_test_score"], held_out)
    assert np.ptp(held_out) > 0  # the candidates differ, so the choice means something
    assert search.best_params_ == {name: values[int(np.argmax(held_out))]}
    best = SWGMM(**search.best_params_).fit(X)
    assert search.best_estimator_.get_params() == best.get_params()
    assert search.score(X) == pytest.approx(best.score(X))
    assert search.best_estimator_.n_flows_ == 2


def test_pipeline(rng):
    X, _ = two_flows(rng)
    pipe = make_pipeline(SWGMM(method="paper")).fit(X)
    model = SWGMM(method="paper").fit(X)
    assert pipe.score(X) == pytest.approx(model.score(X))
    np.testing.assert_allclose(pipe.score_samples(X), model.score_samples(X))
    np.testing.assert_array_equal(pipe.predict(X), model.predict(X))

    # from velocity components to (θ, ρ) inside the pipeline
    def polar(V):
        return np.column_stack([np.arctan2(V[:, 1], V[:, 0]), np.hypot(V[:, 0], V[:, 1])])

    V = np.column_stack([X[:, 1] * np.cos(X[:, 0]), X[:, 1] * np.sin(X[:, 0])])
    pipe = make_pipeline(FunctionTransformer(polar), SWGMM(method="paper")).fit(V)
    assert pipe.score(V) == pytest.approx(model.score(X), abs=1e-9)


def test_clone_keeps_parameters_not_the_fit(rng):
    X, groups = two_flows(rng)
    model = SWGMM(bandwidth=(0.3, 0.1), prior_strength=2.0, max_iter=50, random_state=7).fit(
        X, groups=groups
    )
    copy = clone(model)
    assert copy.get_params() == model.get_params()
    assert repr(copy) == repr(model)
    assert not hasattr(copy, "weights_")
    assert not hasattr(copy, "n_features_in_")
    with pytest.raises(NotFittedError, match="not fitted"):  # scikit-learn's class
        copy.score(X)
    copy.fit(X, groups=groups)
    np.testing.assert_array_equal(copy.means_, model.means_)


def test_not_fitted_error_is_scikit_learns_and_pickles():
    with pytest.raises(NotFittedError) as caught:
        SWGMM().predict(np.zeros((3, 2)))
    again = pickle.loads(pickle.dumps(caught.value))
    assert type(again) is type(caught.value)
    assert isinstance(again, NotFittedError)


@pytest.mark.slow
def test_import_does_not_load_scikit_learn():
    code = (
        "import sys, numpy as np\n"
        "from cliffmap import SWGMM\n"
        "from cliffmap.fit.estimator import NotFittedError\n"
        "X = np.column_stack([np.linspace(0, 1, 50), np.linspace(0.5, 1.5, 50)])\n"
        "model = SWGMM(method='paper').fit(X)\n"
        "try:\n"
        "    SWGMM().score(X)\n"
        "except NotFittedError as e:\n"
        "    assert type(e) is NotFittedError\n"
        "assert 'sklearn' not in sys.modules, 'sklearn imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_integer_weights_are_repetitions(rng):
    """``method='paper'``: a weight of k is k copies of the row; 0 drops it."""
    X = np.column_stack([rng.uniform(0, 6, 40), rng.uniform(0, 2, 40)])
    sw = rng.integers(0, 5, 40)
    order = rng.permutation(40)
    repeated = SWGMM(method="paper").fit(X.repeat(sw, axis=0))
    weighted = SWGMM(method="paper").fit(X[order], sample_weight=list(sw[order]))
    assert weighted.n_components_ == repeated.n_components_
    np.testing.assert_allclose(weighted.score_samples(X), repeated.score_samples(X))
    np.testing.assert_allclose(weighted.predict_proba(X), repeated.predict_proba(X), atol=1e-9)


@pytest.mark.parametrize(
    ("X", "error", "message"),
    [
        (np.zeros(4), ValueError, "Reshape your data"),
        (np.zeros((0, 2)), ValueError, "0 sample"),
        (np.zeros((1, 2)), ValueError, "at least 2 observation"),
        (np.zeros((4, 1)), ValueError, r"1 feature\(s\) \(shape=\(4, 1\)\) while a minimum of 2"),
        (np.zeros((4, 3)), ValueError, r"3 feature\(s\)"),
        (np.ones((4, 2)) + 1j, ValueError, "Complex data not supported"),
        (np.array([[0.0, 1.0], [np.inf, 1.0]]), ValueError, "NaN or infinite"),
        (np.array([[0.0, 1.0], [0.0, -1.0]]), ValueError, "Negative values in data"),
        (np.array([[0.0, {}], [0.0, 1.0]], dtype=object), TypeError, "number"),
    ],
    ids=["1-D", "0 rows", "1 row", "1 column", "3 columns", "complex", "inf", "negative", "dict"],
)
def test_fit_refuses(X, error, message):
    with pytest.raises(error, match=message):
        SWGMM().fit(X)


def test_fit_refuses_sparse_and_bad_weights():
    scipy_sparse = pytest.importorskip("scipy.sparse")
    X = np.column_stack([np.linspace(0, 1, 10), np.linspace(0.5, 1.5, 10)])
    with pytest.raises(TypeError, match="sparse"):
        SWGMM().fit(scipy_sparse.csr_array(X))
    with pytest.raises(ValueError, match="non-zero weight"):
        SWGMM().fit(X, sample_weight=np.zeros(10))
    with pytest.raises(ValueError, match="non-negative"):
        SWGMM().fit(X, sample_weight=-np.ones(10))
    with pytest.raises(ValueError, match=r"shape \(10,\)"):
        SWGMM().fit(X, sample_weight=np.ones(11))
    with pytest.raises(ValueError, match="2 observations of positive weight"):
        SWGMM().fit(X, sample_weight=np.eye(10)[0])


def test_methods_check_the_fitted_features(rng):
    X, _ = two_flows(rng)
    model = SWGMM(method="paper").fit(X)
    for method in (model.score_samples, model.score, model.predict, model.predict_proba):
        with pytest.raises(ValueError, match="X has 3 features, but SWGMM is expecting 2"):
            method(np.zeros((5, 3)))
        with pytest.raises(ValueError, match="Reshape your data"):
            method(X[0])
    assert model.score_samples(X[:0]).shape == (0,)
    assert model.predict_proba(X[:0]).shape == (0, model.n_components_)
    with pytest.raises(ValueError, match="0 sample"):
        model.score(X[:0])
    assert model.score(X.astype(np.float32)) == pytest.approx(model.score(X), rel=1e-5)
