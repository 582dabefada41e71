"""The k-NN divergence estimator of the paper's eq. 19 (Wang, Kulkarni, Verdú 2009, eq. 5)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cliffmap.errors import InputError
from cliffmap.evaluate import (
    DivergenceResult,
    default_scale,
    knn_divergence,
    knn_divergence_details,
)
from cliffmap.evaluate.divergence import _knn_distances
from conftest import TWO_PI, flow


def gaussian_kl_bits(m0, S0, m1, S1):
    """Closed-form KL(N(m0, S0) || N(m1, S1)) in bits."""
    S1_inv = np.linalg.inv(S1)
    dm = m1 - m0
    nats = 0.5 * (
        np.trace(S1_inv @ S0)
        + dm @ S1_inv @ dm
        - len(m0)
        + np.log(np.linalg.det(S1) / np.linalg.det(S0))
    )
    return nats / math.log(2)


def gaussian_sample(rng, n, mean, cov):
    X = rng.multivariate_normal(mean, cov, n)
    X[:, 0] %= TWO_PI
    return X


def rotate(X, c):
    Z = X.copy()
    Z[:, 0] = (Z[:, 0] + c) % TWO_PI
    return Z


# Two correlated 2-D Gaussians with θ means near π and σθ ≤ 0.4, so that the
# mass beyond the cut (≥ 7.8 σθ away) is ~1e-14 and the wrapped densities equal
# the Gaussians: the divergence on the cylinder is the closed-form KL.
M0, S0 = np.array([np.pi, 1.0]), np.array([[0.09, 0.02], [0.02, 0.04]])
M1, S1 = np.array([np.pi + 0.2, 1.1]), np.array([[0.16, -0.02], [-0.02, 0.06]])


# --------------------------------------------------------------- analytic KL
def test_converges_to_the_analytic_gaussian_kl():
    true = gaussian_kl_bits(M0, S0, M1, S1)  # 0.683 bits
    reverse = gaussian_kl_bits(M1, S1, M0, S0)
    assert abs(true - reverse) > 0.2  # the test tells D(p||q) from D(q||p)
    errors = []
    for n in (500, 2000, 8000):
        estimates = []
        for seed in range(5):
            rng = np.random.default_rng(seed)
            X = gaussian_sample(rng, n, M0, S0)
            Y = gaussian_sample(rng, n, M1, S1)
            estimates.append(knn_divergence(X, Y))
        errors.append(float(np.mean(np.abs(np.array(estimates) - true))))
    # measured: 0.091, 0.047, 0.021 bits
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.05


def test_base_only_changes_the_unit():
    rng = np.random.default_rng(3)
    X, Y = gaussian_sample(rng, 300, M0, S0), gaussian_sample(rng, 400, M1, S1)
    bits = knn_divergence(X, Y, 2)
    nats = knn_divergence(X, Y, 2, base=math.e)
    assert nats == pytest.approx(bits * math.log(2), rel=1e-12)
    assert knn_divergence(X, Y, 2, base=10) == pytest.approx(nats / math.log(10), rel=1e-12)


# --------------------------------------------------------------- the periodic axis
def test_same_distribution_across_the_cut_is_near_zero():
    """p = q centred on θ = 0 (half the mass on each side of the cut)."""
    estimates = []
    for seed in range(5):
        rng = np.random.default_rng(100 + seed)
        X = flow(rng, 2000, 0.0, 1.0, sd_theta=0.8, sd_speed=0.3)
        Y = flow(rng, 2000, 0.0, 1.0, sd_theta=0.8, sd_speed=0.3)
        value = knn_divergence(X, Y)
        # the same samples with the mode moved to π, away from the cut
        assert knn_divergence(rotate(X, np.pi), rotate(Y, np.pi)) == pytest.approx(value, abs=1e-9)
        estimates.append(value)
    assert abs(np.mean(estimates)) < 0.03


@pytest.mark.slow
def test_non_periodic_metric_depends_on_where_the_cut_falls():
    """A Euclidean metric on θ ∈ [0, 2π) cuts the cylinder open at θ = 0.

    The divergence itself does not change under that cut (it is a bijection),
    and for n = m the boundary effects on ρ and ν cancel: the Euclidean
    estimate of D(p||p) is then not measurably biased (measured:
    +0.002 ± 0.004 bits against the periodic one, n = m = 500, k = 5).  When
    Y is much larger than X, the cut truncates the balls of ρ_k more than those
    of ν_k, and the Euclidean estimate moves with the cut: for a mode on the
    cut it differs from the same data rotated away from it by -0.12 ± 0.01
    bits (n = 100, m = 2000, k = 5), while the periodic estimate is unchanged.
    """
    shifts, periodic_shifts = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        X = flow(rng, 100, 0.0, 1.0, sd_theta=0.5, sd_speed=0.2)
        Y = flow(rng, 2000, 0.0, 1.0, sd_theta=0.5, sd_speed=0.2)
        Xr, Yr = rotate(X, np.pi), rotate(Y, np.pi)
        scale = default_scale(X, Y)  # one metric for all four estimates
        euclid = dict(k=5, periodic=False, scale=scale)
        shifts.append(knn_divergence(X, Y, **euclid) - knn_divergence(Xr, Yr, **euclid))
        periodic_shifts.append(
            knn_divergence(X, Y, 5, scale=scale) - knn_divergence(Xr, Yr, 5, scale=scale)
        )
    shifts = np.array(shifts)
    standard_error = shifts.std() / np.sqrt(len(shifts))
    assert shifts.mean() < -0.06
    assert abs(shifts.mean()) > 5 * standard_error
    np.testing.assert_allclose(periodic_shifts, 0.0, atol=1e-9)


@pytest.mark.parametrize("c", [0.3, np.pi, -2.0, 11.0])
def test_rotating_every_theta_leaves_the_estimate_unchanged(c):
    rng = np.random.default_rng(7)
    X = np.vstack([flow(rng, 300, 0.1, 1.0, 0.6, 0.3), flow(rng, 200, 3.0, 0.5, 0.3, 0.1)])
    Y = np.vstack([flow(rng, 500, 6.0, 1.1, 0.7, 0.3), flow(rng, 300, 3.2, 0.6, 0.4, 0.1)])
    for scale in (None, 1.0, (2.0, 0.5)):
        for k in (1, 4):
            before = knn_divergence(X, Y, k, scale=scale)
            after = knn_divergence(rotate(X, c), rotate(Y, c), k, scale=scale)
            assert after == pytest.approx(before, abs=1e-9)


def test_theta_outside_zero_two_pi_is_wrapped():
    rng = np.random.default_rng(8)
    X = flow(rng, 200, 0.0, 1.0, 0.5)
    Y = flow(rng, 300, 0.5, 1.0, 0.5)
    value = knn_divergence(X, Y)
    shifted = X.copy()
    shifted[:, 0] -= TWO_PI  # [-2π, 0)
    assert knn_divergence(shifted, Y) == pytest.approx(value, abs=1e-9)
    edge = X.copy()
    edge[:3, 0] = [TWO_PI, -1e-20, 0.0]  # all the same angle, θ = 0
    assert np.isfinite(knn_divergence(edge, Y))


def brute_force_knn(UX, UY, k, period):
    """ρ_k and ν_k from all pairwise distances; period[j] = 0 means not periodic."""

    def distances(A, B):
        diff = np.abs(A[:, None, :] - B[None, :, :])
        for j, L in enumerate(period):
            if L > 0:
                diff[..., j] = np.minimum(diff[..., j], L - diff[..., j])
        return np.sqrt(np.sum(diff**2, axis=-1))

    rho = np.sort(distances(UX, UX), axis=1)[:, k]  # column 0 is X_i itself
    nu = np.sort(distances(UX, UY), axis=1)[:, k - 1]
    return rho, nu


@pytest.mark.parametrize("k", [1, 3])
def test_boxsize_zero_means_a_non_periodic_axis(k):
    """Pins the scipy behaviour the estimator relies on (undocumented in 1.17).

    ``cKDTree(boxsize=[L, 0, ...])``: periodic with period L on the first axis,
    plain Euclidean on the others, including negative values.
    """
    rng = np.random.default_rng(9)
    period = np.array([TWO_PI * 1.7, 0.0, 0.0])
    UX = np.column_stack([rng.uniform(0, period[0], 150), rng.normal(0, 3, (150, 2))])
    UY = np.column_stack([rng.uniform(0, period[0], 120), rng.normal(0.5, 3, (120, 2))])
    rho, nu = _knn_distances(UX, UY, k, period, skip_coincident=False)
    rho_ref, nu_ref = brute_force_knn(UX, UY, k, period)
    np.testing.assert_allclose(rho, rho_ref, rtol=1e-12)
    np.testing.assert_allclose(nu, nu_ref, rtol=1e-12)
    # and scipy does wrap the first axis: Euclidean distances differ
    rho_euclid, _ = brute_force_knn(UX, UY, k, [0.0, 0.0, 0.0])
    assert np.any(rho_euclid > rho + 1e-6)
    # ... and insists on data in [0, L) there, which the estimator guarantees
    with pytest.raises(ValueError, match="periodic box"):
        cKDTree(np.array([[period[0], 0.0, 0.0]]), boxsize=period)


def test_scale_is_a_change_of_units():
    rng = np.random.default_rng(10)
    X, Y = flow(rng, 300, 1.0, 1.0, 0.4, 0.2), flow(rng, 300, 1.2, 1.1, 0.5, 0.2)
    factor = 3.7
    Xs, Ys = X.copy(), Y.copy()
    Xs[:, 1] *= factor
    Ys[:, 1] *= factor
    assert knn_divergence(X, Y, scale=(1.0, factor)) == pytest.approx(
        knn_divergence(Xs, Ys, scale=1.0), abs=1e-10
    )
    # the default is unit-free: it does not depend on m/s against km/h
    assert knn_divergence(Xs, Ys) == pytest.approx(knn_divergence(X, Y), abs=1e-10)
    # and it matters: the raw units give another finite-sample estimate
    assert knn_divergence(Xs, Ys, scale=1.0) != pytest.approx(knn_divergence(X, Y), abs=1e-3)


def test_default_scale_gives_speed_the_spread_of_theta():
    rng = np.random.default_rng(11)
    X, Y = flow(rng, 400, 0.0, 10.0, 0.3, 2.0), flow(rng, 600, 0.2, 11.0, 0.3, 2.5)
    s = default_scale(X, Y)
    assert s[0] == 1.0
    Z = np.vstack([X, Y])
    R = np.hypot(np.mean(np.cos(Z[:, 0])), np.mean(np.sin(Z[:, 0])))
    assert np.std(Z[:, 1] * s[1]) == pytest.approx(np.sqrt(-2 * np.log(R)), rel=1e-12)
    # uniform θ: capped at the spread of a uniform angle, π/√3
    U = np.column_stack([np.linspace(0, TWO_PI, 1000, endpoint=False), rng.normal(0, 5, 1000)])
    assert np.std(U[:, 1] * default_scale(U, U)[1]) == pytest.approx(np.pi / np.sqrt(3))
    # no periodic axis: plain standardisation; no spread: factor 1
    s = default_scale(X, Y, periodic=False)
    np.testing.assert_allclose(np.std(Z * s, axis=0), 1.0)
    const = np.column_stack([Z[:, 0], np.full(len(Z), 2.0)])
    assert default_scale(const, const)[1] == 1.0


def test_more_than_two_columns():
    rng = np.random.default_rng(12)
    X = np.column_stack([rng.uniform(0, TWO_PI, 400), rng.normal(size=(400, 2))])
    Y = np.column_stack([rng.uniform(0, TWO_PI, 400), rng.normal(size=(400, 2))])
    result = knn_divergence_details(X, Y, 3, periodic=(True, False, False))
    assert result.d == 3
    assert abs(result.value) < 0.3


# --------------------------------------------------------------- oracle
def test_matches_universal_divergence_on_euclidean_data():
    ud = pytest.importorskip(
        "universal_divergence",
        reason="universal-divergence (test-only oracle for the Euclidean estimator) "
        "is not installed; pip install universal-divergence",
    )
    rng = np.random.default_rng(13)
    for d, n, m in ((2, 300, 400), (3, 250, 200)):
        X = rng.normal(size=(n, d))
        Y = rng.normal(0.3, 1.2, size=(m, d))
        for k in (1, 4):
            ours = knn_divergence(X, Y, k, periodic=False, scale=1.0, base=math.e)
            # a Python int: the package rejects numpy integers
            theirs = ud.estimate(X, Y, int(k))
            assert ours == pytest.approx(theirs, abs=1e-10, rel=1e-10)


# --------------------------------------------------------------- ties
def quantised(seed, step=0.1):
    rng = np.random.default_rng(seed)
    X = np.round(flow(rng, 500, 1.0, 1.0, 0.3, 0.2) / step) * step
    Y = np.round(flow(rng, 800, 1.1, 1.0, 0.3, 0.2) / step) * step
    return X, Y


def test_ties_on_a_coarse_grid():
    X, Y = quantised(14)
    jitter = knn_divergence_details(X, Y, 2)
    drop = knn_divergence_details(X, Y, 2, ties="drop")
    assert np.isfinite(jitter.value)
    assert np.isfinite(drop.value)
    assert jitter.n_ties == drop.n_ties > 0
    assert (jitter.n, jitter.m, jitter.n_dropped) == (500, 800, 0)
    assert drop.n < 500
    assert drop.m < 800
    assert drop.n_dropped == (500 - drop.n) + (800 - drop.m)
    with pytest.raises(ValueError, match="coincide exactly"):
        knn_divergence(X, Y, ties="raise")
    # the jitter is seeded
    assert knn_divergence(X, Y, 2, random_state=5) == knn_divergence(X, Y, 2, random_state=5)


def test_without_ties_every_policy_gives_the_plain_estimate():
    rng = np.random.default_rng(15)
    X, Y = flow(rng, 300, 1.0, 1.0), flow(rng, 300, 1.1, 1.0)
    values = {t: knn_divergence_details(X, Y, ties=t) for t in ("jitter", "drop", "raise")}
    assert len({r.value for r in values.values()}) == 1
    assert all(r.n_ties == 0 and r.n_dropped == 0 for r in values.values())


def test_jitter_touches_only_the_tied_samples():
    rng = np.random.default_rng(16)
    X, Y = flow(rng, 300, 1.0, 1.0), flow(rng, 300, 1.1, 1.0)
    Xt = np.vstack([X, X[:5]])  # five duplicated observations
    result = knn_divergence_details(Xt, Y)
    assert result.n_ties == 10
    # the 10 copies sit 1e-6 spacings apart: each contributes a large log ν/ρ
    # (an atom of p where q has none) and nothing else moves
    assert np.isfinite(result.value)
    assert result.value > knn_divergence(X, Y) + 0.1


@pytest.mark.parametrize("ties", ["jitter", "drop"])
def test_zero_distances_never_give_inf_or_nan(ties):
    point = np.array([[1.0, 2.0]])
    X = np.vstack([np.repeat(point, 10, axis=0), [[1.5, 2.5], [0.5, 1.0]]])
    Y = np.vstack([np.repeat(point, 7, axis=0), [[1.2, 2.5], [0.1, 0.0]]])
    assert np.isfinite(knn_divergence(X, Y, ties=ties))
    same = np.repeat(point, 6, axis=0)
    assert np.isfinite(knn_divergence(same, same))


# --------------------------------------------------------------- result and validation
def test_details_report_the_sample_sizes():
    rng = np.random.default_rng(17)
    X, Y = flow(rng, 120, 1.0, 1.0), flow(rng, 340, 1.1, 1.0)
    result = knn_divergence_details(X, Y, np.int64(3))
    assert isinstance(result, DivergenceResult)
    assert (result.n, result.m, result.k, result.d) == (120, 340, 3, 2)
    assert (result.ties, result.base, result.n_ties) == ("jitter", 2.0, 0)
    assert float(result) == result.value == knn_divergence(X, Y, 3)
    assert isinstance(result.k, int)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.value = 0.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"X": np.ones(5)}, r"shape \(n, d\).*reshape"),
        ({"X": np.ones((5, 3))}, "3 columns but Y has 2"),
        ({"X": np.array([[0.0, 1.0], [np.nan, 1.0], [1.0, 2.0]])}, "non-finite.*row 1"),
        ({"Y": np.array([[0.0, np.inf]])}, "non-finite"),
        ({"X": [["a", "b"]]}, "numeric"),
        ({"k": 0}, "positive integer"),
        ({"k": 1.5}, "positive integer"),
        ({"k": True}, "positive integer"),
        ({"k": 10}, "X needs at least k \\+ 1 = 11"),
        ({"periodic": (True,)}, "periodic"),
        ({"ties": "ignore"}, "ties must be one of"),
        ({"scale": (1.0, 0.0)}, "positive"),
        ({"scale": (1.0, 2.0, 3.0)}, "scale"),
        ({"base": 1}, "base"),
        ({"base": -2}, "base"),
    ],
)
def test_bad_input_is_a_clear_value_error(kwargs, match):
    rng = np.random.default_rng(18)
    args = {"X": flow(rng, 10, 1.0, 1.0), "Y": flow(rng, 20, 1.0, 1.0)} | kwargs
    with pytest.raises(InputError, match=match):
        knn_divergence(**args)


def test_minimum_sample_sizes():
    rng = np.random.default_rng(19)
    X, Y = flow(rng, 4, 1.0, 1.0), flow(rng, 3, 1.0, 1.0)
    assert np.isfinite(knn_divergence(X, Y, 3))  # n = k + 1, m = k
    with pytest.raises(ValueError, match="Y needs at least k = 4"):
        knn_divergence(np.vstack([X, X + 0.5]), Y, 4)
    with pytest.raises(ValueError, match="X needs at least k \\+ 1 = 4"):
        knn_divergence(X[:3], Y, 3)
