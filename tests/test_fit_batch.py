"""The one fitting path (cliffmap.fit.batch) against the NumPy oracles of each stage."""

from __future__ import annotations

import numba
import numpy as np
import pytest

import cliffmap
from cliffmap import SWGMM, datasets
from cliffmap.build import driver as build_module
from cliffmap.circular import angle_difference
from cliffmap.fit.batch import MERGE_CANDIDATES, _merge_down, fit_many
from cliffmap.fit.em import Mixtures, expectation_maximisation_many
from cliffmap.fit.mean_shift import _grids, silverman_bandwidth_many
from cliffmap.fit.mean_shift_kernel import kernel_sums, merge_windows
from cliffmap.fit.segments import Segments
from cliffmap.fit.selection import ridgeline_unimodal_many
from conftest import TWO_PI, flow
from oracles import (
    PaddedMixtures,
    _grid,
    _kernel_sums,
    _merge,
    anchored_expectation_maximisation,
    expectation_maximisation,
    merge_down,
    paper_fit,
    ridgeline_unimodal,
)

PAPER = SWGMM(method="paper").validated_params()
SHRINKAGE = SWGMM().validated_params()


def _assert_matches_the_oracle(samples):
    """The compiled paper procedure gives what the NumPy one gives, location by location."""
    for X, fit in zip(samples, fit_many(samples, PAPER), strict=True):
        w, mu, cov = paper_fit(X)
        assert len(fit.weights) == len(w)
        np.testing.assert_allclose(fit.weights, w, atol=1e-8)
        np.testing.assert_allclose(angle_difference(fit.means[:, 0], mu[:, 0]), 0, atol=1e-8)
        np.testing.assert_allclose(fit.means[:, 1], mu[:, 1], atol=1e-8)
        np.testing.assert_allclose(fit.covariances, cov, atol=1e-8)


def _mixtures(fits):
    return [(f.weights, f.means, f.covariances) for f in fits]


def _synthetic(rng):
    return [
        flow(rng, 300, 0.0, 1.0, sd_theta=0.2),  # across the cut
        np.vstack([flow(rng, 200, 1.0, 0.6), flow(rng, 150, 1.0, 1.6)]),
        np.vstack([flow(rng, 200, 0.5, 1.0), flow(rng, 200, 3.5, 1.0), flow(rng, 80, 5.0, 0.4)]),
        flow(rng, 400, 2.0, 0.8, sd_theta=1.5),  # diffuse: several windings
        np.column_stack([rng.uniform(0, TWO_PI, 250), rng.gamma(4, 0.25, 250)]),
        flow(rng, 12, 4.0, 1.1),
        np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]),  # identical observations
    ]


def test_the_paper_procedure_matches_its_numpy_oracle_on_synthetic_flows(rng):
    _assert_matches_the_oracle(_synthetic(rng))


def test_fit_many_follows_a_given_bandwidth(rng):
    samples = _synthetic(rng)[:4]
    fits = fit_many(samples, {**PAPER, "bandwidth": (0.3, 0.15)})
    assert all(np.array_equal(f.bandwidth, [0.3, 0.15]) for f in fits)
    default = fit_many(samples, PAPER)
    assert any(f.weights.size != g.weights.size for f, g in zip(fits, default, strict=True))


def _day_samples(monkeypatch):
    """The per-location samples of the bundled Edinburgh day, as build_map hands them out."""
    captured = []

    def capture(samples, params, **kwargs):
        captured.extend(samples)
        return [(np.ones(1), np.zeros((1, 2)), np.eye(2)[None])] * len(samples)

    monkeypatch.setattr(build_module, "fit_locations", capture)
    build_module.build_map(cliffmap.read(datasets.example_path()), step=0.5, radius=0.5)
    monkeypatch.undo()
    return captured


@pytest.mark.slow
def test_the_paper_procedure_matches_its_numpy_oracle_on_a_real_day(monkeypatch):
    samples = _day_samples(monkeypatch)
    assert len(samples) > 300
    _assert_matches_the_oracle(samples[::6])


@pytest.mark.parametrize("params", [SHRINKAGE, PAPER], ids=["shrinkage", "paper"])
def test_a_location_does_not_depend_on_its_batch(rng, params):
    samples = _synthetic(rng)
    together = _mixtures(fit_many(samples, params))
    alone = [_mixtures(fit_many([X], params))[0] for X in samples]
    backwards = _mixtures(fit_many(samples[::-1], params))[::-1]
    for a, b, c in zip(together, alone, backwards, strict=True):
        for x, y, z in zip(a, b, c, strict=True):
            assert np.array_equal(x, y)
            assert np.array_equal(x, z)


def test_batched_em_matches_em_with_removals(rng):
    samples = [flow(rng, 300, 1.0, 1.0), np.vstack([flow(rng, 200, 4.0, 0.5), flow(rng, 5, 1, 2)])]
    starts = [
        (np.array([0.5, 0.5]), np.array([[0.8, 1.0], [1.2, 1.1]]), np.array([np.eye(2) * 0.1] * 2)),
        (
            np.array([0.6, 0.3, 0.1]),
            np.array([[4.0, 0.5], [3.8, 0.6], [1.0, 2.0]]),
            np.array([np.eye(2) * 0.05] * 3),
        ),
    ]
    data = Segments.concatenate(
        [X[:, 0] for X in samples], [X[:, 1] for X in samples], [np.ones(len(X)) for X in samples]
    )
    mix = Mixtures.pad(starts)
    ll, _ = expectation_maximisation_many(data, mix, np.arange(2), min_weight=0.05)
    for i, (X, (w, mu, cov)) in enumerate(zip(samples, starts, strict=True)):
        ref = expectation_maximisation(X[:, 0], X[:, 1], w, mu, cov, min_weight=0.05)
        got = mix.get(i)
        assert len(got[0]) == len(ref.weights)
        np.testing.assert_allclose(got[0], ref.weights, atol=1e-10)
        np.testing.assert_allclose(got[1], ref.means, atol=1e-10)
        np.testing.assert_allclose(got[2], ref.covariances, atol=1e-10)
        assert ll[i] == pytest.approx(ref.log_likelihood, abs=1e-12)
    assert mix.size[1] < 3  # the 5-point component was removed


def test_batched_map_em_matches_the_numpy_map_em(rng):
    """The inverse-Wishart MAP M-step, compiled and in NumPy, with different priors per location."""
    samples = [flow(rng, 80, 1.0, 1.0, 0.05, 0.05), flow(rng, 300, 4.0, 0.6, 0.4, 0.2)]
    start = (
        np.array([0.5, 0.5]),
        np.array([[0.9, 1.0], [1.1, 1.0]]),
        np.array([np.eye(2) * 0.01] * 2),
    )
    prior_cov = np.array([np.diag([0.5, 0.2]), np.diag([1.0, 0.05])])
    nu = np.array([5.0, 0.3])
    data = Segments.concatenate(
        [X[:, 0] for X in samples], [X[:, 1] for X in samples], [np.ones(len(X)) for X in samples]
    )
    mix = Mixtures.pad([start, start])
    expectation_maximisation_many(data, mix, np.arange(2), prior_dof=nu, prior_cov=prior_cov)
    for i, X in enumerate(samples):
        ref = expectation_maximisation(
            X[:, 0], X[:, 1], *start, prior_dof=nu[i], prior_cov=prior_cov[i]
        )
        got = mix.get(i)
        np.testing.assert_allclose(got[0], ref.weights, atol=1e-10)
        np.testing.assert_allclose(got[1], ref.means, atol=1e-10)
        np.testing.assert_allclose(got[2], ref.covariances, atol=1e-10)
    # the prior widens the tight flow: 5 pseudo-observations of Ψ against 40 of the data
    assert mix.get(0)[2][:, 0, 0].min() > 0.05**2 + 5 / 45 * 0.5 * 0.5


def test_batched_anchored_em_matches_the_numpy_anchored_em(rng):
    """The online update's EM: anchors pooled in the M-step, per-location stops, removals."""
    samples = [
        np.vstack([flow(rng, 200, 1.0, 1.0), flow(rng, 150, 1.4, 1.2)]),  # no anchors
        np.vstack([flow(rng, 150, 0.05, 1.0, 0.2), flow(rng, 30, 3.0, 0.6)]),  # across the cut
        np.vstack([flow(rng, 100, 2.0, 1.2), flow(rng, 100, 5.0, 0.8)]),  # anchored and new
        flow(rng, 120, 1.0, 1.0),  # a small anchor and an empty component are removed
    ]
    cov = np.array([np.eye(2) * 0.05] * 3)
    starts = [
        (np.array([0.5, 0.5]), np.array([[0.8, 1.1], [1.6, 1.0]]), cov[:2]),
        (np.array([0.7, 0.3]), np.array([[6.2, 1.0], [3.0, 0.6]]), cov[:2]),
        (np.array([0.6, 0.4]), np.array([[2.1, 1.1], [5.0, 0.8]]), cov[:2]),
        (np.array([0.8, 0.1, 0.1]), np.array([[1.0, 1.0], [3.5, 1.5], [5.5, 0.3]]), cov),
    ]
    mass_a = np.array([[0, 0, 0], [400, 100, 0], [50, 0, 0], [300, 1.5, 0]], dtype=float)
    mean_a = np.full((4, 3, 2), np.nan)  # read only where there is an anchor
    mean_a[1, :2] = [[6.25, 1.05], [3.1, 0.55]]
    mean_a[2, 0] = [2.0, 1.25]
    mean_a[3, :2] = [[0.9, 1.1], [3.5, 1.5]]
    scatter_a = np.tile(np.array([[0.03, 0.005], [0.005, 0.01]]), (4, 3, 1, 1))
    data = Segments.concatenate(
        [X[:, 0] for X in samples], [X[:, 1] for X in samples], [np.ones(len(X)) for X in samples]
    )
    mix, options = Mixtures.pad(starts), {"max_iter": 60, "tol": 1e-8, "min_weight": 0.01}
    mass, history = np.empty((4, 3)), np.full((4, 61), np.nan)
    kept_anchors = mass_a.copy()  # overwritten with the fitted components' anchors
    objective, n_iter = expectation_maximisation_many(
        data,
        mix,
        np.arange(4),
        anchor_mass=kept_anchors,
        anchor_mean=mean_a,
        anchor_scatter=scatter_a,
        mass=mass,
        history=history,
        **options,
    )
    start = Mixtures.pad(starts)
    ref = anchored_expectation_maximisation(
        data.theta,
        data.rho,
        data.location,
        PaddedMixtures(start.weights, start.means, start.covariances),
        (mass_a, mean_a, scatter_a),
        **options,
    )
    assert n_iter.tolist() == ref.n_iter.tolist()
    assert 0 < n_iter.min() < n_iter.max() < 60  # every location stopped on its own
    np.testing.assert_allclose(objective, ref.objective, rtol=1e-10)
    for i in range(4):
        live = ref.mixtures.w[i] > 0
        w, mu, cov = mix.get(i)
        assert len(w) == live.sum()
        np.testing.assert_allclose(w, ref.mixtures.w[i, live], atol=1e-10)
        np.testing.assert_allclose(
            angle_difference(mu[:, 0], ref.mixtures.mu[i, live, 0]), 0, atol=1e-10
        )
        np.testing.assert_allclose(mu[:, 1], ref.mixtures.mu[i, live, 1], atol=1e-10)
        np.testing.assert_allclose(cov, ref.mixtures.cov[i, live], atol=1e-10)
        np.testing.assert_allclose(mass[i, : len(w)], ref.mass[i, live], rtol=1e-10)
        assert np.all(mass[i, len(w) :] == 0)
        np.testing.assert_array_equal(kept_anchors[i, : len(w)], mass_a[i, live])
        assert np.all(kept_anchors[i, len(w) :] == 0)
        steps = slice(0, n_iter[i] + 1)
        np.testing.assert_allclose(history[i, steps], ref.history[i, steps], rtol=1e-10)
        assert np.isnan(history[i, n_iter[i] + 1 :]).all()
    # the anchors count in N_j and pull the means: the first, across the cut, between both
    np.testing.assert_allclose(mass[1].sum(), 180 + 500, rtol=1e-12)
    assert 0 < angle_difference(mix.get(1)[1][0, 0], 6.25) < angle_difference(0.05, 6.25) / 2
    # removals: the 1.5-strong anchor and the empty component; their mass leaves
    assert mix.size.tolist() == [2, 2, 2, 1]
    np.testing.assert_allclose(mass[3, 0], 120 + 300, rtol=1e-12)
    # F never decreases (at location 3 after the first M-step, which removed two components)
    for i, first in enumerate([0, 0, 0, 1]):
        f = history[i, first : n_iter[i] + 1]
        assert np.all(np.diff(f) >= -1e-9 * np.abs(f[:-1]))
    # without anchors, it is the plain EM
    w, mu, cov = starts[0]
    plain = expectation_maximisation(samples[0][:, 0], samples[0][:, 1], w, mu, cov, **options)
    np.testing.assert_allclose(mix.get(0)[2], plain.covariances, atol=1e-10)
    np.testing.assert_allclose(history[0, : n_iter[0] + 1] / 350, plain.history, rtol=1e-12)


def test_batched_ridgeline_agrees_with_the_pairwise_test(rng):
    n = 200
    weights = rng.uniform(0.1, 1.0, (n, 2))
    means = np.column_stack([rng.uniform(0, TWO_PI, 2 * n), rng.uniform(0.3, 1.5, 2 * n)])
    means = means.reshape(n, 2, 2)
    scale = rng.uniform(0.02, 1.0, (n, 2, 2))
    corr = rng.uniform(-0.8, 0.8, (n, 2))
    covs = np.empty((n, 2, 2, 2))
    covs[..., 0, 0] = scale[..., 0] ** 2
    covs[..., 1, 1] = (0.3 * scale[..., 1]) ** 2
    covs[..., 0, 1] = covs[..., 1, 0] = corr * scale[..., 0] * 0.3 * scale[..., 1]
    fast = ridgeline_unimodal_many(weights, means, covs)
    slow = [ridgeline_unimodal(weights[p], means[p], covs[p], 0, 1) for p in range(n)]
    assert fast.tolist() == slow
    assert 0 < fast.sum() < n  # both kinds of pairs occur


def test_compiled_merging_matches_the_numpy_merging(rng):
    """Same merges, same order, same unions as the oracle, at thresholds that merge some."""
    samples, mixtures, thresholds = [], [], []
    for _ in range(40):
        j = int(rng.integers(2, 12))
        mu = np.column_stack([rng.uniform(0, TWO_PI, j), rng.uniform(0.2, 1.5, j)])
        sd = np.column_stack([rng.uniform(0.1, 0.7, j), rng.uniform(0.1, 0.45, j)])
        corr = 0.3 * rng.uniform(-1, 1, j) * sd[:, 0] * sd[:, 1]
        cov = np.stack([np.diag(s**2) for s in sd])
        cov[:, 0, 1] = cov[:, 1, 0] = corr
        w = rng.dirichlet(np.ones(j))
        k = rng.choice(j, 300, p=w)
        theta = np.mod(mu[k, 0] + rng.normal(0, 0.4, 300), TWO_PI)
        samples.append(np.column_stack([theta, np.abs(mu[k, 1] + rng.normal(0, 0.3, 300))]))
        mixtures.append((w, mu, cov))
        thresholds.append(3 * np.log(300) * rng.uniform(0.2, 3))
    mix = Mixtures.pad(mixtures)
    data = Segments.concatenate(
        [X[:, 0] for X in samples], [X[:, 1] for X in samples], [np.ones(300)] * len(samples)
    )
    merged = _merge_down(data, mix, np.array(thresholds))
    sizes = []
    for i, (X, (w, mu, cov)) in enumerate(zip(samples, mixtures, strict=True)):
        expected = merge_down(X, np.ones(300), w, mu, cov, thresholds[i], MERGE_CANDIDATES)
        for got, want in zip(mix.get(i), expected, strict=True):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
        sizes.append((len(w), mix.size[i]))
    assert merged.tolist() == [i for i, (a, b) in enumerate(sizes) if b < a]
    assert len(merged) > 0  # merges made
    assert any(b > 1 for _, b in sizes)  # and refused


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="one Numba thread only")
def test_the_fit_does_not_depend_on_the_number_of_numba_threads(rng):
    samples = _synthetic(rng) * 3  # enough locations for every thread to take some
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _mixtures(fit_many(samples, SHRINKAGE))
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = _mixtures(fit_many(samples, SHRINKAGE))
    finally:
        numba.set_num_threads(threads)
    for a, b in zip(one, many, strict=True):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)


def test_batches_are_runs_of_whole_tiles_within_the_budget(rng):
    sizes = rng.integers(1, 40_000, 30)
    tiles = [[(np.zeros((n, 2)), None)] for n in sizes]
    todo = [t for t in range(30) if t % 7]  # some tiles come from a checkpoint
    batches = build_module._batches(tiles, todo)
    assert [t for batch in batches for t in batch] == todo
    assert len(batches) >= build_module.MIN_BATCHES
    for batch in batches:
        assert len(batch) == 1 or sum(sizes[batch]) <= build_module.BATCH_OBSERVATIONS
        assert len(batch) <= -(-len(todo) // build_module.MIN_BATCHES)
    assert build_module._batches(tiles, []) == []


def test_compiled_kernel_sums_and_merging_match_the_numpy_ones(rng):
    samples = _synthetic(rng)[:5]
    data = Segments.concatenate(
        [X[:, 0] % TWO_PI for X in samples],
        [X[:, 1] for X in samples],
        [rng.uniform(0.5, 2, len(X)) for X in samples],
    )
    h = silverman_bandwidth_many(data)
    lo = np.minimum.reduceat(data.rho, data.starts[:-1])
    grid = _grids(lo, np.maximum.reduceat(data.rho, data.starts[:-1]), h)
    sizes = (grid[:, 0] * grid[:, 3]).astype(np.int64)
    offset = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    fields = kernel_sums(
        data.theta, data.rho, data.weight, data.starts, h, grid, offset, sizes[-1] + offset[-1]
    )
    for i in range(len(samples)):
        part = slice(data.starts[i], data.starts[i + 1])
        g = _grid(data.theta[part], data.rho[part], h[i])
        expected = _kernel_sums(data.theta[part], data.rho[part], data.weight[part], h[i], g)
        got = fields[offset[i] : offset[i] + sizes[i]].T.reshape(expected.shape)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * expected.max())
    # windows scattered around three points per location, merged as _merge does
    n = 60
    centre = rng.uniform(0, TWO_PI, (len(samples), 3))
    which = rng.integers(0, 3, (len(samples), n))
    s_theta = (np.take_along_axis(centre, which, 1) + rng.normal(0, 0.05, which.shape)) % TWO_PI
    s_rho = which + rng.normal(0, 0.05, which.shape)
    density = rng.uniform(0, 1, which.shape)
    first = np.arange(len(samples) + 1) * n
    got = merge_windows(s_theta.ravel(), s_rho.ravel(), density.ravel(), first, h, 1.0)
    for i in range(len(samples)):
        _, expected = _merge(s_theta[i], s_rho[i], density[i], h[i], 1.0)
        assert got[first[i] : first[i + 1]].tolist() == expected.tolist()
