r"""Compiled EM for many locations (:func:`~cliffmap.fit.em.expectation_maximisation_many`).

The iteration of the NumPy oracles in ``tests/oracles.py``, location after
location, written as scalar loops that Numba compiles (and caches beside this
file): for observation :math:`i`, component :math:`j` and winding :math:`k`,

* E-step (eq. 8): :math:`\ell_{ijk} = \log\pi_j + \log\mathcal{N}([u_{ijk},
  v_{ij}]; 0, \Sigma_j)`, :math:`\eta_{ijk} = \exp(\ell_{ijk} - \max) / \sum`,
  the mean log-likelihood :math:`\sum_i w_i \log\sum_{jk} e^{\ell_{ijk}} / \sum_i w_i`;
* M-step (eqs. 9–11 on residuals): :math:`N_j = \sum w_i\eta_{ijk}`,
  :math:`\mu_{j\theta} \leftarrow \mathrm{wrap}(\mu_{j\theta} + \sum w\eta u / N_j)`,
  :math:`\mu_{j\rho} = \sum w\eta\rho / N_j`, the covariance the weighted
  scatter :math:`S_j` of the residuals about the new mean over :math:`N_j`, plus
  ``reg_covar``; with a prior (``prior_dof`` :math:`\nu > 0`), the MAP estimate
  under an inverse-Wishart prior of scale :math:`\nu\Psi`,
  :math:`\Sigma_j = (S_j + \nu\Psi) / (N_j + \nu)` (Fraley & Raftery,
  "Bayesian regularization for normal mixture estimation and model-based
  clustering", J. Classif. 24, 2007, with the mean's prior flat): ν
  pseudo-observations of covariance Ψ;
* anchors (the online update, :mod:`cliffmap.use.online`): component *j* may
  carry the moments of data seen before, a mass :math:`A_j` with mean
  :math:`a_j` and scatter :math:`S_j` (:math:`A_j = 0`: none).  They join the
  batch's moments about the current mean: with :math:`e_j =
  (\mathrm{wrap}(a_{j\theta} - \mu_{j\theta}), a_{j\rho} - \mu_{j\rho})`,
  :math:`N_j = A_j + \sum w\eta`, :math:`\sum w\eta u \leftarrow A_je_{j\theta}
  + \sum w\eta u`, :math:`\sum w\eta v \leftarrow A_je_{j\rho} + \sum w\eta v`,
  :math:`\sum w\eta [u, v][u, v]^T \leftarrow A_j(S_j + e_je_j^T) + \sum w\eta
  [u, v][u, v]^T`, and :math:`\pi_j = N_j / M` with the total mass
  :math:`M = \sum_i w_i + \sum_j A_j`.  This is EM for the objective
  :math:`F = \sum_i w_i\log p(\theta_i, \rho_i) + \sum_j A_j[\log\pi_j +
  \log\mathcal N(a_j; \mu_j, \Sigma_j) - \tfrac12\mathrm{tr}(\Sigma_j^{-1}S_j)]`
  (the old data's complete-data log-likelihood added); with every
  :math:`A_j = 0` it is plain EM and :math:`F` the log-likelihood;
* removal of components with :math:`N_j / M` below ``min_weight`` or
  :math:`N_j` below ``min_count`` (their anchors leave :math:`M` with them),
  then renormalisation; stop when the objective per unit of sample weight,
  :math:`F / \sum_i w_i` (without anchors, the mean log-likelihood), moves
  less than ``tol``.

Per observation and component this is a few dozen flops and one ``exp`` per
winding, with no temporaries but a block's: the NumPy version spends ~40
array passes on the same term.  The E-step takes :data:`_BLOCK` observations
at a time (:func:`_block_e_step`), each of its steps a loop over the block
for one component and winding, with no branch and with
:func:`~cliffmap.fit.exp_kernel.squared_exp`, so that it compiles to vector
instructions (captured EM of 24 Aug: 0.39 → 0.28 s before the merging,
0.30 → 0.20 s after it, against one observation at a time with
:func:`~cliffmap.fit.exp_kernel.table_exp`).  Each component sums its own
winding range :math:`k = -W_j..W_j` (:func:`cliffmap.swgmm.winding_range` of
its own :math:`\sigma_{j\theta}`, rather than the widest component's): a
third fewer ``exp`` on a day of pedestrians, and a term left out is below
``tol_wind`` of its component's mass, as in the NumPy version.

Compiled with the floating-point liberties ``contract`` (fused multiply-add),
``arcp`` (division by a reciprocal) and ``nsz``, not reassociation (the
moments are summed lane by lane, so their order does not depend on the
vector width): within 2e-12 of the NumPy version on every location of 24 Aug.

Locations are independent and run in parallel on Numba's threads
(:func:`numba.set_num_threads`), dealt round-robin (:func:`em_segments`);
each is computed by one thread in the same order whatever the number of
threads, so the results are bit-identical.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from cliffmap.fit._jit import njit
from cliffmap.fit.exp_kernel import squared_exp

__all__ = ["em_segments", "segment_at", "winding_count"]

_TWO_PI = 2.0 * math.pi

#: Terms below exp(-40) ≈ 4e-18 of the largest of an observation are set to 0:
#: added to a sum ≥ 1 they would not change it.
_NEGLIGIBLE = -40.0

#: Observations whose E-step is computed together (:func:`_block_e_step`).
_BLOCK = 64


@njit()
def winding_count(variance: float, z: float, max_winding: int) -> int:
    """:func:`cliffmap.swgmm.winding_range` of one σθ² (scalar)."""
    sigma = math.sqrt(max(variance, 0.0))
    if not math.isfinite(sigma):
        return max_winding
    return min(max(math.ceil((z * sigma / math.pi - 1.0) / 2.0), 0), max_winding)


@njit(fastmath={"contract", "nsz", "arcp"})
def _block_e_step(
    observations: tuple,
    start: int,
    count: int,
    components: tuple,
    work: tuple,
    lanes: NDArray,
) -> float:
    r"""E-step of observations ``start .. start + count``: their summed weighted log-likelihood.

    ``observations`` is ``(θ, ρ, weight)``, ``components`` ``(size, μ, a, b,
    c, norm, W)`` (:math:`\Sigma^{-1} = [[a, b], [b, c]]`, ``norm`` the log
    of the weight over the normaliser, ``W`` the windings); ``work`` holds the
    block's residuals, terms and sums.  Each step is a loop over the block's
    observations with no branch, for one component and winding at a time,
    which compiles to vector instructions (with :func:`squared_exp`): the
    terms :math:`\ell_{ijk}` and each observation's largest, then
    :math:`e^{\ell_{ijk} - \max}` and the per-component sums, then the
    responsibilities' weighted moments, added lane by lane to ``lanes``
    (J, 6, block): they are summed over the lanes after the last block, so
    that the order of the additions does not depend on the vector width.
    """
    theta, rho, sw = observations
    size, mu, a, b, c, norm, n_wind = components
    delta, v, terms, sums, peak, point = work
    for i in range(count):
        peak[i] = -np.inf
    t = 0
    for j in range(size):
        for i in range(count):
            d = theta[start + i] - mu[j, 0] + math.pi
            delta[j, i] = d - _TWO_PI * math.floor(d / _TWO_PI) - math.pi
            v[j, i] = rho[start + i] - mu[j, 1]
        for k in range(2 * n_wind[j] + 1):
            shift = _TWO_PI * (k - n_wind[j])
            for i in range(count):
                u = delta[j, i] + shift
                constant = norm[j] - 0.5 * c[j] * v[j, i] * v[j, i]
                term = constant - 0.5 * (a[j] * u + 2.0 * b[j] * v[j, i]) * u
                terms[t, i] = term
                peak[i] = max(peak[i], term)
            t += 1
    for i in range(count):
        point[i] = 0.0
    t = 0
    for j in range(size):
        for i in range(count):
            sums[j, 0, i], sums[j, 1, i], sums[j, 2, i] = 0.0, 0.0, 0.0
        for k in range(2 * n_wind[j] + 1):
            shift = _TWO_PI * (k - n_wind[j])
            for i in range(count):
                x = terms[t, i] - peak[i]
                e = squared_exp(x) if x > _NEGLIGIBLE else 0.0
                u = delta[j, i] + shift
                sums[j, 0, i] += e
                sums[j, 1, i] += e * u
                sums[j, 2, i] += e * u * u
            t += 1
        for i in range(count):
            point[i] += sums[j, 0, i]
    ll = 0.0
    for i in range(count):
        ll += sw[start + i] * (math.log(point[i]) + peak[i])
        point[i] = sw[start + i] / point[i]  # now each observation's scale
    for j in range(size):
        for i in range(count):
            e_sum, eu, vv = sums[j, 0, i] * point[i], sums[j, 1, i] * point[i], v[j, i]
            lanes[j, 0, i] += e_sum
            lanes[j, 1, i] += eu
            lanes[j, 2, i] += e_sum * vv
            lanes[j, 3, i] += sums[j, 2, i] * point[i]
            lanes[j, 4, i] += eu * vv
            lanes[j, 5, i] += e_sum * vv * vv
    return ll


@njit(fastmath={"contract", "nsz", "arcp"})
def _em_one(
    location: tuple,
    size: int,
    max_iter: int,
    tol: float,
    reg_covar: float,
    min_weight: float,
    min_count: float,
    prior_dof: float,
    prior_cov: NDArray,
    anchor_mass: NDArray,
    anchor_mean: NDArray,
    anchor_scatter: NDArray,
    z: float,
    max_winding: int,
    mass: NDArray,
    history: NDArray,
) -> tuple[float, int, int]:
    r"""EM at one location, in place on its mixture and the anchors (live components first).

    ``location`` is its ``(θ, ρ, weight, π, μ, Σ)`` (:func:`segment_at`).

    One pass over the observations per iteration, a block at a time
    (:func:`_block_e_step`): the E-step's terms of an observation are turned
    into responsibilities at once and added to the weighted moments of the
    residuals about the current means,
    :math:`N_j, \sum\eta u, \sum\eta v, \sum\eta u^2, \sum\eta uv, \sum\eta v^2`
    (:math:`v = \rho - \mu_{j\rho}`); the anchors' moments about the same
    means are added to them, and the M-step reads the new means and the
    scatter about them off these sums (:math:`\Sigma = E[dd^T] - E[d]E[d]^T`).
    The anchors are compacted with the components they belong to; ``mass``
    receives :math:`N_j` of the last M-step (:math:`\pi_j` times the total
    mass before any), ``history`` the objective at each E-step, as far as
    it is long.
    """
    theta, rho, sw, w, mu, cov = location
    n = theta.size
    n_comp = w.shape[0]
    batch = 0.0
    for i in range(n):
        batch += sw[i]
    anchored = 0.0
    for j in range(size):
        anchored += anchor_mass[j]
    total = batch + anchored
    wsum = 0.0
    for j in range(size):
        wsum += w[j]
    for j in range(size):
        w[j] /= wsum
        mass[j] = w[j] * total
    a, b, c, norm = np.empty(n_comp), np.empty(n_comp), np.empty(n_comp), np.empty(n_comp)
    n_wind = np.empty(n_comp, dtype=np.int64)
    # moments per component: N, Σηu, Σηv, Σηu², Σηuv, Σηv²; per lane of a block
    moments = np.empty((n_comp, 6))
    lanes = np.empty((n_comp, 6, _BLOCK))
    # a block's residuals δ and v, terms, sums Ση, Σηu, Σηu² per component, peaks and densities
    delta, v = np.empty((n_comp, _BLOCK)), np.empty((n_comp, _BLOCK))
    terms = np.empty((n_comp, _BLOCK))
    sums = np.empty((n_comp, 3, _BLOCK))
    peak, point = np.empty(_BLOCK), np.empty(_BLOCK)
    previous = -np.inf
    ll = -np.inf
    for iteration in range(max_iter + 1):
        for j in range(size):
            n_wind[j] = winding_count(cov[j, 0, 0], z, max_winding)
            det = cov[j, 0, 0] * cov[j, 1, 1] - cov[j, 0, 1] * cov[j, 0, 1]
            a[j] = cov[j, 1, 1] / det
            b[j] = -cov[j, 0, 1] / det
            c[j] = cov[j, 0, 0] / det
            norm[j] = math.log(w[j]) - math.log(_TWO_PI) - 0.5 * math.log(det)
        n_terms = 0
        for j in range(size):
            n_terms += 2 * n_wind[j] + 1
        if n_terms > terms.shape[0]:
            terms = np.empty((n_terms, _BLOCK))
        for j in range(size):
            for k in range(6):
                for i in range(_BLOCK):
                    lanes[j, k, i] = 0.0
        components = (size, mu, a, b, c, norm, n_wind)
        work = (delta, v, terms, sums, peak, point)
        ll = 0.0
        for start in range(0, n, _BLOCK):
            ll += _block_e_step(
                (theta, rho, sw), start, min(_BLOCK, n - start), components, work, lanes
            )
        for j in range(size):
            for k in range(6):
                summed = 0.0
                for i in range(_BLOCK):
                    summed += lanes[j, k, i]
                moments[j, k] = summed
        # the anchors: their complete-data log-likelihood and moments about the current means
        for j in range(size):
            mass_j = anchor_mass[j]
            if mass_j > 0.0:
                d = anchor_mean[j, 0] - mu[j, 0] + math.pi
                e_u = d - _TWO_PI * math.floor(d / _TWO_PI) - math.pi
                e_v = anchor_mean[j, 1] - mu[j, 1]
                m00 = anchor_scatter[j, 0, 0] + e_u * e_u
                m01 = anchor_scatter[j, 0, 1] + e_u * e_v
                m11 = anchor_scatter[j, 1, 1] + e_v * e_v
                ll += mass_j * (norm[j] - 0.5 * (a[j] * m00 + 2.0 * b[j] * m01 + c[j] * m11))
                moments[j, 0] += mass_j
                moments[j, 1] += mass_j * e_u
                moments[j, 2] += mass_j * e_v
                moments[j, 3] += mass_j * m00
                moments[j, 4] += mass_j * m01
                moments[j, 5] += mass_j * m11
        if iteration < history.size:
            history[iteration] = ll
        ll /= batch
        if abs(ll - previous) < tol or iteration == max_iter:
            break
        previous = ll
        # M-step (eqs. 9-11 on residuals), dropping components below the floors
        any_kept = False
        best = 0
        for j in range(size):
            if moments[j, 0] > moments[best, 0]:
                best = j
            n_j = moments[j, 0]
            if n_j / total >= min_weight and n_j >= min_count:
                any_kept = True
        kept = 0
        for j in range(size):
            n_j = moments[j, 0]
            if not (
                (n_j / total >= min_weight and n_j >= min_count) or (not any_kept and j == best)
            ):
                continue
            shift = moments[j, 1] / n_j
            dv = moments[j, 2] / n_j
            w[kept] = n_j / total
            mass[kept] = n_j
            anchor_mass[kept] = anchor_mass[j]
            anchor_mean[kept, 0], anchor_mean[kept, 1] = anchor_mean[j, 0], anchor_mean[j, 1]
            for r in range(2):
                for q in range(2):
                    anchor_scatter[kept, r, q] = anchor_scatter[j, r, q]
            t = mu[j, 0] + shift
            mu[kept, 0] = t - _TWO_PI * math.floor(t / _TWO_PI)
            if mu[kept, 0] >= _TWO_PI:
                mu[kept, 0] = 0.0
            mu[kept, 1] = mu[j, 1] + dv
            if prior_dof > 0.0:
                # MAP under an inverse-Wishart prior: (scatter + ν Σ0) / (N_j + ν)
                scale = 1.0 / (n_j + prior_dof)
                s00 = moments[j, 3] - n_j * shift * shift
                s01 = moments[j, 4] - n_j * shift * dv
                s11 = moments[j, 5] - n_j * dv * dv
                cov[kept, 0, 0] = (s00 + prior_dof * prior_cov[0, 0]) * scale + reg_covar
                cov[kept, 0, 1] = (s01 + prior_dof * prior_cov[0, 1]) * scale
                cov[kept, 1, 1] = (s11 + prior_dof * prior_cov[1, 1]) * scale + reg_covar
            else:
                cov[kept, 0, 0] = moments[j, 3] / n_j - shift * shift + reg_covar
                cov[kept, 0, 1] = moments[j, 4] / n_j - shift * dv
                cov[kept, 1, 1] = moments[j, 5] / n_j - dv * dv + reg_covar
            cov[kept, 1, 0] = cov[kept, 0, 1]
            kept += 1
        if kept < size:
            wsum = 0.0
            for j in range(kept):
                wsum += w[j]
            for j in range(kept):
                w[j] /= wsum
            anchored = 0.0
            for j in range(kept):
                anchored += anchor_mass[j]
            total = batch + anchored
            for j in range(kept, size):
                w[j] = 0.0
                mass[j] = 0.0
                anchor_mass[j] = 0.0
                mu[j, 0] = 0.0
                mu[j, 1] = 0.0
                cov[j, 0, 0] = 1.0
                cov[j, 0, 1] = 0.0
                cov[j, 1, 0] = 0.0
                cov[j, 1, 1] = 1.0
            size = kept
            previous = -np.inf
    return ll, size, iteration


@njit()
def segment_at(data: tuple, mixtures: tuple, loc: int) -> tuple:
    """Location ``loc``'s observations ``(θ, ρ, weight)`` and padded mixture ``(π, μ, Σ)`` (views).

    ``data`` is ``(theta, rho, sw, starts)``: every location's observations,
    location ``l``'s at ``starts[l]:starts[l+1]``; ``mixtures`` is ``(weights,
    means, covariances, size)`` of shapes (L, J), (L, J, 2), (L, J, 2, 2), (L,).
    """
    theta, rho, sw, starts = data
    s, e = starts[loc], starts[loc + 1]
    return theta[s:e], rho[s:e], sw[s:e], mixtures[0][loc], mixtures[1][loc], mixtures[2][loc]


@njit(parallel=True)
def em_segments(
    data: tuple,
    mixtures: tuple,
    max_iter: int,
    tol: float,
    reg_covar: float,
    min_weight: float,
    min_count: float,
    prior: tuple,
    anchors: tuple,
    z: float,
    max_winding: int,
    mass: NDArray,
    history: NDArray,
    threads: int,
) -> tuple[NDArray, NDArray]:
    """:func:`_em_one` at every location, in place on the padded ``mixtures`` (:func:`segment_at`).

    ``prior`` is ``(prior_dof, prior_cov)``, ``anchors`` ``(anchor_mass,
    anchor_mean, anchor_scatter)``, each per location.  Returns the objective
    per unit of sample weight of each location at its fitted parameters
    (without anchors, the mean log-likelihood) and the number of EM
    iterations (M-steps) it ran; the mixtures' ``size`` is updated to the
    surviving components, the anchors are compacted with them, ``mass``
    (L, J) receives their masses :math:`N_j` and ``history`` (L, H) the
    objective :math:`F` itself at the first H E-steps.  With ``max_iter=0``
    nothing is fitted: the objective under the given mixtures is returned.

    Location ``l`` goes to worker ``l mod threads`` (``threads``:
    :func:`numba.get_num_threads`, which a cached kernel cannot call):
    ``prange`` gives each thread one contiguous block of its range whatever
    :func:`numba.parallel_chunksize` says, and busy locations lie side by side
    on a grid, so blocks of locations left one thread with most of the work
    (captured 24 Aug EM: 0.77 s against 0.69 s dealt round-robin).
    """
    prior_dof, prior_cov = prior
    anchor_mass, anchor_mean, anchor_scatter = anchors
    size = mixtures[3]
    ll = np.empty(size.size)
    n_iter = np.empty(size.size, dtype=np.int64)
    for thread in numba.prange(threads):
        for loc in range(thread, size.size, threads):
            ll[loc], size[loc], n_iter[loc] = _em_one(
                segment_at(data, mixtures, loc),
                size[loc],
                max_iter,
                tol,
                reg_covar,
                min_weight,
                min_count,
                prior_dof[loc],
                prior_cov[loc],
                anchor_mass[loc],
                anchor_mean[loc],
                anchor_scatter[loc],
                z,
                max_winding,
                mass[loc],
                history[loc],
            )
    return ll, n_iter
