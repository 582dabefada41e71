"""Straightforward implementations kept as test oracles (and for the benchmarks).

Written for clarity, not speed, the way the original CLiFF-map code works:
mean shift moves every point against every other point (O(n²) per
iteration), EM works in probability space.  The fast library versions must
agree with these.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2 * np.pi


def wrapped(d):
    return (d + np.pi) % TWO_PI - np.pi


def mean_shift_per_point(theta, rho, bandwidth, *, windings=1, tol=1e-4, max_iter=500):
    """Exact mean shift from every observation; returns the converged positions."""
    ht, hr = bandwidth
    pos = np.column_stack([theta, rho]).astype(float)
    offsets = TWO_PI * np.arange(-windings, windings + 1)
    for _ in range(max_iter):
        d = wrapped(theta[None, :] - pos[:, :1])  # (n, n)
        k = np.exp(-0.5 * ((d[..., None] + offsets) / ht) ** 2).sum(-1)
        k *= np.exp(-0.5 * ((rho[None, :] - pos[:, 1:]) / hr) ** 2)
        new_t = np.arctan2(k @ np.sin(theta), k @ np.cos(theta)) % TWO_PI
        new_r = (k @ rho) / k.sum(1)
        step = np.hypot(wrapped(new_t - pos[:, 0]) / ht, (new_r - pos[:, 1]) / hr)
        pos = np.column_stack([new_t, new_r])
        if step.max() < tol:
            break
    return pos


def modes_of(positions, bandwidth, radius=1.0):
    """Group converged positions closer than ``radius`` bandwidths."""
    modes = []
    for p in positions:
        if not any(
            np.hypot(wrapped(p[0] - m[0]) / bandwidth[0], (p[1] - m[1]) / bandwidth[1]) < radius
            for m in modes
        ):
            modes.append(p)
    return np.array(modes)


def swgmm_pdf_loop(X, weights, means, covs, windings=5, truncated=True):
    """Density by the definition: explicit sum over components and windings.

    ``truncated``: each component renormalised to ρ ≥ 0 (divided by its mass
    there, Φ(μ_ρ/σ_ρ)), and 0 at ρ < 0.
    """
    from scipy.stats import norm as normal

    X = np.atleast_2d(X)
    out = np.zeros(len(X))
    for w, mu, cov in zip(weights, means, covs, strict=True):
        inv = np.linalg.inv(cov)
        norm = 1.0 / (TWO_PI * np.sqrt(np.linalg.det(cov)))
        if truncated:
            norm /= normal.cdf(mu[1] / np.sqrt(cov[1][1]))
        for k in range(-windings, windings + 1):
            d = X - mu + np.array([TWO_PI * k, 0.0])
            out += w * norm * np.exp(-0.5 * np.einsum("ni,ij,nj->n", d, inv, d))
    if truncated:
        out[X[:, 1] < 0] = 0.0
    return out


def em_probability_space(X, weights, means, covs, *, n_iter=50, windings=2):
    """EM as in the original code: responsibilities as probabilities (eqs. 8–11)."""
    w, mu, cov = (np.array(a, dtype=float) for a in (weights, means, covs))
    offsets = TWO_PI * np.arange(-windings, windings + 1)
    for _ in range(n_iter):
        r = np.zeros((len(X), len(w), offsets.size))
        for j in range(len(w)):
            inv = np.linalg.inv(cov[j])
            norm = 1.0 / (TWO_PI * np.sqrt(np.linalg.det(cov[j])))
            for m, off in enumerate(offsets):
                d = X - mu[j] + np.array([off, 0.0])
                r[:, j, m] = w[j] * norm * np.exp(-0.5 * np.einsum("ni,ij,nj->n", d, inv, d))
        r /= r.sum(axis=(1, 2), keepdims=True)
        for j in range(len(w)):
            nj = r[:, j].sum()
            unwrapped = X[:, None, :] + np.stack([offsets, np.zeros_like(offsets)], -1)[None]
            mean = (r[:, j, :, None] * unwrapped).sum((0, 1)) / nj
            d = unwrapped - mean
            cov[j] = np.einsum("nk,nki,nkj->ij", r[:, j], d, d) / nj
            mu[j] = [mean[0] % TWO_PI, mean[1]]
            w[j] = nj / len(X)
    return w, mu, cov


def reference_fit(X, *, em_iter=50):
    """The original pipeline on one location: per-point mean shift, then probability-space EM.

    Modes closer than one bandwidth are one cluster; clusters of one point are
    dropped; each remaining cluster starts EM at its moments.  Returns
    ``(weights, means, covariances, number of modes)``.
    """
    from oracles import silverman_bandwidth

    h = silverman_bandwidth(X[:, 0], X[:, 1])
    positions = mean_shift_per_point(X[:, 0], X[:, 1], h)
    modes = modes_of(positions, h)
    d = np.hypot(
        wrapped(positions[:, None, 0] - modes[None, :, 0]) / h[0],
        (positions[:, None, 1] - modes[None, :, 1]) / h[1],
    )
    labels = d.argmin(1)
    w, mu, cov = [], [], []
    for c in range(len(modes)):
        member = X[labels == c]
        if len(member) < 2:
            continue
        t = np.arctan2(np.sin(member[:, 0]).mean(), np.cos(member[:, 0]).mean()) % TWO_PI
        centred = np.column_stack([wrapped(member[:, 0] - t), member[:, 1] - member[:, 1].mean()])
        w.append(len(member))
        mu.append([t, member[:, 1].mean()])
        cov.append(centred.T @ centred / len(member) + np.diag(h**2))
    w, mu, cov = em_probability_space(X, np.array(w) / sum(w), mu, cov, n_iter=em_iter)
    return w, mu, cov, len(modes)
