"""Fitting one location: mean shift, EM, the SWGMM estimator, the paper's toy examples."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone

from cliffmap import SWGMM
from cliffmap.circular import angle_difference
from cliffmap.errors import ConvergenceWarning
from cliffmap.fit.estimator import NotFittedError
from cliffmap.fit.selection import merge_groups
from cliffmap.swgmm import undirected
from conftest import TWO_PI, flow
from oracles import expectation_maximisation, mean_shift, ridgeline_unimodal, silverman_bandwidth
from reference import em_probability_space, mean_shift_per_point, modes_of


def _sorted_means(model):
    """The flows' means (the background left out), by θ."""
    flows = model.means_[: model.n_flows_]
    return flows[np.argsort(flows[:, 0])]


# --------------------------------------------------------------- toy examples
def test_two_crossing_flows_give_two_modes_in_the_right_directions(rng):
    """Paper Fig. 3: same speed, orthogonal directions."""
    X = np.vstack([flow(rng, 400, np.pi / 4, 1.0), flow(rng, 400, 3 * np.pi / 4, 1.0)])
    model = SWGMM().fit(X)
    assert model.n_flows_ == 2
    assert undirected(model.covariances_).tolist() == [False, False, True, True]  # + background
    means = _sorted_means(model)
    np.testing.assert_allclose(means[:, 0], [np.pi / 4, 3 * np.pi / 4], atol=0.03)
    np.testing.assert_allclose(means[:, 1], [1.0, 1.0], atol=0.03)
    np.testing.assert_allclose(model.weights_, [0.43, 0.43, 0.07, 0.07], atol=0.05)


def test_two_speeds_along_one_line_give_two_modes_at_the_right_speeds(rng):
    """Paper Fig. 4: same direction, walking and running."""
    X = np.vstack(
        [flow(rng, 400, 1.0, 0.6, sd_speed=0.08), flow(rng, 400, 1.0, 1.8, sd_speed=0.08)]
    )
    model = SWGMM().fit(X)
    assert model.n_flows_ == 2
    speeds = np.sort(model.means_[:2, 1])
    np.testing.assert_allclose(speeds, [0.6, 1.8], atol=0.03)
    np.testing.assert_allclose(model.means_[:2, 0], [1.0, 1.0], atol=0.03)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_flow_straddling_the_cut_gives_one_mode(seed):
    X = flow(np.random.default_rng(seed), 1000, 0.0, 1.0, sd_theta=0.2)
    assert (X[:, 0] < 1).mean() > 0.4
    assert (X[:, 0] > 5).mean() > 0.4
    model = SWGMM().fit(X)
    assert model.n_flows_ == 1
    assert abs(angle_difference(model.means_[0, 0], 0.0)) < 0.03
    assert model.covariances_[0, 0, 0] == pytest.approx(0.04, rel=0.15)


@pytest.mark.parametrize("c", [0.7, np.pi, 5.9])
def test_rotating_every_angle_rotates_every_mean(rng, c):
    X = np.vstack([flow(rng, 300, 0.2, 1.0), flow(rng, 300, 2.5, 0.7), flow(rng, 200, 4.4, 1.4)])
    a = SWGMM().fit(X)
    rotated = X.copy()
    rotated[:, 0] = (rotated[:, 0] + c) % TWO_PI
    b = SWGMM().fit(rotated)
    assert a.n_flows_ == b.n_flows_ == 3
    order_a, order_b = np.argsort(a.weights_[:3]), np.argsort(b.weights_[:3])
    np.testing.assert_allclose(
        angle_difference(b.means_[order_b, 0], a.means_[order_a, 0] + c), 0.0, atol=1e-3
    )
    np.testing.assert_allclose(b.means_[order_b, 1], a.means_[order_a, 1], atol=1e-3)
    np.testing.assert_allclose(b.covariances_[order_b], a.covariances_[order_a], atol=1e-3)


def test_known_mixture_is_recovered(rng):
    """Correlated components, one across the cut: weights, means, covariances."""
    true_w = np.array([0.6, 0.4])
    true_mu = np.array([[6.1, 1.2], [2.0, 0.5]])
    true_cov = np.array([[[0.09, 0.02], [0.02, 0.04]], [[0.04, -0.01], [-0.01, 0.01]]])
    from cliffmap import swgmm

    X, _ = swgmm.sample(6000, true_w, true_mu, true_cov, random_state=3)
    model = SWGMM(background=0.0).fit(X)
    assert model.n_components_ == 2
    np.testing.assert_allclose(model.weights_, true_w, atol=0.02)
    np.testing.assert_allclose(angle_difference(model.means_[:, 0], true_mu[:, 0]), 0, atol=0.02)
    np.testing.assert_allclose(model.means_[:, 1], true_mu[:, 1], atol=0.02)
    np.testing.assert_allclose(model.covariances_, true_cov, atol=0.01)


# ------------------------------------------------------------------------ EM
def test_em_log_likelihood_never_decreases(rng):
    X = np.vstack([flow(rng, 300, 0.1, 1.0, 0.4, 0.2), flow(rng, 300, 5.8, 1.3, 0.3, 0.2)])
    start_w = np.array([0.5, 0.5])
    start_mu = np.array([[1.0, 0.8], [5.0, 1.5]])
    start_cov = np.array([np.diag([0.5, 0.1])] * 2)
    result = expectation_maximisation(
        X[:, 0], X[:, 1], start_w, start_mu, start_cov, tol=1e-10, max_iter=300, min_weight=0
    )
    history = np.asarray(result.history)
    assert not result.removals
    assert len(history) > 10
    assert np.all(np.diff(history) >= -1e-10)
    assert history[-1] > history[0] + 0.1


def test_em_matches_probability_space_reference(rng):
    X = np.vstack([flow(rng, 200, 0.3, 1.0, 0.3, 0.2), flow(rng, 200, 3.0, 0.6, 0.4, 0.1)])
    w0, mu0, cov0 = (
        np.array([0.5, 0.5]),
        np.array([[0.5, 0.9], [2.5, 0.7]]),
        np.array([np.diag([0.2, 0.05])] * 2),
    )
    ours = expectation_maximisation(
        X[:, 0], X[:, 1], w0, mu0, cov0, max_iter=30, tol=0, reg_covar=0, min_weight=0
    )
    w, mu, cov = em_probability_space(X, w0, mu0, cov0, n_iter=30)
    np.testing.assert_allclose(ours.weights, w, atol=1e-8)
    np.testing.assert_allclose(ours.means, mu, atol=1e-8)
    np.testing.assert_allclose(ours.covariances, cov, atol=1e-8)


def test_em_does_not_underflow_far_from_a_component(rng):
    """A point 60σ from every component has responsibility 0 in probability space."""
    X = np.vstack([flow(rng, 200, 1.0, 1.0, 0.05, 0.02), [[1.0, 3.0]]])
    result = expectation_maximisation(
        X[:, 0],
        X[:, 1],
        np.array([1.0]),
        np.array([[1.0, 1.0]]),
        np.array([np.diag([0.0025, 4e-4])]),
    )
    assert np.isfinite(result.log_likelihood)
    assert np.all(np.isfinite(result.covariances))


def test_collapsing_component_is_removed(rng):
    X = np.vstack([flow(rng, 300, 1.0, 1.0), [[4.0, 0.5], [4.0, 0.5]]])
    result = expectation_maximisation(
        X[:, 0],
        X[:, 1],
        np.array([0.9, 0.1]),
        np.array([[1.0, 1.0], [4.0, 0.5]]),
        np.array([np.diag([0.02, 0.01]), np.diag([0.01, 0.01])]),
    )
    assert result.weights.size == 1
    assert result.removals


# ---------------------------------------------------------------- mean shift
def test_silverman_bandwidth_uses_the_standard_deviation(rng):
    X = flow(rng, 5000, 2.0, 1.0, sd_theta=0.3, sd_speed=0.2)
    h = silverman_bandwidth(X[:, 0], X[:, 1])
    factor = (4 / (3 * 5000)) ** 0.2
    np.testing.assert_allclose(h, [0.3 * factor, 0.2 * factor], rtol=0.05)


@pytest.mark.slow
def test_binned_mean_shift_agrees_with_per_point_reference(rng):
    X = np.vstack(
        [
            flow(rng, 150, 0.1, 1.0, 0.25, 0.15),
            flow(rng, 120, 2.2, 0.5, 0.3, 0.1),
            flow(rng, 90, 4.5, 1.5, 0.2, 0.2),
        ]
    )
    h = silverman_bandwidth(X[:, 0], X[:, 1])
    fast = mean_shift(X[:, 0], X[:, 1], h)
    exact_positions = mean_shift_per_point(X[:, 0], X[:, 1], h, windings=3)
    exact = modes_of(exact_positions, h)
    assert len(fast.modes) == len(exact) == 3
    for mode in exact:
        d = np.hypot(
            angle_difference(fast.modes[:, 0], mode[0]) / h[0], (fast.modes[:, 1] - mode[1]) / h[1]
        )
        assert d.min() < 0.05  # within 5 % of a bandwidth
    # every observation climbs to the mode the exact version takes it to
    climbed = fast.modes[fast.labels]
    agree = (
        np.hypot(
            angle_difference(climbed[:, 0], exact_positions[:, 0]) / h[0],
            (climbed[:, 1] - exact_positions[:, 1]) / h[1],
        )
        < 0.5
    )
    assert agree.mean() > 0.98


def test_mean_shift_wraps_its_kernel(rng):
    X = flow(rng, 500, 0.0, 1.0, sd_theta=0.1)
    result = mean_shift(X[:, 0], X[:, 1])
    main = result.modes[0]
    assert abs(angle_difference(main[0], 0.0)) < 0.03


# --------------------------------------------------------- merging, selection
def test_ridgeline_unimodality():
    covs = np.array([np.diag([0.04, 0.01])] * 2)
    close = np.array([[1.0, 1.0], [1.1, 1.0]])
    far = np.array([[1.0, 1.0], [2.0, 1.0]])
    w = np.array([0.5, 0.5])
    assert ridgeline_unimodal(w, close, covs, 0, 1)
    assert not ridgeline_unimodal(w, far, covs, 0, 1)
    across = np.array([[6.25, 1.0], [0.05, 1.0]])  # 0.08 rad apart across the cut
    assert ridgeline_unimodal(w, across, covs, 0, 1)


def test_merge_matches_moments_across_the_cut():
    w = np.array([0.25, 0.75])
    mu = np.array([[TWO_PI - 0.1, 1.0], [0.1, 2.0]])
    cov = np.array([np.eye(2) * 0.01] * 2)
    mw, mmu, mcov = merge_groups(w, mu, cov, [[0, 1]])
    assert mw[0] == pytest.approx(1.0)
    np.testing.assert_allclose(mmu[0], [0.05, 1.75])
    np.testing.assert_allclose(mcov[0], [[0.01 + 0.0075, 0.0375], [0.0375, 0.01 + 0.1875]])


@pytest.mark.parametrize("method", ["shrinkage", "paper"])
def test_both_methods_find_two_separate_flows(rng, method):
    X = np.vstack([flow(rng, 500, 1.0, 1.0, 0.35, 0.25), flow(rng, 300, 4.0, 0.8)])
    model = SWGMM(method=method).fit(X)
    big = model.means_[model.weights_ > 0.1]
    assert len(big) == 2
    np.testing.assert_allclose(np.sort(big[:, 0]), [1.0, 4.0], atol=0.1)


def test_the_prior_widens_flows_seen_by_few_people_and_leaves_busy_ones_precise(rng):
    """Eighty people on two tight flows: a weak prior; six who each stray: a strong one."""
    tight = np.vstack([flow(rng, 200, 2.0, 1.2, 0.05, 0.03), flow(rng, 200, 5.0, 1.2, 0.05, 0.03)])
    model = SWGMM().fit(tight, groups=np.repeat(np.arange(80), 5))
    # n = 400 effective observations (5 per track, under 3 per track × 80): (15/400)^3
    # is below the floor of one pseudo-observation in all, ν = 1/400
    assert model.prior_strength_ == pytest.approx(1 / 400)
    assert model.n_flows_ == 2
    assert np.sqrt(model.covariances_[:2, 0, 0]).max() < 0.1  # 0.05 each, 3 rad apart
    centres = rng.normal(2.0, 0.4, 6)
    scattered = np.vstack([flow(rng, 60, c, 1.2, 0.03, 0.03) for c in centres])
    groups = np.repeat(np.arange(6), 60)
    model = SWGMM().fit(scattered, groups=groups)
    # every 20th is effective (3 per track): n = 18; EM sees every 6th (10 per track): 60
    assert model.prior_strength_ == pytest.approx((15 / 18) ** 3 * 60 / 18)
    assert np.sqrt(model.covariances_[0, 0, 0]) > 0.15  # the people's spread (0.4), not one's
    unshrunk = SWGMM(prior_strength=0.0).fit(scattered, groups=groups)
    # without the prior the flows are narrower (most seeds merge the six into one flow either
    # way; a person's own 0.03 survives in 3 of 20)
    narrowest = np.sqrt(unshrunk.covariances_[: unshrunk.n_flows_, 0, 0]).min()
    assert narrowest < np.sqrt(model.covariances_[: model.n_flows_, 0, 0]).min()


def test_a_flow_with_stragglers_predicts_new_people_as_well_as_the_truth(rng):
    """Nine in ten walk the flow, one in ten strays widely: the tails are kept."""
    from cliffmap import swgmm

    w, mu = np.array([0.9, 0.1]), np.array([[1.0, 1.2], [1.0, 1.2]])
    cov = np.array([np.diag([0.1**2, 0.05**2]), np.diag([0.6**2, 0.3**2])])
    X, _ = swgmm.sample(4000, w, mu, cov, random_state=1)
    new, _ = swgmm.sample(4000, w, mu, cov, random_state=2)
    truth = swgmm.logpdf(new, w, mu, cov).mean()
    groups = np.repeat(np.arange(400), 10)
    flows = SWGMM(background=0.0).fit(X, groups=groups).score(new)
    ours = SWGMM().fit(X, groups=groups).score(new)
    paper = SWGMM(method="paper").fit(X).score(new)
    assert truth - 0.02 < flows < truth + 0.02
    # the background costs at most log(1 / (1 - 0.14)) where the flows are the truth
    assert truth + np.log(1 - SWGMM().background) - 0.02 < ours < flows
    assert flows > paper + 0.05


# --------------------------------------------------------- estimator contract
def test_sklearn_contract(rng):
    X = flow(rng, 200, 1.0, 1.0)
    model = SWGMM(tol=1e-4, random_state=3)
    assert model.get_params()["tol"] == 1e-4
    assert model._estimator_type == "density_estimator"
    copy = clone(model)
    assert copy.get_params() == model.get_params()
    assert model.fit(X) is model
    assert model.score(X) == pytest.approx(model.score_samples(X).mean())
    samples, labels = model.sample(50)
    again, _ = model.sample(50)
    assert samples.shape == (50, 2)
    assert labels.shape == (50,)
    np.testing.assert_array_equal(samples, again)  # random_state makes sampling repeatable
    # the truncated density is above EM's, less the background's share log(1 / (1 - 0.14))
    assert model.score(X) >= model.lower_bound_ + np.log(1 - model.background) - 1e-3
    assert model.n_features_in_ == 2
    proba = model.predict_proba(X)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    np.testing.assert_array_equal(model.predict(X), proba.argmax(axis=1))
    assert model.aic(X) < model.bic(X)  # 2p < p log n for n = 200


def test_parameters_without_scikit_learn_base():
    model = SWGMM(tol=1e-2, method="paper")
    assert repr(model) == "SWGMM(method='paper', tol=0.01)"
    assert model.set_params(max_iter=7) is model
    assert model.get_params()["max_iter"] == 7
    assert clone(model).get_params() == model.get_params()
    with pytest.raises(ValueError, match="no parameter bogus"):
        model.set_params(bogus=1)
    with pytest.raises(NotFittedError, match="not fitted"):
        model.score_samples(np.zeros((3, 2)))
    with pytest.raises(AttributeError):  # what hasattr-style checks rely on
        model.sample(3)


def test_fit_refuses_bad_input():
    with pytest.raises(ValueError, match="shape"):
        SWGMM().fit(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="NaN"):
        SWGMM().fit(np.array([[0.0, 1.0], [np.nan, 1.0]]))
    with pytest.raises(ValueError, match="at least 2"):
        SWGMM().fit(np.array([[0.0, 1.0]]))
    with pytest.raises(ValueError, match="negative"):
        SWGMM().fit(np.array([[0.0, 1.0], [0.1, -1.1], [0.2, 0.9]]))


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"method": "magic"}, "method"),
        ({"max_iter": -5}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"bandwidth": (0, 0.1)}, "bandwidth"),
        ({"bandwidth": (0.1,)}, "bandwidth"),
        ({"reg_covar": -1}, "reg_covar"),
        ({"min_weight": 2}, "min_weight"),
        ({"tol": float("nan")}, "tol"),
        ({"prior_strength": -1.0}, "prior_strength"),
        ({"prior_strength": "big"}, "prior_strength"),
        ({"prior_scale": 0.0}, "prior_scale"),
    ],
)
def test_bad_parameters_are_refused_before_any_work(params, message, monkeypatch):
    import cliffmap.fit.estimator as estimator

    def no_work(*args, **kwargs):
        raise AssertionError("fitted with bad parameters")

    monkeypatch.setattr(estimator, "fit_many", no_work)
    with pytest.raises(ValueError, match=message):
        SWGMM(**params).fit(np.array([[0.0, 1.0], [0.1, 1.1], [0.2, 0.9]]))


def test_an_unconverged_fit_warns(rng):
    X = np.vstack([flow(rng, 300, 1.0, 1.0, 0.4, 0.3), flow(rng, 300, 2.0, 1.4, 0.4, 0.3)])
    with pytest.warns(ConvergenceWarning, match="max_iter=1"):
        SWGMM(max_iter=1, tol=0.0).fit(X)


@pytest.mark.parametrize("n", [2, 3, 5, 10, 11])
@pytest.mark.parametrize("tracks", ["one", "each", "none", "two"])
def test_tiny_samples_fit_whatever_their_tracks(rng, n, tracks):
    groups = {
        "one": np.zeros(n),
        "each": np.arange(n),
        "none": None,
        "two": np.repeat([0, 1], [n - 1, 1]),
    }[tracks]
    model = SWGMM().fit(flow(rng, n, 1.0, 1.0), groups=groups)
    assert np.all(np.isfinite(model.covariances_))
    assert np.all(np.linalg.eigvalsh(model.covariances_) > 0)


def test_identical_observations_give_one_finite_component():
    X = np.tile([[1.0, 0.8]], (50, 1))
    model = SWGMM().fit(X)
    assert model.n_flows_ == 1
    np.testing.assert_allclose(model.means_[0], [1.0, 0.8])
    assert np.all(np.isfinite(model.covariances_))
    assert np.linalg.det(model.covariances_[0]) > 0
