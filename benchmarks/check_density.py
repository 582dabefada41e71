"""Does a built map's density integrate to one, and do its samples have ρ ≥ 0?

    python benchmarks/check_density.py [--day 24Aug | --example] [--data-dir DIR]
        [--samples 20000] [--seed 0]

Builds ``cliffmap.build_map(cliffmap.read(FILE), step=0.5, radius=0.5)`` with
the default estimator, then at every fitted location:

Integral
    ∫₀^∞ ∫₀^{2π} p(θ, ρ) dθ dρ of the location's density as the package
    evaluates it (``cliffmap.swgmm.pdf``: each semi-wrapped normal truncated at
    ρ = 0 and renormalised), as the weighted sum of its components' integrals,
    each by a tensor rule on a grid fitted to the component (:func:`integrate`):
    in θ the periodic midpoint rule (spectrally accurate for a smooth periodic
    integrand) at a quarter of its conditional standard deviation σθ|ρ; in ρ
    composite 8-point Gauss-Legendre on panels one σρ|θ wide, over
    [0, μρ + 12 σρ].  The same integral on a grid twice as fine in each
    direction bounds the rule's own error.
Samples
    ``CliffMap.sample`` at the location (``--samples`` draws): every ρ ≥ 0 and
    θ in [0, 2π); the samples' mean speed against the grid's ∫ρ p, as a
    z-score (a sampler drawing from another density shows up there).
Truncation
    The mass the untruncated normals put below ρ = 0, 1 − Φ(μρ/σρ)
    (``cliffmap.swgmm.log_speed_mass``), per component and per location
    (Σ_j π_j (1 − Φ_j)), for the default method and for ``method="paper"``
    (whose map is built too); per location also by its mean speed Σ_j π_j μρ_j
    and by its number of moving observations.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

import cliffmap
from cliffmap import swgmm

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TAU = 2.0 * np.pi
GL_NODES, GL_WEIGHTS = np.polynomial.legendre.leggauss(8)


def grid(
    means: np.ndarray, covariances: np.ndarray, refine: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """θ and ρ nodes and weights of the tensor rule for one location's components.

    Parameters
    ----------
    means : ndarray, shape (J, 2)
    covariances : ndarray, shape (J, 2, 2)
    refine : float
        Divides both spacings.

    Returns
    -------
    theta, theta_weight, rho, rho_weight : ndarray
    """
    c00, c01, c11 = covariances[:, 0, 0], covariances[:, 0, 1], covariances[:, 1, 1]
    sd_theta_given_rho = np.sqrt(c00 - c01**2 / c11)
    sd_rho_given_theta = np.sqrt(c11 - c01**2 / c00)
    n_theta = int(np.ceil(TAU / (sd_theta_given_rho.min() / 4.0 / refine)))
    theta = (np.arange(n_theta) + 0.5) * TAU / n_theta
    theta_weight = np.full(n_theta, TAU / n_theta)
    top = float(np.max(means[:, 1] + 12.0 * np.sqrt(c11)))
    n_panels = int(np.ceil(top / (sd_rho_given_theta.min() / refine)))
    edges = np.linspace(0.0, top, n_panels + 1)
    half = 0.5 * np.diff(edges)
    rho = ((edges[:-1] + half)[:, None] + half[:, None] * GL_NODES[None, :]).ravel()
    rho_weight = (half[:, None] * GL_WEIGHTS[None, :]).ravel()
    return theta, theta_weight, rho, rho_weight


def integrate(
    weights: np.ndarray,
    means: np.ndarray,
    covariances: np.ndarray,
    refine: float = 1.0,
    chunk: int = 1 << 15,
) -> tuple[float, float, int]:
    """∫∫ p dθ dρ and ∫∫ ρ p dθ dρ of one location's truncated SWGMM.

    The mixture's integrals are :math:`\sum_j \pi_j` times its components',
    each on a tensor grid fitted to that component (:func:`grid`): one grid
    for all, at the narrowest component's spacing over the widest one's
    range, would evaluate the broad undirected components on a needlessly
    fine grid (hundreds of millions of points for a day).

    Returns
    -------
    mass : float
    mean_speed : float
    n_points : int
        Grid points evaluated.
    """
    mass = first = 0.0
    n_points = 0
    for j in range(weights.size):
        mean, cov = means[j : j + 1], covariances[j : j + 1]
        theta, w_theta, rho, w_rho = grid(mean, cov, refine)
        # a block of whole ρ rows at a time: each evaluation is one vectorised pdf call
        rows = max(1, chunk // theta.size)
        for start in range(0, rho.size, rows):
            r, wr = rho[start : start + rows], w_rho[start : start + rows]
            points = np.column_stack([np.tile(theta, r.size), np.repeat(r, theta.size)])
            p = swgmm.pdf(points, np.ones(1), mean, cov).reshape(r.size, theta.size)
            along = p @ w_theta
            mass += weights[j] * float(along @ wr)
            first += weights[j] * float(along @ (wr * r))
        n_points += theta.size * rho.size
    return mass, first, n_points


def fitted(flow_map: cliffmap.CliffMap) -> np.ndarray:
    """Indices of the locations with a distribution."""
    return np.flatnonzero(flow_map.dataset["n_components"].to_numpy() > 0)


def truncation(flow_map: cliffmap.CliffMap) -> dict[str, float]:
    """Mass below ρ = 0 of the untruncated normals: per component and per location."""
    at = fitted(flow_map)
    w, mu, cov = flow_map.components_at(at)
    live = w > 0
    below = np.zeros_like(w)
    below[live] = -np.expm1(swgmm.log_speed_mass(mu[live], cov[live]))
    per_location = (w * below).sum(axis=1)
    return {
        "components": int(live.sum()),
        "component_mean": float(below[live].mean()),
        "component_max": float(below[live].max()),
        "components_over_1pct": int((below[live] > 0.01).sum()),
        "location_mean": float(per_location.mean()),
        "location_max": float(per_location.max()),
        "locations_over_1pct": int((per_location > 0.01).sum()),
        "locations": int(at.size),
        "by_speed": _breakdown(
            per_location,
            (w * np.where(live, mu[..., 1], 0.0)).sum(axis=1),
            (0.0, 0.5, 1.0, np.inf),
            "m/s",
        ),
        "by_count": _breakdown(
            per_location,
            flow_map.dataset["n_moving"].to_numpy()[at],
            (0, 50, 200, 1000, np.inf),
            "obs",
        ),
    }


def _breakdown(values: np.ndarray, by: np.ndarray, edges: tuple, unit: str) -> str:
    """Mean of ``values`` per interval of ``by``, as text."""
    parts = []
    for lo, hi in itertools.pairwise(edges):
        inside = (by >= lo) & (by < hi)
        if inside.any():
            parts.append(f"[{lo:g}, {hi:g}) {unit}: {values[inside].mean():.2e} ({inside.sum()})")
    return "; ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--day", default="24Aug", help="Edinburgh day under --data-dir")
    parser.add_argument("--example", action="store_true", help="the bundled day instead")
    parser.add_argument("--data-dir", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    path = (
        cliffmap.example_path()
        if args.example
        else args.data_dir / "edinburgh-forum" / f"tracks.{args.day}.txt"
    )
    observations = cliffmap.read(path)
    started = time.perf_counter()
    flow_map = cliffmap.build_map(observations, step=0.5, radius=0.5)
    built = time.perf_counter() - started
    at = fitted(flow_map)
    print(
        f"{path.name}: {len(observations)} observations, {at.size} fitted locations "
        f"of {flow_map.n_locations}, built in {built:.1f} s"
    )

    started = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    mass, fine, mean_grid, n_points = (np.empty(at.size) for _ in range(4))
    weight_sum, rho_min, theta_ok, z = (np.empty(at.size) for _ in range(4))
    for k, location in enumerate(at):
        w, mu, cov = flow_map.mixture(location)
        weight_sum[k] = w.sum()
        mass[k], first, n_points[k] = integrate(w, mu, cov)
        mean_grid[k] = first / mass[k]
        fine[k], _, _ = integrate(w, mu, cov, refine=2.0)
        X = flow_map.sample(flow_map.x[location], flow_map.y[location], args.samples, rng)
        rho_min[k] = X[:, 1].min()
        theta_ok[k] = np.all((X[:, 0] >= 0) & (X[:, 0] < TAU))
        z[k] = (X[:, 1].mean() - mean_grid[k]) / (X[:, 1].std() / np.sqrt(args.samples))
    seconds = time.perf_counter() - started
    error = np.abs(mass - 1.0)
    worst = int(np.argmax(error))
    w, mu, cov = flow_map.mixture(at[worst])
    print(
        f"integration: {seconds:.1f} s, {int(n_points.sum())} grid points "
        f"(median {int(np.median(n_points))} per location, at 1x; 2x refined too)"
    )
    print(
        f"|integral - 1|: max {error.max():.2e} (location {at[worst]} at "
        f"x={flow_map.x[at[worst]]}, y={flow_map.y[at[worst]]}, {w.size} components, "
        f"integral {mass[worst]:.9f}), median {np.median(error):.2e}; "
        f"over 1e-3: {int((error > 1e-3).sum())} of {at.size}"
    )
    print(
        f"rule error |1x - 2x|: max {np.abs(mass - fine).max():.2e}; "
        f"max |2x integral - 1| {np.abs(fine - 1).max():.2e}"
    )
    print(f"weights sum to 1: max |sum - 1| {np.abs(weight_sum - 1).max():.2e}")
    print(
        f"samples ({args.samples} per location, CliffMap.sample): min rho {rho_min.min():.3g}, "
        f"negative at {int((rho_min < 0).sum())} locations, theta in [0, 2pi) at "
        f"{int(theta_ok.sum())} of {at.size}; mean-speed z-score vs the grid: "
        f"mean {z.mean():.3f}, sd {z.std():.3f}, max |z| {np.abs(z).max():.2f}, "
        f"share |z| > 3: {np.mean(np.abs(z) > 3):.4f} (0.0027 expected)"
    )

    paper = cliffmap.build_map(observations, step=0.5, radius=0.5, method="paper")
    for name, m in (("shrinkage (default)", flow_map), ("paper", paper)):
        t = truncation(m)
        print(
            f"mass below rho = 0, {name}: {t['components']} components at "
            f"{t['locations']} locations; per component mean {t['component_mean']:.2e}, "
            f"max {t['component_max']:.2e}, {t['components_over_1pct']} over 1 %; "
            f"per location (weighted) mean {t['location_mean']:.2e}, "
            f"max {t['location_max']:.2e}, {t['locations_over_1pct']} over 1 %"
        )
        print(f"  per location, by mean speed: {t['by_speed']}")
        print(f"  per location, by moving observations: {t['by_count']}")


if __name__ == "__main__":
    main()
