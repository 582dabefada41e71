"""The semi-wrapped normal mixture: density, normalisation, windings, sampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, stats

from cliffmap import swgmm
from reference import swgmm_pdf_loop

TWO_PI = 2 * np.pi


def _mixture():
    weights = np.array([0.5, 0.3, 0.2])
    means = np.array([[0.1, 1.0], [3.0, 0.6], [6.1, 1.4]])
    covs = np.array(
        [[[0.2, 0.03], [0.03, 0.05]], [[1.5, -0.1], [-0.1, 0.08]], [[0.05, 0.0], [0.0, 0.02]]]
    )
    return weights, means, covs


def test_pdf_matches_definition():
    weights, means, covs = _mixture()
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-7, 13, 200), rng.uniform(-0.5, 2.5, 200)])
    np.testing.assert_allclose(
        swgmm.pdf(X, weights, means, covs),
        swgmm_pdf_loop(X, weights, means, covs),
        rtol=1e-10,
        atol=1e-15,
    )


def test_pdf_is_periodic_in_theta():
    weights, means, covs = _mixture()
    X = np.array([[0.3, 1.0], [5.0, 0.7], [3.1, 1.2]])
    shifted = X + np.array([TWO_PI * 3, 0.0])
    np.testing.assert_allclose(
        swgmm.logpdf(X, weights, means, covs), swgmm.logpdf(shifted, weights, means, covs)
    )


@pytest.mark.parametrize("mean_speed", [1.0, 0.1, -0.2])
# the narrow and the very wide components need the finest quadrature (seconds each)
@pytest.mark.parametrize(
    "sigma_theta",
    [pytest.param(0.05, marks=pytest.mark.slow), pytest.param(0.5, marks=pytest.mark.slow),
     2.0, 6.0, pytest.param(15.0, marks=pytest.mark.slow)],
)  # fmt: skip
def test_pdf_integrates_to_one_over_the_observation_space(sigma_theta, mean_speed):
    """θ ∈ [0, 2π), ρ ≥ 0: also for a component with much of its normal below ρ = 0."""
    cov = np.array([[sigma_theta**2, 0.3 * sigma_theta * 0.2], [0.3 * sigma_theta * 0.2, 0.04]])
    mean = np.array([[6.0, mean_speed]])

    def density(rho, theta):
        return swgmm.pdf([[theta, rho]], [1.0], mean, [cov])[0]

    total, _ = integrate.dblquad(density, 0, TWO_PI, 0.0, mean_speed + 2.0, epsabs=1e-11)
    # the speeds up to μ + 10σ hold all but 1e-23 of the mass
    assert total == pytest.approx(1.0, abs=1e-7)
    assert swgmm.pdf([[1.0, -1e-9]], [1.0], mean, [cov])[0] == 0.0


def test_speed_mass_is_the_normal_mass_above_zero():
    means = np.array([[0.0, 1.0], [0.0, 0.0], [0.0, -0.3]])
    covs = np.array([np.diag([0.1, 0.04])] * 3)
    np.testing.assert_allclose(
        np.exp(swgmm.log_speed_mass(means, covs)), stats.norm.sf(0, means[:, 1], 0.2)
    )


def test_winding_range_grows_with_sigma_theta():
    w = swgmm.winding_range([0.01, 0.4, 1.0, 3.0, 10.0])
    assert list(w) == sorted(w)
    assert w[0] == 0
    assert w[-1] > w[2]
    # the mass left out by the chosen range is below the tolerance
    for sigma, k in zip([0.4, 1.0, 3.0, 10.0], w[1:], strict=True):
        assert 2 * stats.norm.sf((2 * k + 1) * np.pi / sigma) < 1e-12


def test_one_winding_is_not_enough_for_diffuse_components():
    """A hard-coded W = 1 (the reference code's default) loses mass at σθ = 6."""
    cov = np.diag([36.0, 0.04])
    theta = np.linspace(0, TWO_PI, 2001)
    X = np.column_stack([theta, np.ones_like(theta)])
    full = swgmm.pdf(X, [1.0], [[1.0, 1.0]], [cov])
    w1 = swgmm_pdf_loop(X, [1.0], [[1.0, 1.0]], [cov], windings=1)
    marginal_full = integrate.trapezoid(full, theta)
    marginal_w1 = integrate.trapezoid(w1, theta)
    assert marginal_full == pytest.approx(stats.norm.pdf(0, scale=0.2), rel=1e-6)
    assert marginal_w1 < 0.9 * marginal_full  # 14 % of the mass lost


@pytest.mark.slow
def test_samples_match_the_pdf():
    """Goodness of fit: the pdf of the samples' θ and ρ marginals (KS tests)."""
    weights, means, covs = _mixture()
    X, labels = swgmm.sample(20000, weights, means, covs, random_state=7)
    assert X[:, 0].min() >= 0
    assert X[:, 0].max() < TWO_PI
    np.testing.assert_allclose(np.bincount(labels) / len(labels), weights, atol=0.015)

    # θ marginal: the CDF by integrating the density over ρ and θ on a fine grid
    theta = np.linspace(0, TWO_PI, 721)
    rho = np.linspace(0.0, 3.5, 701)
    tt, rr = np.meshgrid(theta, rho, indexing="ij")
    dens = swgmm.pdf(np.column_stack([tt.ravel(), rr.ravel()]), weights, means, covs)
    dens = dens.reshape(tt.shape)
    marginal = integrate.trapezoid(dens, rho, axis=1)
    cdf = integrate.cumulative_trapezoid(marginal, theta, initial=0)
    assert cdf[-1] == pytest.approx(1.0, abs=1e-4)
    ks = stats.kstest(X[:, 0], lambda t: np.interp(t, theta, cdf / cdf[-1]))
    assert ks.pvalue > 0.01

    # ρ marginal is a mixture of normals truncated to ρ ≥ 0
    assert X[:, 1].min() >= 0

    def rho_cdf(r):
        return sum(
            w * stats.truncnorm.cdf(r, -m[1] / np.sqrt(c[1, 1]), np.inf, m[1], np.sqrt(c[1, 1]))
            for w, m, c in zip(weights, means, covs, strict=True)
        )

    assert stats.kstest(X[:, 1], rho_cdf).pvalue > 0.01


def test_mismatched_parameters_are_refused():
    with pytest.raises(ValueError, match="number of components"):
        swgmm.logpdf([[0, 1]], [0.5, 0.5], [[0, 1]], [np.eye(2)])


def test_samples_match_the_joint_pdf_chi_square():
    """2-D goodness of fit: counts in (θ, ρ) cells against the pdf integrated over them.

    The marginal tests cannot see the θ–ρ correlation; this one can.
    """
    weights, means, covs = _mixture()
    X, _ = swgmm.sample(40000, weights, means, covs, random_state=11)
    t_edges = np.linspace(0, TWO_PI, 13)
    r_edges = np.linspace(0.0, 2.2, 12)
    counts, _, _ = np.histogram2d(X[:, 0], X[:, 1], bins=[t_edges, r_edges])
    # expected mass per cell by a 10 x 10 midpoint rule inside each cell
    sub_t = t_edges[:-1, None] + (np.arange(10) + 0.5)[None, :] * np.diff(t_edges)[:, None] / 10
    sub_r = r_edges[:-1, None] + (np.arange(10) + 0.5)[None, :] * np.diff(r_edges)[:, None] / 10
    tt, rr = np.meshgrid(sub_t.ravel(), sub_r.ravel(), indexing="ij")
    dens = swgmm.pdf(np.column_stack([tt.ravel(), rr.ravel()]), weights, means, covs)
    cell_area = np.diff(t_edges)[0] / 10 * np.diff(r_edges)[0] / 10
    mass = dens.reshape(12, 10, 11, 10).sum(axis=(1, 3)) * cell_area
    expected = mass * len(X)
    keep = expected > 20
    assert keep.sum() > 40
    chi2 = np.sum((counts[keep] - expected[keep]) ** 2 / expected[keep])
    p_value = stats.chi2.sf(chi2, df=int(keep.sum()) - 1)
    assert p_value > 1e-3
    # and the same test does reject a wrong correlation
    wrong = covs.copy()
    wrong[0, 0, 1] = wrong[0, 1, 0] = -0.03
    dens_wrong = swgmm.pdf(np.column_stack([tt.ravel(), rr.ravel()]), weights, means, wrong)
    expected_wrong = dens_wrong.reshape(12, 10, 11, 10).sum(axis=(1, 3)) * cell_area * len(X)
    chi2_wrong = np.sum((counts[keep] - expected_wrong[keep]) ** 2 / expected_wrong[keep])
    assert stats.chi2.sf(chi2_wrong, df=int(keep.sum()) - 1) < 1e-6
