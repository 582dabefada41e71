"""Properties of the maths that must hold for any parameters (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from cliffmap import SWGMM, swgmm

TWO_PI = 2 * np.pi

angles = st.floats(0, TWO_PI, exclude_max=True)
sigmas = st.floats(0.05, 8.0)
correlations = st.floats(-0.9, 0.9)


@st.composite
def components(draw):
    s_theta, s_rho, r = draw(sigmas), draw(st.floats(0.05, 0.5)), draw(correlations)
    cov = np.array([[s_theta**2, r * s_theta * s_rho], [r * s_theta * s_rho, s_rho**2]])
    return np.array([draw(angles), draw(st.floats(0.2, 2.0))]), cov


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(components())
def test_density_is_positive_and_integrates_to_one(component):
    mean, cov = component
    theta = np.linspace(0, TWO_PI, 361)
    s_rho = np.sqrt(cov[1, 1])
    rho = np.linspace(max(0.0, mean[1] - 9 * s_rho), mean[1] + 9 * s_rho, 361)
    tt, rr = np.meshgrid(theta, rho, indexing="ij")
    density = swgmm.pdf(np.column_stack([tt.ravel(), rr.ravel()]), [1.0], [mean], [cov])
    assert np.all(density >= 0)
    total = integrate.simpson(integrate.simpson(density.reshape(tt.shape), x=rho), x=theta)
    assert abs(total - 1.0) < 2e-3


@settings(max_examples=25, deadline=None)
@given(components(), st.integers(-3, 3), st.floats(0, TWO_PI))
def test_density_is_periodic_in_theta(component, turns, theta):
    mean, cov = component
    a = swgmm.logpdf([[theta, mean[1]]], [1.0], [mean], [cov])
    b = swgmm.logpdf([[theta + TWO_PI * turns, mean[1]]], [1.0], [mean], [cov])
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000), st.integers(-2, 2))
def test_fit_ignores_whole_turns_of_theta(seed, turns):
    """Fitting θ and θ + 2πk gives the same model (the estimator wraps its input)."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.normal(0.2, 0.3, 300), rng.normal(1.0, 0.15, 300)])
    shifted = X + np.array([TWO_PI * turns, 0.0])
    a, b = SWGMM().fit(X), SWGMM().fit(shifted)
    np.testing.assert_allclose(a.weights_, b.weights_, atol=1e-9)
    np.testing.assert_allclose(a.means_, b.means_, atol=1e-9)
    np.testing.assert_allclose(a.covariances_, b.covariances_, atol=1e-9)


@pytest.mark.slow
@settings(max_examples=8, deadline=None)
@given(components(), st.integers(0, 10_000))
def test_sampling_then_refitting_recovers_a_concentrated_component(component, seed):
    mean, cov = component
    cov = cov.copy()
    cov[0, 0] = min(cov[0, 0], 0.25)  # concentrated enough to be one flow
    # EM fits the normal, not its truncation: recovery holds where ρ < 0 has no mass
    cov[1, 1] = min(cov[1, 1], (mean[1] / 3.5) ** 2)
    limit = 0.8 * np.sqrt(cov[0, 0] * cov[1, 1])
    cov[0, 1] = cov[1, 0] = np.clip(cov[0, 1], -limit, limit)
    cov[0, 1] = cov[1, 0] = np.clip(
        cov[0, 1], -0.8 * np.sqrt(cov[0, 0] * cov[1, 1]), 0.8 * np.sqrt(cov[0, 0] * cov[1, 1])
    )
    X, _ = swgmm.sample(4000, [1.0], [mean], [cov], random_state=seed)
    model = SWGMM().fit(X)
    flows = model.weights_[: model.n_flows_]  # the background is last
    main = int(np.argmax(flows))
    assert flows[main] > 0.9 * flows.sum()
    d_theta = (model.means_[main, 0] - mean[0] + np.pi) % TWO_PI - np.pi
    assert abs(d_theta) < 4 * np.sqrt(cov[0, 0] / 4000) + 0.01
    assert abs(model.means_[main, 1] - mean[1]) < 4 * np.sqrt(cov[1, 1] / 4000) + 0.01
