"""Benchmark of the marginal particle filter: exact O(N^2) and fast steps.

``run() -> dict`` times one step of :class:`pfslam.filters.marginal.MarginalParticleFilter` on a
1-D linear-Gaussian model whose proposal (the optimal one, variance doubled) differs from the
transition, so that both mixture sums are computed:

* exact, ``N = 10,000`` (``2 N^2 = 2e8`` kernel terms), target <= 0.5 s;
* fast, ``N = 100,000``, target <= 1 s, with the relative error of the normalized weights
  against the exact weights of the *same* particles (same seed), target <= 1e-3.  The exact
  sums over all ``10^5`` sources are computed for a random subset of ``n_check`` particles (the
  full check costs ~``2e10`` terms; ``full_check=True`` does it), and the normalization's error
  is bounded by the largest per-particle error the fast method guarantees.

The fast step is timed and checked twice: in 1-D and in 3-D (a pose-sized state, correlated
process noise).  Also an exact 3-D Gaussian sum (``N = M = 10,000``) and the fast 3-D one at
``N = 100,000``.
Best of ``repeats`` after a warm-up; wall-clock and thread CPU time (one core).

Run ``python benchmarks/bench_marginal.py`` to print the results.
"""

from __future__ import annotations

import json
import time

import numpy as np

from pfslam.filters import ParticleState
from pfslam.filters.kernels_n2 import GaussianKernel, gaussian_log_kernel_sum
from pfslam.filters.marginal import LinearGaussianModel, MarginalParticleFilter, marginal_log_weights


class _Inflated(LinearGaussianModel):
    """The optimal proposal with its variance doubled (so the two sums do not cancel)."""

    def proposal(self, particles, control, y):
        k = super().proposal(particles, control, y)
        return GaussianKernel(k.means, 2.0 * k.cov)


def _model() -> _Inflated:
    return _Inflated([[0.9]], [[1.0]], [[1.0]], [[0.5]], [0.0], [[2.0]])


def _model3() -> _Inflated:
    """3-D (a pose-sized state): correlated process noise, two of the three coordinates observed."""
    Q = np.array([[1.0, 0.3, 0.0], [0.3, 0.7, 0.1], [0.0, 0.1, 0.5]])
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return _Inflated(0.9 * np.eye(3), Q, H, 0.5 * np.eye(3), np.zeros(3), 2.0 * np.eye(3))


def _best_of(fn, repeats: int) -> tuple[float, float, object]:
    wall = cpu = np.inf
    out = None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        out = fn()
        c1, t1 = time.thread_time(), time.perf_counter()
        wall, cpu = min(wall, t1 - t0), min(cpu, c1 - c0)
    return wall, cpu, out


def _state(n: int, seed: int, dim: int = 1) -> ParticleState:
    rng = np.random.default_rng(seed)
    return ParticleState.initial(rng.normal(size=(n, dim)) * 1.5, rng.normal(size=n) * 0.3)


def _fast_step(model, y, dim, n_fast, seed, repeats, n_check, full_check, rtol, tag) -> dict:
    """Time a fast MPF step with ``n_fast`` particles; check its weights against exact sums."""
    out: dict = {}
    pff = MarginalParticleFilter(model, method="fast", rtol=rtol)
    st = _state(n_fast, seed + 1, dim)
    pff.step(_state(100, 1, dim), None, y, np.random.default_rng(0))
    wall, cpu, fast = _best_of(lambda: pff.step(st, None, y, np.random.default_rng(seed)), repeats)
    out[f"fast_step{tag}_s"] = round(wall, 4)
    out[f"fast_step{tag}_cpu_s"] = round(cpu, 4)
    out[f"fast{tag}_target_s"] = 1.0

    # exact weights of the same particles (same seed -> same components and particles)
    s = pff.draw(st, None, y, np.random.default_rng(seed))
    np.testing.assert_array_equal(s.particles, fast.particles)
    lg = model.log_likelihood(s.particles, y)
    rng = np.random.default_rng(seed + 2)
    sub = np.arange(n_fast) if full_check else np.sort(rng.choice(n_fast, size=n_check, replace=False))
    t0 = time.perf_counter()
    lp = s.transition.log_sum(s.particles[sub], s.prev_logw, method="exact")
    lq = s.proposal.log_sum(s.particles[sub], s.log_lam, method="exact")
    out[f"exact_check{tag}_s"] = round(time.perf_counter() - t0, 2)
    lp_f = s.transition.log_sum(s.particles, s.prev_logw, method="fast", rtol=rtol)
    lq_f = s.proposal.log_sum(s.particles, s.log_lam, method="fast", rtol=rtol)
    # unnormalized log-weights on the subset: fast vs exact
    du = (lp_f[sub] - lq_f[sub]) - (lp - lq)
    out[f"checked_particles{tag}"] = int(sub.size)
    out[f"max_rel_err_unnormalized{tag}"] = float(np.abs(np.expm1(du)).max())
    if full_check:
        lw_exact, _ = marginal_log_weights(lg, lp, lq)
        rel = float(np.abs(np.expm1(fast.logw - lw_exact)).max())
    else:
        # normalized weights: w_hat_i / w_i = exp(du_i) * (sum w / sum w_hat); the ratio of sums
        # lies between the extreme per-particle ratios, which the fast method bounds by
        # exp(+-2 (-log(1 - rtol))) for every particle
        e_all = 2.0 * -np.log1p(-rtol)
        rel = float(np.abs(np.expm1(np.abs(du).max() + e_all)).max())
    out[f"max_rel_weight_err{tag}"] = rel
    out[f"weight_err{tag}_target"] = 1e-3
    out[f"fast{tag}_ok"] = bool(cpu <= 1.0 and rel <= 1e-3)
    return out


def run(
    n_exact: int = 10_000,
    n_fast: int = 100_000,
    repeats: int = 3,
    seed: int = 0,
    n_check: int = 2000,
    full_check: bool = False,
    rtol: float = 1e-4,
) -> dict:
    """Time the steps and check the fast weights; returns a flat dict of figures."""
    model = _model()
    y = np.array([1.3])
    out: dict = {"n_exact": n_exact, "n_fast": n_fast, "rtol": rtol, "repeats": repeats}

    # exact step, N = 10^4
    pf = MarginalParticleFilter(model, method="exact")
    st = _state(n_exact, seed)
    pf.step(_state(100, 1), None, y, np.random.default_rng(0))  # compile / load caches
    wall, cpu, _ = _best_of(lambda: pf.step(st, None, y, np.random.default_rng(seed)), repeats)
    out["exact_step_s"] = round(wall, 4)
    out["exact_step_cpu_s"] = round(cpu, 4)
    out["exact_target_s"] = 0.5
    out["exact_ok"] = bool(cpu <= 0.5)

    # fast step, N = 10^5: 1-D, and 3-D (a pose-sized state)
    for tag, mdl, yy, dim in (("", model, y, 1), ("_3d", _model3(), np.array([1.3, -0.4, 0.2]), 3)):
        out.update(_fast_step(mdl, yy, dim, n_fast, seed, repeats, n_check, full_check, rtol, tag))
    # 3-D Gaussian sums
    r3 = np.random.default_rng(seed + 3)
    X = r3.normal(size=(n_exact, 3)) * 1.5
    Mu = r3.normal(size=(n_exact, 3)) * 1.5
    C = np.diag([1.0, 0.7, 0.5])
    lw = r3.normal(size=n_exact) * 0.3
    gaussian_log_kernel_sum(X[:10], Mu[:10], C, lw[:10])
    wall, cpu, ex3 = _best_of(lambda: gaussian_log_kernel_sum(X, Mu, C, lw), repeats)
    out["exact_sum_3d_s"] = round(wall, 4)
    out["exact_sum_3d_cpu_s"] = round(cpu, 4)
    fa3 = gaussian_log_kernel_sum(X, Mu, C, lw, method="fast", rtol=rtol)
    out["fast_sum_3d_max_log_err_10k"] = float(np.abs(fa3 - ex3).max())
    X5 = r3.normal(size=(n_fast, 3)) * 1.5
    Mu5 = r3.normal(size=(n_fast, 3)) * 1.5
    lw5 = r3.normal(size=n_fast) * 0.3
    gaussian_log_kernel_sum(X5[:10], Mu5[:10], C, lw5[:10], method="fast")
    wall, cpu, _ = _best_of(lambda: gaussian_log_kernel_sum(X5, Mu5, C, lw5, method="fast", rtol=rtol), 1)
    out["fast_sum_3d_100k_s"] = round(wall, 4)
    out["fast_sum_3d_100k_cpu_s"] = round(cpu, 4)
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
