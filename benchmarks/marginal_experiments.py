"""Experiments of docs/marginal.md: marginal vs path-space particle filters and scores.

Subcommands (each writes ``<out>/marginal_<name>.json`` and, where it draws, PNGs to ``--docs``):

``filters``
    Kitagawa's growth model (T = 100) and stochastic volatility (T = 1000): over ``--runs``
    seeded runs on one simulated data set per model, the variance of ``log p_hat(y_{1:T})`` and
    of the filtered means, for the bootstrap PF, Pitt & Shephard's auxiliary PF, the path-space
    PF with the adapted proposal, the MPF and the auxiliary MPF, at N = 100, 1000, 10000; and
    the work-normalized variances (variance x seconds per run, the equal-time comparison when
    the variance falls like 1/N).
``score``
    Variance over ``--runs`` seeds of the O(N) path-space and O(N^2) marginal score estimates of
    an AR(1) + noise model as ``t`` grows to 5000; power-law exponents fitted over t = 500..5000
    and plotted (Poyiadjis, Doucet & Singh 2011, Fig. 1).
``robot``
    Online estimation (recursive ML, marginal score, empirical-Fisher preconditioning) of the
    odometry noise ``alpha`` and the beam model's ``sigma_hit`` and mixing weights of a robot
    simulated in a room, from starting values 2x off, over 5000 steps.

Run ``python benchmarks/marginal_experiments.py filters --runs 200`` etc.  Everything is seeded.
The machine this was written on has 2 shared cores: run one subcommand at a time.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from pfslam.filters import AuxiliaryParticleFilter, ParticleFilter, ParticleState
from pfslam.filters.kernels_n2 import (
    GaussianKernel,
    ScalarGaussianKernel,
    quantize_variances,
)
from pfslam.filters.marginal import MarginalParticleFilter
from pfslam.filters.score import LinearGaussianAR1, MarginalScore, PathScore, PowerStep, recursive_mle
from pfslam.models.odometry_kernel import OdometryKernel

HERE = Path(__file__).resolve().parent
LOG_2PI = math.log(2 * math.pi)


def _log_normal(x, mean, var):
    return -0.5 * (LOG_2PI + np.log(var) + (x - mean) ** 2 / var)


# ============================================================================================
# models
# ============================================================================================


class Kitagawa:
    """x_t = x/2 + 25 x / (1 + x^2) + 8 cos(1.2 t) + v, v ~ N(0, 10); y = x^2 / 20 + w, w ~ N(0, 1).

    Control = t.  Proposal: an EKF step linearized at each particle's predicted mean (a 1-D
    Gaussian with a variance per particle, rounded up to the geometric grid ``1.5^k`` so that the
    mixture has a fast sum); first-stage weights: its predictive likelihood.
    """

    Q = 10.0
    R = 1.0
    P0 = 5.0

    @staticmethod
    def f(x, t):
        return 0.5 * x + 25.0 * x / (1.0 + x * x) + 8.0 * math.cos(1.2 * t)

    def initial(self, N, rng):
        return math.sqrt(self.P0) * rng.standard_normal((N, 1))

    def transition(self, particles, t):
        return GaussianKernel(self.f(particles, t), self.Q)

    def log_likelihood(self, particles, y):
        return _log_normal(float(y), particles[:, 0] ** 2 / 20.0, self.R)

    def _ekf(self, particles, t, y):
        m = self.f(particles[:, 0], t)
        H = m / 10.0
        S = H * H * self.Q + self.R
        K = self.Q * H / S
        return m, S, m + K * (float(y) - m * m / 20.0), self.Q * self.R / S

    def proposal(self, particles, t, y):
        # EKF variances rounded *up* to the grid 1.5^k: a valid proposal, never narrower than the
        # EKF one, whose mixture density has a fast sum (one grid per level, ~10 levels)
        _, _, mean, var = self._ekf(particles, t, y)
        return ScalarGaussianKernel(mean, quantize_variances(var, 1.5, mode="up"))

    def log_aux(self, particles, t, y):
        m, S, _, _ = self._ekf(particles, t, y)
        return _log_normal(float(y), m * m / 20.0, S)

    def simulate(self, T, rng):
        x = np.empty(T + 1)
        y = np.empty(T)
        x[0] = math.sqrt(self.P0) * rng.standard_normal()
        for t in range(1, T + 1):
            x[t] = self.f(x[t - 1], t) + math.sqrt(self.Q) * rng.standard_normal()
            y[t - 1] = x[t] ** 2 / 20.0 + math.sqrt(self.R) * rng.standard_normal()
        return x, y


@njit(cache=True)
def _sv_modes(mu, k):  # pragma: no cover - compiled
    """Damped Newton steps (at most 12) on -(x - mu)^2 / 2 - x / 2 - k exp(-x) / 2 from x = mu."""
    x = mu.copy()
    prec = np.empty_like(mu)
    for i in range(mu.shape[0]):
        xi = mu[i]
        for _ in range(12):
            e = k * math.exp(-xi)
            step = min(3.0, max(-3.0, (-(xi - mu[i]) - 0.5 + 0.5 * e) / (1.0 + 0.5 * e)))
            xi += step
            if abs(step) < 1e-12:  # converged (quadratically); the function is concave
                break
        x[i] = xi
        prec[i] = 1.0 + 0.5 * k * math.exp(-xi)
    return x, prec


class StochasticVolatility:
    """x_t = 0.91 x_{t-1} + v, v ~ N(0, 1); y_t = 0.5 exp(x_t / 2) w, w ~ N(0, 1); x_0 stationary.

    Proposal: centred on the mode of ``g(y | x) f(x | x_{t-1}^j)`` of each particle (the log is
    concave; damped Newton), with one variance for all particles (the median Laplace curvature,
    capped at 1.5 so the proposal is never much narrower than the target), so the fast sums
    apply.  First-stage weights: the Laplace approximation of ``p(y_t | x_{t-1}^j)``.
    """

    phi = 0.91
    beta2 = 0.25  # (0.5)^2

    def initial(self, N, rng):
        return rng.standard_normal((N, 1)) / math.sqrt(1 - self.phi**2)

    def transition(self, particles, t=None):
        return GaussianKernel(self.phi * particles, 1.0)

    def log_likelihood(self, particles, y):
        x = particles[:, 0]
        return -0.5 * (LOG_2PI + math.log(self.beta2) + x + float(y) ** 2 / self.beta2 * np.exp(-x))

    def _modes(self, particles, y):
        """Mode and curvature of prior x likelihood for each particle (damped Newton, concave)."""
        key = (float(y), particles.shape[0], float(particles[0, 0]), float(particles[:, 0].sum()))
        cache = self.__dict__.get("_mode_cache")
        if cache is not None and cache[0] == key:  # proposal and log_aux of one step share them
            return cache[1]
        mu = self.phi * particles[:, 0]
        x, prec = _sv_modes(np.ascontiguousarray(mu), float(y) ** 2 / self.beta2)
        self._mode_cache = (key, (mu, x, prec))
        return mu, x, prec

    def proposal(self, particles, t, y):
        # per-particle Laplace modes; one shared variance: the median curvature, capped at 1.5
        _, mode, prec = self._modes(particles, y)
        return GaussianKernel(mode[:, None], 1.0 / min(float(np.median(prec)), 1.5))

    def log_aux(self, particles, t, y):
        # Laplace approximation of p(y | x_{t-1}) = int g(y | x) f(x | x_{t-1}) dx
        mu, mode, prec = self._modes(particles, y)
        lg = self.log_likelihood(mode[:, None], y)
        return lg - 0.5 * (mode - mu) ** 2 - 0.5 * np.log(prec)

    def simulate(self, T, rng):
        x = np.empty(T + 1)
        x[0] = rng.standard_normal() / math.sqrt(1 - self.phi**2)
        for t in range(1, T + 1):
            x[t] = self.phi * x[t - 1] + rng.standard_normal()
        return x, 0.5 * np.exp(x[1:] / 2) * rng.standard_normal(T)


# ============================================================================================
# filters experiment
# ============================================================================================


def _run_filter(
    kind: str, model: Any, y: np.ndarray, N: int, seed: int
) -> tuple[float, np.ndarray, float, float]:
    """One run -> (log-likelihood, filtered means (T,), wall s, cpu s)."""
    rng = np.random.default_rng(seed)
    T = len(y)
    ts = list(range(1, T + 1))
    x0 = model.initial(N, rng)
    t0, c0 = time.perf_counter(), time.thread_time()
    if kind in ("bootstrap", "apf"):

        def propose(p, t, rng):
            k = model.transition(p, t)
            return k.sample(np.arange(p.shape[0]), rng)

        if kind == "bootstrap":
            pf = ParticleFilter(propose=propose, log_weight=model.log_likelihood)
        else:
            pf = AuxiliaryParticleFilter(
                log_aux=model.log_aux, propose=propose, log_weight=model.log_likelihood
            )
        st = ParticleState.initial(x0)
        means = np.empty(T)
        for k, s in enumerate(pf.run(st, ts, list(y), rng)):
            means[k] = float(s.W @ s.particles[:, 0])
            st = s
    else:
        marginal = kind != "pf-adapted"
        method = "exact" if N < 1000 else "auto"  # fast sums (rtol 1e-4) from N = 1000 on
        pf = MarginalParticleFilter(model, auxiliary=(kind == "ampf"), marginal=marginal, method=method)
        st = ParticleState.initial(x0)
        means = np.empty(T)
        for k, s in enumerate(pf.run(st, ts, list(y), rng)):
            means[k] = float(s.W @ s.particles[:, 0])
            st = s
    return st.log_likelihood, means, time.perf_counter() - t0, time.thread_time() - c0


def cmd_filters(args) -> dict:
    models = {"kitagawa": (Kitagawa(), 100), "sv": (StochasticVolatility(), 1000)}
    kinds = args.kinds or ["bootstrap", "apf", "pf-adapted", "mpf", "ampf"]
    Ns = [int(n) for n in args.N]
    n_runs = [int(r) for r in args.runs]
    if len(n_runs) == 1:
        n_runs = n_runs * len(Ns)
    if len(n_runs) != len(Ns):
        raise SystemExit("--runs: give one count, or one per --N")
    out: dict = {"runs": {}, "settings": {"N": Ns, "kinds": kinds, "runs": n_runs}}
    for name, (model, T) in models.items():
        if args.models and name not in args.models:
            continue
        _, y = model.simulate(T, np.random.default_rng(2005))
        res = {}
        for N, runs in zip(Ns, n_runs, strict=True):
            for kind in kinds:
                lls, means, walls, cpus = [], [], [], []
                _run_filter(kind, model, y[:3], min(N, 200), 0)  # warm-up (compile / caches)
                for r in range(runs):
                    ll, m, w, c = _run_filter(kind, model, y, N, 10_000 + r)
                    lls.append(ll)
                    means.append(m)
                    walls.append(w)
                    cpus.append(c)
                    if args.tag and (r + 1) % 10 == 0 and r + 1 < runs:  # checkpoint of long jobs
                        res[f"{kind}@{N}"] = _filter_record(lls, means, walls, cpus)
                        out["runs"][name] = res
                        ckpt = Path(args.out) / f"marginal_filters{args.tag}.json"
                        ckpt.parent.mkdir(parents=True, exist_ok=True)
                        ckpt.write_text(json.dumps(out))
                rec = _filter_record(lls, means, walls, cpus)
                res[f"{kind}@{N}"] = rec
                show = {k: round(v, 5) for k, v in rec.items() if k != "ll"}
                print(name, kind, N, json.dumps(show), flush=True)
        out["runs"][name] = res
    return out


def _filter_record(lls: list, means: list, walls: list, cpus: list) -> dict:
    lls_a, means_a = np.array(lls), np.array(means)
    rec = {
        "runs": len(lls),
        "ll_mean": float(lls_a.mean()),
        "ll_var": float(lls_a.var(ddof=1)),
        "mean_var": float(means_a.var(axis=0, ddof=1).mean()),
        "wall_s": float(np.mean(walls)),
        "cpu_s": float(np.mean(cpus)),
    }
    rec["ll"] = [float(v) for v in lls_a]
    rec["ll_var_x_cpu"] = rec["ll_var"] * rec["cpu_s"]
    rec["mean_var_x_cpu"] = rec["mean_var"] * rec["cpu_s"]
    return rec


_KIND_NAMES = {
    "bootstrap": "bootstrap PF",
    "apf": "auxiliary PF (Pitt & Shephard)",
    "pf-adapted": "path-space PF, adapted proposal",
    "mpf": "MPF, adapted proposal",
    "ampf": "auxiliary MPF",
}


def merge_filters(out: Path) -> dict:
    """Merge ``marginal_filters_*.json`` (tagged jobs) into ``marginal_filters.json``; print tables."""
    merged: dict = {"runs": {}}
    for f in sorted(out.glob("marginal_filters_*.json")):
        for model, res in json.loads(f.read_text())["runs"].items():
            merged["runs"].setdefault(model, {}).update(res)
    (out / "marginal_filters.json").write_text(json.dumps(merged, indent=1))
    rng = np.random.default_rng(0)
    for model, res in merged["runs"].items():
        Ns = sorted({int(k.split("@")[1]) for k in res})
        print(f"\n{model}: Var log p_hat [90% bootstrap CI] / mean_t Var E[x_t|y] / CPU s per run (runs)")
        print("| method | " + " | ".join(f"N = {N:,}" for N in Ns) + " |")
        print("|---" * (len(Ns) + 1) + "|")
        for kind, label in _KIND_NAMES.items():
            cells = []
            for N in Ns:
                r = res.get(f"{kind}@{N}")
                if r is None:
                    cells.append("-")
                    continue
                v = f"{r['ll_var']:.3g}"
                if "ll" in r:  # per-run values kept: bootstrap interval
                    ll = np.array(r["ll"])
                    bs = [np.var(ll[rng.integers(0, ll.size, ll.size)], ddof=1) for _ in range(500)]
                    lo, hi = np.quantile(bs, [0.05, 0.95])
                    v += f" [{lo:.3g}, {hi:.3g}]"
                cells.append(f"{v} / {r['mean_var']:.3g} / {r['cpu_s']:.3g} ({r['runs']})")
            print(f"| {label} | " + " | ".join(cells) + " |")
        print(f"\n{model}, equal time: Var x CPU s (log-lik / filtered mean), lower is better")
        print("| method | " + " | ".join(f"N = {N:,}" for N in Ns) + " |")
        print("|---" * (len(Ns) + 1) + "|")
        for kind, label in _KIND_NAMES.items():
            cells = []
            for N in Ns:
                r = res.get(f"{kind}@{N}")
                cells.append("-" if r is None else f"{r['ll_var_x_cpu']:.3g} / {r['mean_var_x_cpu']:.3g}")
            print(f"| {label} | " + " | ".join(cells) + " |")
    return merged


# ============================================================================================
# score variance growth
# ============================================================================================


def _score_curves(method: str, N: int, runs: int, y: np.ndarray, every: int) -> np.ndarray:
    """Score estimates every ``every`` steps of ``runs`` seeded runs: ``(runs, T // every, 3)``."""
    model = LinearGaussianAR1(phi=0.8, q=1.0, r=1.0)
    cls = PathScore if method == "path" else MarginalScore
    t0 = time.perf_counter()
    out = []
    for r in range(runs):
        rng = np.random.default_rng(20_000 + r)
        sf = cls(model)
        st = sf.initial(N, rng)
        rec = []
        for st in sf.run(st, None, y, rng):  # noqa: B020 - the states are consumed in order
            if st.t % every == 0:
                rec.append(st.score.copy())
        out.append(rec)
        print(f"{method} N={N}: run {r + 1}/{runs} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return np.array(out)


def _systematic_rows(W: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling of every row of ``W (R, N)`` at once: indices ``(R, N)``."""
    R, N = W.shape
    cum = np.cumsum(W, axis=1)
    cum /= cum[:, -1:]
    cum[:, -1] = 1.0
    u = (rng.random((R, 1)) + np.arange(N)[None, :]) / N
    rows = np.arange(R)[:, None]
    idx = np.searchsorted((cum + rows).ravel(), (u + rows).ravel(), side="right").reshape(R, N)
    return np.minimum(idx - rows * N, N - 1)


def _score_curves_batched(
    method: str, N: int, runs: int, y: np.ndarray, every: int, model: LinearGaussianAR1, seed: int = 20_000
) -> np.ndarray:
    """:func:`_score_curves` for the AR(1) + noise model, all runs at once (vectorized over runs).

    The recursions of :class:`MarginalScore` and :class:`PathScore` with the prior proposal and
    systematic resampling at every step, written for ``(runs, N)`` arrays so that 50 runs cost
    about one (the library classes run one filter at a time, with per-step overhead that
    dominates at N = 100).  Same estimators: the experiment checks the means against the exact
    Kalman score and the variances against the library runs of the previous version.
    """
    phi, q, r = model.phi, model.q, model.r
    rng = np.random.default_rng(seed)
    x = model.m0 + math.sqrt(model.p0) * rng.standard_normal((runs, N))
    W = np.full((runs, N), 1.0 / N)
    beta = np.zeros((runs, N, 3))  # marginal: centred derivative weights; path: alpha (uncentred)
    score = np.zeros((runs, 3))
    rec = []
    for t, yt in enumerate(y, start=1):
        idx = _systematic_rows(W, rng)
        anc = np.take_along_axis(x, idx, axis=1)
        xn = phi * anc + math.sqrt(q) * rng.standard_normal((runs, N))
        ll = -0.5 * (yt - xn) ** 2 / r
        Wn = np.exp(ll - ll.max(axis=1, keepdims=True))
        Wn /= Wn.sum(axis=1, keepdims=True)
        gg = -0.5 / r + 0.5 * (yt - xn) ** 2 / r**2  # d/dr log g
        if method == "marginal":
            e = xn[:, :, None] - phi * x[:, None, :]  # (R, i, j)
            lw = np.log(W)[:, None, :] - 0.5 * e * e / q
            om = np.exp(lw - lw.max(axis=2, keepdims=True))
            om /= om.sum(axis=2, keepdims=True)
            u0 = np.einsum("rij,rij->ri", om, e * x[:, None, :] / q + beta[:, None, :, 0])
            u1 = np.einsum("rij,rij->ri", om, -0.5 / q + 0.5 * e * e / q**2 + beta[:, None, :, 1])
            u2 = np.einsum("rij,rj->ri", om, beta[:, :, 2])
            rho = np.stack([u0, u1, u2 + gg], axis=2)
            rbar = np.einsum("ri,rik->rk", Wn, rho)
            beta = rho - rbar[:, None, :]
            score = score + rbar
        else:
            e = xn - phi * anc
            a = np.take_along_axis(beta, idx[:, :, None], axis=1)
            beta = a + np.stack([e * anc / q, -0.5 / q + 0.5 * e * e / q**2, gg], axis=2)
            score = np.einsum("ri,rik->rk", Wn, beta)
        x, W = xn, Wn
        if t % every == 0:
            rec.append(score.copy())
    return np.stack(rec, axis=1)  # (runs, T // every, 3)


def _exponents(grid: np.ndarray, v: np.ndarray, lo: int = 500, hi: int = 5000) -> list[float]:
    fit = (grid >= lo) & (grid <= hi)
    return [float(np.polyfit(np.log(grid[fit]), np.log(v[fit, k]), 1)[0]) for k in range(v.shape[1])]


def _exponent_ci(
    grid: np.ndarray, curves: np.ndarray, n_boot: int = 1000, seed: int = 0
) -> list[list[float]]:
    """90% bootstrap intervals (over runs) of the fitted exponents: ``[[lo, hi]] * P``."""
    rng = np.random.default_rng(seed)
    R = curves.shape[0]
    ex = np.array(
        [_exponents(grid, curves[rng.integers(0, R, R)].var(axis=0, ddof=1)) for _ in range(n_boot)]
    )
    return [[float(a), float(b)] for a, b in zip(*np.nanquantile(ex, [0.05, 0.95], axis=0), strict=True)]


def ar1_missing_information(
    model: LinearGaussianAR1, y: np.ndarray, ts: np.ndarray, n_draws: int = 4000, seed: int = 0
) -> np.ndarray:
    """``Var[grad log p(x_{0:t}, y_{1:t}) | y_{1:t}]`` (diagonal) for each ``t`` in ``ts``: ``(len(ts), 3)``.

    The posterior variance of the complete-data score (the *missing information*), from
    ``n_draws`` exact draws of ``x_{0:t}`` from the smoother (Kalman filter, then backward sampling,
    Fruhwirth-Schnatter 1994): relative Monte Carlo error about ``sqrt(2 / n_draws)`` (2% at 4000).
    A path-space score estimate whose ancestral paths have coalesced to one lineage (a draw from
    approximately the smoother) has this variance: the ceiling of its growth, linear in ``t``.
    """
    phi, q, r = model.phi, model.q, model.r
    yy = np.asarray(y, dtype=np.float64)
    rng = np.random.default_rng(seed)
    out = np.empty((len(ts), 3))
    for n, t in enumerate(ts):
        T = int(t)
        mf, Pf, mp, Pp = np.empty(T + 1), np.empty(T + 1), np.empty(T + 1), np.empty(T + 1)
        mf[0], Pf[0] = model.m0, model.p0
        for k in range(1, T + 1):
            mp[k], Pp[k] = phi * mf[k - 1], phi * phi * Pf[k - 1] + q
            K = Pp[k] / (Pp[k] + r)
            mf[k], Pf[k] = mp[k] + K * (yy[k - 1] - mp[k]), (1 - K) * Pp[k]
        x = mf[T] + math.sqrt(Pf[T]) * rng.standard_normal(n_draws)
        s = np.zeros((3, n_draws))
        for k in range(T - 1, -1, -1):
            J = Pf[k] * phi / Pp[k + 1]
            xk = mf[k] + J * (x - mp[k + 1]) + math.sqrt(Pf[k] * (1 - J * phi)) * rng.standard_normal(n_draws)
            e = x - phi * xk  # transition noise of step k + 1
            w = yy[k] - x  # observation noise of y_{k+1}
            s[0] += e * xk / q
            s[1] += 0.5 * e * e / q**2 - 0.5 / q
            s[2] += 0.5 * w * w / r**2 - 0.5 / r
            x = xk
        out[n] = s.var(axis=1, ddof=1)
    return out


def cmd_score(args) -> dict:
    """Variance curves of the configurations ``method:N`` in ``--configs``; merged into the JSON."""
    T = args.T
    model = LinearGaussianAR1(phi=0.8, q=1.0, r=1.0)
    _, y = model.simulate(T, np.random.default_rng(2011))
    grid = np.arange(args.every, T + 1, args.every)
    path = Path(args.out) / "marginal_score.json"
    out: dict = {}
    if path.exists():
        out = json.loads(path.read_text())
        if out.get("T") != T or out.get("every") != args.every or out.get("runs") != args.runs:
            out = {}
    out.update(
        {"T": T, "every": args.every, "runs": args.runs, "t": grid.tolist(), "params": ["phi", "q", "r"]}
    )
    curves = out.setdefault("curves", {})
    if "missing_information" not in out:
        out["missing_information"] = ar1_missing_information(model, y, grid).tolist()
        out["exact_score"] = [model.exact_score(y[: int(t)]).tolist() for t in grid]
    exact = np.array(out["exact_score"])
    for cfg in args.configs:
        method, n = cfg.split(":")
        t0, c0 = time.perf_counter(), time.process_time()
        if args.batched:
            runs = _score_curves_batched(method, int(n), args.runs, y, args.every, model)
        else:
            runs = _score_curves(method, int(n), args.runs, y, args.every)
        v = runs.var(axis=0, ddof=1)
        z = (runs.mean(axis=0) - exact) / np.sqrt(v / runs.shape[0])  # known answer: Kalman score
        curves[cfg] = {
            "var": v.tolist(),
            "exponent": _exponents(grid, v),
            "exponent_ci90": _exponent_ci(grid, runs),
            "mean_minus_exact_z": z.tolist(),
            "runs": runs.tolist(),
            "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0,
        }
        print(
            cfg, "exponents (phi, q, r):", np.round(curves[cfg]["exponent"], 2), curves[cfg]["exponent_ci90"]
        )
        print(cfg, "max |z| of mean - exact score:", float(np.abs(z).max()), flush=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out))  # checkpoint after each configuration
    if args.docs:
        _plot_score(out, Path(args.docs) / "marginal_score_variance.png")
    return out


def _plot_robot(runs: list[dict], file: Path | None) -> None:
    """Print the table of final / averaged relative errors; plot every run's path (every 100 steps)."""
    names = runs[0]["names"]
    print("| data seed | " + " | ".join(names) + " | within 10 %: final / average |")
    print("|---" * (len(names) + 2) + "|")
    for r in runs:
        f, a = np.array(r["rel_error"]) * 100, np.array(r["rel_error_avg"]) * 100
        cells = [f"{x:+.1f} / {y:+.1f}" for x, y in zip(f, a, strict=True)]
        cells = [f"**{c}**" if abs(x) > 10 else c for c, x in zip(cells, f, strict=True)]
        print(f"| {r['data_seed']} | " + " | ".join(cells)
              + f" | {sum(r['within_10pct'])} / {sum(r['within_10pct_avg'])} |")  # fmt: skip
    if file is None:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 3, figsize=(11, 7), constrained_layout=True, sharex=True)
    for k, ax in enumerate(axes.ravel()):
        for r in runs:
            path = np.array(r["path_every_100"])[:, k]
            steps = np.arange(path.shape[0]) * 100
            ax.plot(steps, 100 * (path / r["true"][k] - 1.0), lw=0.8)
        ax.axhspan(-10, 10, color="g", alpha=0.15)
        ax.axhline(0.0, color="k", lw=0.8, ls="--")
        ax.set_ylim(-60, 110)
        ax.set_title(names[k])
    for ax in axes[:, 0]:
        ax.set_ylabel("error, %")
    for ax in axes[-1]:
        ax.set_xlabel("step")
    fig.suptitle(f"online estimates, {len(runs)} data seeds (every 100th iterate); band: +-10 %")
    fig.savefig(file, dpi=90)


def _plot_score(out: dict, file: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.array(out["t"])
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    for k, (ax, p) in enumerate(zip(axes, out["params"], strict=True)):
        for cfg, c in sorted(out["curves"].items()):
            v = np.array(c["var"])[:, k]
            style = "s-" if cfg.startswith("marginal") else "o-"
            ci = c.get("exponent_ci90")
            lab = f"{cfg} (slope {c['exponent'][k]:.2f}" + (
                f" [{ci[k][0]:.2f}, {ci[k][1]:.2f}])" if ci else ")"
            )
            ax.loglog(grid, v, style, ms=3, label=lab)
        ref = np.array(next(iter(out["curves"].values()))["var"])[0, k]
        ax.loglog(grid, ref * (grid / grid[0]), "k:", lw=0.8, label="slope 1")
        ax.loglog(grid, ref * (grid / grid[0]) ** 2, "k--", lw=0.8, label="slope 2")
        if "missing_information" in out:
            mi = np.array(out["missing_information"])[:, k]
            ax.loglog(grid, mi, "k-", lw=1.5, alpha=0.5, label="one-lineage ceiling (Kalman smoother)")
        ax.axvspan(500, 5000, color="0.9", zorder=0)
        ticks = [t for t in (250, 500, 1000, 2000, 5000) if grid[0] <= t <= grid[-1]]
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.minorticks_off()
        ax.set_title(f"variance of the score estimate, d/d{p}")
        ax.set_xlabel("t")
        ax.legend(fontsize=7)
    fig.suptitle(
        f"AR(1) + noise, {out['runs']} seeded runs on one data set; slopes fitted over t = 500..5000"
    )
    fig.savefig(file, dpi=100)


# ============================================================================================
# robot parameter estimation
# ============================================================================================


def _is_pairs(new, old) -> bool:
    """``new (n, 1, 3)`` against ``old (1, m, 3)``: the all-pairs broadcast of the O(N^2) sums."""
    return np.ndim(new) == 3 and np.shape(new)[1] == 1 and np.ndim(old) == 3 and np.shape(old)[0] == 1


@dataclass(frozen=True)
class RobotModel:
    """MCL model with parameters theta = (log a1..a4, log sigma_hit, eta_short, eta_max, eta_rand).

    Mixing weights z = softmax(0, eta_short, eta_max, eta_rand) (z_hit is the reference).  The
    gradients are those of the models (OdometryMotionModel.grad_log_prob_alpha,
    BeamModel.grad_log_likelihood) through the chain rule of this parametrization.
    """

    theta: np.ndarray
    walls: np.ndarray
    angles: np.ndarray
    max_range: float
    lambda_short: float = 0.1

    @staticmethod
    def pack(alpha, sigma, z) -> np.ndarray:
        z = np.asarray(z, dtype=np.float64)
        return np.concatenate([np.log(alpha), [math.log(sigma)], np.log(z[1:] / z[0])])

    def unpack(self):
        th = self.theta
        alpha = np.exp(th[:4])
        sigma = math.exp(th[4])
        e = np.concatenate([[0.0], th[5:8]])
        z = np.exp(e - e.max())
        return alpha, sigma, z / z.sum()

    def with_theta(self, theta):
        return RobotModel(np.asarray(theta, dtype=np.float64), self.walls, self.angles, self.max_range)

    @property
    def motion(self):
        from pfslam.models import OdometryMotionModel

        return OdometryMotionModel(tuple(self.unpack()[0]))

    @property
    def beam(self):
        from pfslam.models import BeamModel

        _, s, z = self.unpack()
        return BeamModel(
            z_hit=z[0], z_short=z[1], z_max=z[2], z_rand=z[3], sigma_hit=s,
            lambda_short=self.lambda_short, max_range=self.max_range,
        )  # fmt: skip

    def expected(self, poses):
        from pfslam.sim import cast_segments

        e = cast_segments(poses, self.angles, self.walls)
        return np.where(np.isfinite(e), np.minimum(e, self.max_range), self.max_range)

    # filter interface
    def transition(self, particles, u):
        # the draws and densities of mm.sample / mm.log_prob, plus the noise-space hooks of
        # PilotProposal(space="noise")
        return OdometryKernel(self.motion, particles, u)

    def log_likelihood(self, particles, z):
        return self.beam.log_likelihood(self.expected(particles), z)

    def grad_log_transition(self, new, old, u):
        alpha = self.unpack()[0]
        if _is_pairs(new, old):  # all pairs: one numba pass (OdometryMotionModel.log_prob_pairs)
            g = self.motion.log_prob_pairs(new[:, 0], old[0], u, grad=True)[1] * alpha
        else:
            g = self.motion.grad_log_prob_alpha(new, old, u) * alpha
        return np.concatenate([g, np.zeros(g.shape[:-1] + (4,))], axis=-1)

    def transition_score_sums(self, new, old, u, logw_old, beta):
        """The fused pairwise sums of MarginalScore (OdometryMotionModel.score_sums_pairs)."""
        alpha = self.unpack()[0]
        jac = np.zeros((4, beta.shape[1]))
        jac[np.arange(4), np.arange(4)] = alpha  # d alpha / d log alpha; the sensor parameters: 0
        return self.motion.score_sums_pairs(new, old, u, logw_old, beta, jac)

    def grad_log_likelihood(self, particles, z):
        _, s, zz = self.unpack()
        g = self.beam.grad_log_likelihood(self.expected(particles), z)  # (N, 5)
        gz = g[:, :4]
        mean = gz @ zz
        deta = zz[1:][None, :] * (gz[:, 1:] - mean[:, None])
        return np.concatenate([np.zeros((g.shape[0], 4)), (g[:, 4] * s)[:, None], deta], axis=-1)


def _room() -> np.ndarray:
    """A 10 m x 8 m room with an inner wall and two boxes (segments x1 y1 x2 y2)."""
    segs = [
        [0, 0, 10, 0], [10, 0, 10, 8], [10, 8, 0, 8], [0, 8, 0, 0],  # outer walls
        [4, 8, 4, 5.5],  # inner wall from the top
        [7, 2, 8, 2], [8, 2, 8, 3], [8, 3, 7, 3], [7, 3, 7, 2],  # box
        [2, 1.5, 2.6, 1.5], [2.6, 1.5, 2.6, 2.4], [2.6, 2.4, 2, 2.4], [2, 2.4, 2, 1.5],  # box
    ]  # fmt: skip
    return np.asarray(segs, dtype=np.float64)


# the free part of the room for the simulated robot: inside the outer walls by 0.8 m, outside the
# keep-out zones (x0, y0, x1, y1: the inner wall and the boxes, inflated by 0.4 m)
_SAFE_LO, _SAFE_HI = np.array([0.8, 0.8]), np.array([9.2, 7.2])
_KEEP_OUT = np.array([[3.6, 5.1, 4.4, 8.0], [6.6, 1.6, 8.4, 3.4], [1.6, 1.1, 3.0, 2.8]])


def _unsafe(p) -> bool:
    k = _KEEP_OUT
    inside = (k[:, 0] < p[0]) & (p[0] < k[:, 2]) & (k[:, 1] < p[1]) & (p[1] < k[:, 3])
    return bool(np.any(p[:2] < _SAFE_LO) or np.any(p[:2] > _SAFE_HI) or inside.any())


DESIGNS = ("smooth", "patrol", "patrol-short", "stop-turn")


def _spot_turn(pose, goal, motion, rng):
    """A turn on the spot towards ``goal`` (at most 0.8 rad) and the true pose it leads to."""
    from pfslam.geometry import wrap_angle

    d = goal - pose[:2]
    head = wrap_angle(math.atan2(d[1], d[0]) - pose[2])
    u = np.array([0.0, 0.0, float(np.clip(head, -0.8, 0.8))])
    return u, motion.sample(pose[None], u, rng)[0]


def _simulate_robot(
    T: int, truth: RobotModel, rng: np.random.Generator, scans: bool = True, motion_design: str = "smooth"
):
    """Controls (measured increments) and scans; true poses from the motion model.

    ``scans=False`` skips the scans (``zs`` empty; the poses then differ from those of the same
    seed with scans, which draw from the same ``rng``).  ``motion_design``: ``"smooth"`` (every
    step turns and translates a little; the design of sessions 1-3), ``"patrol"``,
    ``"patrol-short"`` or ``"stop-turn"`` (:func:`_simulate_patrol`: straight segments and turns on
    the spot; ``"stop-turn"`` alternates one straight step and one turn).
    """
    if motion_design in ("patrol", "patrol-short", "stop-turn"):
        short, alternate = motion_design == "patrol-short", motion_design == "stop-turn"
        return _simulate_patrol(T, truth, rng, scans, short=short, alternate=alternate)
    if motion_design != "smooth":
        raise ValueError(f"motion_design must be one of {DESIGNS}, got {motion_design!r}")
    from pfslam.geometry import wrap_angle

    safe_lo, safe_hi = _SAFE_LO, _SAFE_HI
    waypoints = [np.array([1.5, 4.0]), np.array([6.0, 5.8]), np.array([8.8, 5.0]), np.array([4.5, 1.2])]
    unsafe = _unsafe

    pose = np.array([1.5, 4.0, 0.0])
    motion, beam = truth.motion, truth.beam
    us, zs, poses = [], [], [pose.copy()]
    goal = waypoints[1]
    for _ in range(T):
        d = goal - pose[:2]
        if np.hypot(*d) < 0.6:
            goal = waypoints[rng.integers(len(waypoints))] + rng.normal(size=2) * 0.4
            goal = np.clip(goal, safe_lo + 0.3, safe_hi - 0.3)
            d = goal - pose[:2]
        head = wrap_angle(math.atan2(d[1], d[0]) - pose[2])
        rot1 = float(np.clip(0.5 * head + rng.normal() * 0.15, -0.6, 0.6))
        trans = float(rng.uniform(0.05, 0.3))
        rot2 = float(rng.normal() * 0.15)
        # the increment as a pose in the robot frame (what odometry reports)
        u = np.array([trans * math.cos(rot1), trans * math.sin(rot1), wrap_angle(rot1 + rot2)])
        new = motion.sample(pose[None], u, rng)[0]
        if unsafe(new):
            # would enter a wall or obstacle: pick another goal and turn on the spot towards it
            # (a pure rotation, whose translation noise is still drawn from the model)
            goal = waypoints[rng.integers(len(waypoints))] + rng.normal(size=2) * 0.2
            u, new = _spot_turn(pose, goal, motion, rng)
        pose = new
        if scans:
            zs.append(beam.sample(truth.expected(pose[None])[0], rng))
        us.append(u)
        poses.append(pose.copy())
    return us, zs, np.array(poses)


def _simulate_patrol(
    T: int, truth: RobotModel, rng: np.random.Generator, scans: bool = True, short: bool = False,
    alternate: bool = False,
):
    """A differential-drive patrol: straight segments to random goals, turns on the spot between.

    ``short=True`` (design ``"patrol-short"``): segments of 1-2 steps and turns of at most 0.4 rad a
    step, so about a third of the steps are turns and a4 (identified by the turns) is pinned
    tighter: complete-data standard errors 3.1 / 2.0 / 2.5 / 3.4 % (10 seeds).

    Segments of 1-3 steps of 0.1-0.4 m (heading held towards the goal with small corrections:
    rot1, rot2 ~ 0.3 x heading error + N(0, 0.03^2)), then turns on the spot of up to 0.8 rad a step
    until the heading error is below 0.2 rad; a new goal (uniform over the free part of the room)
    when the goal is within 1 m or a step would enter a wall or obstacle.  About a quarter of the
    steps are turns (23-29 % on data seeds 3-13).  Why this design: the odometry noise variances
    are linear in alpha with features (rot1^2, trans^2, rot2^2), so a parameter is identified by
    the steps in which its term dominates its variance: a1 (rot2 on turns) and a4 (translation on
    turns) by turns, a2 (rotation on straight steps) and a3 (translation) by straight steps.  With
    the poses known,
    the relative standard errors of the alpha MLE after 5000 steps are 3.4 / 1.9 / 2.4 / 4.1 %
    here (20 seeds), against 2.1 / 3.1 / 3.3 / 5.2 % in the smooth design, where a4 (translation
    noise per rad^2 of turning) is never the dominant term (``robot-cd --motion-design``).

    ``alternate=True`` (design ``"stop-turn"``): every straight step (0.15-0.4 m, no steering:
    rot1, rot2 ~ N(0, 0.02^2)) is followed by a
    turn on the spot of 0.5-1.0 rad (towards the goal when it lies more than 0.5 rad off, else to a
    random side: the robot looks around between steps), so half of the steps are turns.  A pure
    turn's translation variance is ``a4 rot^2`` and its rotation variance ``a1 rot^2``, a straight
    step's ``a3 trans^2`` and ``a2 trans^2``: each step carries Fisher information 1/2 about the log of
    two of the four parameters, and the even split maximizes the least-informed one (complete-data
    standard error about sqrt(2 / 2500) = 2.8 % for every alpha after 5000 steps).
    """
    from pfslam.geometry import wrap_angle

    lo, hi, unsafe = _SAFE_LO, _SAFE_HI, _unsafe

    def new_goal():
        while True:
            g = rng.uniform(lo + 0.3, hi - 0.3)
            if not unsafe(np.array([g[0], g[1], 0.0])):
                return g

    pose = np.array([1.5, 4.0, 0.0])
    motion, beam = truth.motion, truth.beam
    us, zs, poses = [], [], [pose.copy()]
    goal, left = new_goal(), 0  # left: straight steps left in the current segment
    for _ in range(T):
        d = goal - pose[:2]
        if np.hypot(*d) < 1.0:
            goal = new_goal()
            d = goal - pose[:2]
        head = wrap_angle(math.atan2(d[1], d[0]) - pose[2])
        if alternate:
            if left == 0:  # a straight step (the turns do the steering)
                rot1 = rng.normal() * 0.02
                rot2 = rng.normal() * 0.02
                trans = float(rng.uniform(0.15, 0.4))
                u = np.array([trans * math.cos(rot1), trans * math.sin(rot1), wrap_angle(rot1 + rot2)])
            else:
                mag = float(np.clip(abs(head), 0.5, 1.0)) if abs(head) > 0.5 else float(rng.uniform(0.5, 1.0))
                sign = math.copysign(1.0, head) if abs(head) > 0.5 else float(rng.choice([-1.0, 1.0]))
                u = np.array([0.0, 0.0, sign * mag])
            left = 1 - left
        else:
            if left == 0 and abs(head) < 0.2:
                left = int(rng.integers(1, 3 if short else 4))
            if left > 0:
                rot1 = 0.3 * head + rng.normal() * 0.03
                rot2 = 0.3 * head + rng.normal() * 0.03
                trans = float(rng.uniform(0.1, 0.4))
                u = np.array([trans * math.cos(rot1), trans * math.sin(rot1), wrap_angle(rot1 + rot2)])
                left -= 1
            else:
                turn_max = 0.4 if short else 0.8
                u = np.array([0.0, 0.0, float(np.clip(head + rng.normal() * 0.1, -turn_max, turn_max))])
        new = motion.sample(pose[None], u, rng)[0]
        if unsafe(new):  # would enter a wall or obstacle: stay, pick another goal, turn next
            goal, left = new_goal(), 0  # (stop-turn: the spot turn stands for this step's turn)
            u, new = _spot_turn(pose, goal, motion, rng)
        pose = new
        if scans:
            zs.append(beam.sample(truth.expected(pose[None])[0], rng))
        us.append(u)
        poses.append(pose.copy())
    return us, zs, np.array(poses)


def complete_data_alpha_mle(us: list, poses: np.ndarray, alpha0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MLE of the odometry noise ``alpha`` from the *true* poses, and its relative standard errors.

    The best any estimator of ``alpha`` can do from these controls (the scans add no information
    about ``alpha`` beyond the poses): its spread over seeds bounds the accuracy of the online
    estimator from below.  Returns ``(alpha_hat (4,), se of log alpha_hat (4,))``, the standard
    errors from the observed information (central differences of the analytic gradient).
    """
    import scipy.optimize

    from pfslam.models import OdometryMotionModel

    mm = OdometryMotionModel(tuple(alpha0))
    # the noise values, features and Jacobians do not depend on alpha: compute them once
    terms = [mm._terms(poses[t + 1], poses[t], u) for t, u in enumerate(us)]
    ea = np.array([[float(e) for e in tm[0]] for tm in terms])  # (T, 3) forward decomposition
    eb = np.array([[float(e) for e in tm[1]] for tm in terms])  # (T, 3) backward decomposition
    feat = np.array([tm[3] for tm in terms])  # (T, 3, 4)

    def nll_grad(la):
        a = np.exp(la)
        var = feat @ a + mm.min_var  # (T, 3)
        ta = (-0.5 * (LOG_2PI + np.log(var) + ea**2 / var)).sum(axis=1)
        tb = (-0.5 * (LOG_2PI + np.log(var) + eb**2 / var)).sum(axis=1)
        lse = np.logaddexp(ta, tb)
        wa, wb = np.exp(ta - lse), np.exp(tb - lse)
        dv = wa[:, None] * 0.5 * (ea**2 / var - 1) / var + wb[:, None] * 0.5 * (eb**2 / var - 1) / var
        g = np.einsum("tk,tkp->p", dv, feat)  # the log-Jacobian does not depend on alpha
        return -float(lse.sum()), -g * a

    r = scipy.optimize.minimize(nll_grad, np.log(alpha0), jac=True, method="L-BFGS-B")
    H = np.zeros((4, 4))
    for k in range(4):
        e = np.zeros(4)
        e[k] = 1e-4
        H[:, k] = (nll_grad(r.x + e)[1] - nll_grad(r.x - e)[1]) / 2e-4
    return np.exp(r.x), np.sqrt(np.diag(np.linalg.inv(0.5 * (H + H.T))))


def _add_pilot_args(p, size: int, space: str = "state", stages: int = 1) -> None:
    p.add_argument("--pilot", type=int, default=size, help="pilot size of the defensive proposal (0: none)")
    p.add_argument("--pilot-fraction", type=float, default=0.5, help="share of the fitted proposal")
    p.add_argument("--pilot-inflate", type=float, default=1.5, help="inflation of the fitted Gaussian's sd")
    p.add_argument("--pilot-space", default=space, choices=["state", "noise"], help="what the pilot fits")
    p.add_argument("--pilot-stages", type=int, default=stages, help="pilot fits per step (>1: needs noise)")


def _pilot(args):
    """``--pilot SIZE``: the pilot-fitted defensive proposal on (x, y, theta), or None for 0.

    ``--pilot-space noise``: fitted to the odometry noise instead (``PilotProposal(space="noise")``).
    """
    from pfslam.filters.pilot import PilotProposal

    if args.pilot <= 0:
        return None
    return PilotProposal(
        fraction=args.pilot_fraction, inflate=args.pilot_inflate, size=int(args.pilot), angular=(2,),
        stages=args.pilot_stages, space=args.pilot_space,
    )  # fmt: skip


def cmd_robot_info(args) -> dict:
    """Observed-data information about theta from the scans: the empirical Fisher information.

    The marginal score filter at the *true* parameters (the data of ``robot``, first ``--T``
    steps): at the truth the score increments ``s_t`` are martingale differences, so
    ``I_T = sum_t s_t s_t^T`` estimates the information; the standard errors of ``theta`` (logs:
    relative errors) after 5000 steps are ``sqrt(diag(I_T^-1) T / 5000)``.  Compared with the
    complete-data standard errors (poses known, ``robot-cd``) they show how much the scans leave
    unidentified.
    """
    alpha = np.array([0.10, 0.02, 0.10, 0.02])
    z = np.array([0.80, 0.05, 0.05, 0.10])
    angles = np.linspace(-math.pi, math.pi, 36, endpoint=False)
    truth = RobotModel(RobotModel.pack(alpha, 0.10, z), _room(), angles, 8.0)
    us, zs, poses = _simulate_robot(
        5000, truth, np.random.default_rng(args.data_seed), motion_design=args.motion_design
    )
    T = args.T

    class Init(RobotModel):
        def initial(self, N, rng):
            return poses[0] + rng.normal(size=(N, 3)) * np.array([0.05, 0.05, 0.02])

    model = Init(truth.theta, truth.walls, truth.angles, truth.max_range)
    sf = MarginalScore(model, pilot=_pilot(args))
    rng = np.random.default_rng(args.seed)
    st = sf.initial(args.N, rng)
    incs = []
    c0 = time.process_time()
    for st in sf.run(st, us[:T], zs[:T], rng):  # noqa: B020 - the states are consumed in order
        incs.append(st.incr_score.copy())
    S = np.array(incs)
    info = S.T @ S
    se5000 = np.sqrt(np.diag(np.linalg.inv(info)) * T / 5000.0)
    names = ["log a1", "log a2", "log a3", "log a4", "log sigma_hit", "eta_short", "eta_max", "eta_rand"]
    # at the truth the increments are martingale differences with mean 0: a mean that differs from 0
    # by many standard errors is the bias of the particle score at this N; its effect on the fixed point
    # of the estimator is about  I^-1 * mean  (one Newton step from the truth, per-step information)
    mean = S.mean(axis=0)
    z = mean / (S.std(axis=0, ddof=1) / math.sqrt(T))
    shift = np.linalg.solve(info / T, mean)
    out = {
        "T": T,
        "N": args.N,
        "pilot": args.pilot, "pilot_fraction": args.pilot_fraction, "pilot_inflate": args.pilot_inflate,
        "pilot_space": args.pilot_space, "pilot_stages": args.pilot_stages,
        "motion_design": args.motion_design,
        "data_seed": args.data_seed,
        "names": names,
        "se_at_5000": se5000.tolist(),
        "mean_increment": mean.tolist(),
        "z_of_mean": z.tolist(),
        "implied_fixed_point_shift": shift.tolist(),
        "cpu_s": time.process_time() - c0,
    }
    print("z of the mean increment:", dict(zip(names, np.round(z, 2), strict=True)), flush=True)
    print("implied shift of the fixed point:", dict(zip(names, np.round(shift, 3), strict=True)), flush=True)
    print(
        "observed-data SE after 5000 steps:", dict(zip(names, np.round(se5000, 3), strict=True)), flush=True
    )
    return out


def cmd_robot_cd(args) -> dict:
    """Complete-data MLE of alpha over ``--seeds`` simulated trajectories (identifiability of a4)."""
    alpha = np.array([0.10, 0.02, 0.10, 0.02])
    z = np.array([0.80, 0.05, 0.05, 0.10])
    angles = np.linspace(-math.pi, math.pi, 36, endpoint=False)
    truth = RobotModel(RobotModel.pack(alpha, 0.10, z), _room(), angles, 8.0)
    rel, ses = [], []
    # --data-seeds: the data sets of `robot --data-seed S` themselves (scans drawn, so the same poses)
    seeds = args.data_seeds if args.data_seeds else [1000 + k for k in range(args.seeds)]
    for seed in seeds:
        us, _, poses = _simulate_robot(
            args.T, truth, np.random.default_rng(seed), scans=bool(args.data_seeds),
            motion_design=args.motion_design,
        )  # fmt: skip
        a_hat, se = complete_data_alpha_mle(us, poses, alpha)
        rel.append(a_hat / alpha - 1.0)
        ses.append(se)
        print(f"seed {seed}: rel error {np.round(rel[-1], 3)}  rel SE {np.round(se, 3)}", flush=True)
    rel_a, se_a = np.array(rel), np.array(ses)
    out = {
        "T": args.T, "seeds": seeds, "motion_design": args.motion_design,
        "rel_error": rel_a.tolist(), "rel_se": se_a.tolist(), "mean_rel_se": se_a.mean(axis=0).tolist(),
        "mean_rel_error": rel_a.mean(axis=0).tolist(), "sd_rel_error": rel_a.std(axis=0, ddof=1).tolist(),
        "frac_within_10pct": (np.abs(rel_a) <= 0.1).mean(axis=0).tolist(),
    }  # fmt: skip
    print("mean rel error", np.round(out["mean_rel_error"], 3), "sd", np.round(out["sd_rel_error"], 3))
    print("fraction within 10%", out["frac_within_10pct"])
    return out


class TwoPhaseStep:
    """``PowerStep(gamma0, kappa, t0)`` until ``t_switch``, then ``g_s tau / (tau + t - t_switch)``.

    A fast phase that gets from the starting values to the neighbourhood of the estimate, then a
    ``1/t`` decay, the rate of an efficient recursive estimator, which shrinks the fluctuations of the
    iterates around it (``t_switch = 0``: the plain power schedule).
    """

    def __init__(self, gamma0: float, kappa: float, t0: float, t_switch: int, tau: float) -> None:
        self.power = PowerStep(gamma0, kappa, t0)
        self.t_switch, self.tau = int(t_switch), float(tau)
        self.g_switch = float(self.power(self.t_switch))

    def __call__(self, t: int):
        if self.t_switch <= 0 or t < self.t_switch:
            return self.power(t)
        return np.asarray(self.g_switch * self.tau / (self.tau + t - self.t_switch))


def cmd_robot(args) -> dict:
    alpha = np.array([0.10, 0.02, 0.10, 0.02])
    sigma = 0.10
    z = np.array([0.80, 0.05, 0.05, 0.10])
    angles = np.linspace(-math.pi, math.pi, args.beams, endpoint=False)
    truth = RobotModel(RobotModel.pack(alpha, sigma, z), _room(), angles, 8.0)
    us, zs, poses = _simulate_robot(
        args.T, truth, np.random.default_rng(args.data_seed), motion_design=args.motion_design
    )
    z0 = z.copy()
    z0[1:] *= 2.0
    z0 /= z0.sum()
    theta0 = RobotModel.pack(2 * alpha, 2 * sigma, z0)

    class Init:
        def __init__(self, m):
            self.m = m

        def __getattr__(self, k):
            return getattr(self.m, k)

        def initial(self, N, rng):
            return poses[0] + rng.normal(size=(N, 3)) * np.array([0.05, 0.05, 0.02])

        def with_theta(self, th):
            return Init(self.m.with_theta(th))

    t0 = time.perf_counter()
    res = recursive_mle(
        Init(truth.with_theta(theta0)), theta0, us, zs, np.random.default_rng(args.filter_seed), N=args.N,
        step=TwoPhaseStep(args.gain / args.t0, args.kappa, args.t0, args.switch, args.tau),
        direction="fisher", burn_in=args.burn_in,
        pilot=_pilot(args),
        window=args.window if args.window > 0 else None, center=args.center,
        average_from=args.average_from if args.average_from > 0 else None,
        max_step=args.max_step if args.max_step > 0 else None,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    # fraction of the steps whose component was clipped, per parameter, in each half of the run
    dth = np.abs(np.diff(res.path, axis=0))
    half = dth.shape[0] // 2
    if args.max_step > 0:
        clip_first = (dth[:half] >= args.max_step * (1 - 1e-9)).mean(axis=0)
        clip_second = (dth[half:] >= args.max_step * (1 - 1e-9)).mean(axis=0)
    else:
        clip_first = clip_second = np.zeros(dth.shape[1])
    print("clipped fraction, first half ", np.round(clip_first, 4), flush=True)
    print("clipped fraction, second half", np.round(clip_second, 4), flush=True)

    def natural(th):
        a, s, zz = truth.with_theta(th).unpack()
        return np.concatenate([a, [s], zz])

    true_vec = np.concatenate([alpha, [sigma], z])
    est_vec = natural(res.theta)
    avg_vec = natural(res.theta_avg)  # Polyak-Ruppert average from --average-from (in theta space)
    names = ["a1", "a2", "a3", "a4", "sigma_hit", "z_hit", "z_short", "z_max", "z_rand"]
    rel = (est_vec - true_vec) / true_vec
    rel_avg = (avg_vec - true_vec) / true_vec
    path = np.array(
        [np.concatenate([m[0], [m[1]], m[2]]) for m in (truth.with_theta(p).unpack() for p in res.path)]
    )
    out = {
        "T": args.T, "N": args.N, "beams": args.beams, "gain": args.gain, "kappa": args.kappa, "t0": args.t0,
        "data_seed": args.data_seed, "filter_seed": args.filter_seed, "switch": args.switch, "tau": args.tau,
        "pilot": args.pilot, "pilot_fraction": args.pilot_fraction, "pilot_inflate": args.pilot_inflate,
        "pilot_space": args.pilot_space, "pilot_stages": args.pilot_stages,
        "motion_design": args.motion_design, "average_from": args.average_from,
        "window": args.window, "center": args.center, "wall_s": wall, "names": names,
        "true": true_vec.tolist(), "start": path[0].tolist(), "estimate": est_vec.tolist(),
        "rel_error": rel.tolist(), "within_10pct": [bool(abs(r) <= 0.1) for r in rel],
        "estimate_avg": avg_vec.tolist(), "rel_error_avg": rel_avg.tolist(),
        "within_10pct_avg": [bool(abs(r) <= 0.1) for r in rel_avg],
        "path_every_100": path[::100].tolist(), "max_step": args.max_step,
        "clipped_fraction_first_half": clip_first.tolist(),
        "clipped_fraction_second_half": clip_second.tolist(),
    }  # fmt: skip
    for n, tv, ev, r, av, ra in zip(names, true_vec, est_vec, rel, avg_vec, rel_avg, strict=True):
        print(f"{n:10s} true {tv:.4f} final {ev:.4f} ({r:+.3f})  averaged {av:.4f} ({ra:+.3f})", flush=True)
    # the figure of docs/ is drawn from several runs' JSON by `plot-robot`
    return out


# ============================================================================================
# semi-real: sensor-model parameters learned on the first half of a log
# ============================================================================================


def _beam_from_theta(th: np.ndarray, max_range: float, lambda_short: float):
    """``theta = (log sigma_hit, eta_short, eta_max, eta_rand)``, ``z = softmax(0, eta)``."""
    from pfslam.models import BeamModel

    e = np.concatenate([[0.0], th[1:4]])
    z = np.exp(e - e.max())
    z /= z.sum()
    return BeamModel(
        z_hit=z[0], z_short=z[1], z_max=z[2], z_rand=z[3], sigma_hit=math.exp(th[0]),
        lambda_short=lambda_short, max_range=max_range,
    )  # fmt: skip


def _beam_objective(th, E, Z, max_range, lambda_short):
    """Sum over scans of the beam log-likelihood and its gradient in ``theta`` (chain rule)."""
    bm = _beam_from_theta(th, max_range, lambda_short)
    ll = float(sum(bm.log_likelihood(E[k : k + 1], Z[k])[0] for k in range(E.shape[0])))
    g = np.zeros(5)
    for k in range(E.shape[0]):
        g += bm.grad_log_likelihood(E[k : k + 1], Z[k])[0]
    zz = np.array([bm.z_hit, bm.z_short, bm.z_max, bm.z_rand])
    gz = g[:4]
    return ll, np.concatenate([[g[4] * bm.sigma_hit], zz[1:] * (gz[1:] - gz @ zz)])


def cmd_semireal(args) -> dict:
    """Beam-model parameters fitted on the first half of a semi-real log, scored on the second half.

    Map from the reference poses of the even keyframes (``benchmarks/mcl_experiments.py``); the odd
    keyframes are scored at their reference poses: per-scan log-likelihood ``log p(z_k | x_k, m)``.
    Learning: batch maximum likelihood (L-BFGS on the analytic score, ``BeamModel.grad_log_likelihood``)
    over the odd keyframes of the first half, with the poses known; the hand-set defaults are
    :class:`pfslam.models.BeamModel`'s (those of the simulated experiment).
    """
    import scipy.optimize

    from mcl_experiments import build_map, load_site
    from pfslam.models import BeamModel

    out: dict = {"sites": {}}
    for site in args.sites:
        t0, c0 = time.perf_counter(), time.process_time()
        scans, _, ref = load_site(site, args.data)
        grid = build_map(scans, ref)
        K = len(scans)
        odd = np.arange(1, K, 2)
        first, second = odd[odd < K // 2], odd[odd >= K // 2]
        max_range = float(scans[0].max_range)
        Z = np.array([np.minimum(scans[k].ranges, max_range) for k in odd])
        E = np.array([grid.cast(ref[k][None], scans[k].angles, max_range)[0] for k in odd])
        E1, Z1 = E[odd < K // 2], Z[odd < K // 2]
        E2, Z2 = E[odd >= K // 2], Z[odd >= K // 2]
        default = BeamModel(max_range=max_range)
        lam = default.lambda_short
        th0 = np.array(
            [math.log(default.sigma_hit)] + [math.log(v / default.z_hit) for v in (0.05, 0.05, 0.1)]
        )

        def neg(th, E1=E1, Z1=Z1, max_range=max_range, lam=lam):
            ll, g = _beam_objective(th, E1, Z1, max_range, lam)
            return -ll, -g

        res = scipy.optimize.minimize(
            neg,
            th0, jac=True, method="L-BFGS-B", bounds=[(-6, 1), (-12, 3), (-12, 3), (-12, 3)],
        )  # fmt: skip
        learned = _beam_from_theta(res.x, max_range, lam)

        names = ("sigma_hit", "z_hit", "z_short", "z_max", "z_rand")

        def per_scan(bm, E_, Z_):
            return float(np.mean([bm.log_likelihood(E_[k : k + 1], Z_[k])[0] for k in range(E_.shape[0])]))

        rec = {
            "keyframes": K, "beams": int(Z.shape[1]), "train_scans": len(first), "test_scans": len(second),
            "default": {k: float(getattr(default, k)) for k in names},
            "learned": {k: float(getattr(learned, k)) for k in names},
            "train_per_scan_ll_default": per_scan(default, E1, Z1),
            "train_per_scan_ll_learned": per_scan(learned, E1, Z1),
            "test_per_scan_ll_default": per_scan(default, E2, Z2),
            "test_per_scan_ll_learned": per_scan(learned, E2, Z2),
            "optimizer_iterations": int(res.nit), "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0,
        }  # fmt: skip
        out["sites"][site] = rec
        print(site, json.dumps(rec), flush=True)
    return out


# ============================================================================================


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # ``plot-score`` redraws docs/marginal_score_variance.png from the JSON of ``score``
    ap.add_argument("--out", default=str(HERE / "results"), help="folder of the JSON results")
    ap.add_argument("--docs", default=str(HERE.parent / "docs"), help="folder of the figures ('' for none)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("filters")
    p.add_argument("--runs", nargs="+", default=["200", "50", "10"], help="runs (one count, or one per N)")
    p.add_argument("--N", nargs="+", default=["100", "1000", "10000"])
    p.add_argument("--models", nargs="*", default=[])
    p.add_argument("--kinds", nargs="*", default=[], help="subset of bootstrap apf pf-adapted mpf ampf")
    p.add_argument("--tag", default="", help="write marginal_filters<tag>.json (parallel jobs; see merge)")
    p = sub.add_parser("merge-filters", help="merge marginal_filters*.json of tagged jobs, print tables")
    p = sub.add_parser("score")
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--T", type=int, default=5000)
    p.add_argument("--every", type=int, default=250)
    p.add_argument(
        "--batched", action="store_true", help="all runs at once (vectorized re-implementation, much faster)"
    )
    p.add_argument(
        "--configs",
        nargs="+",
        default=["path:100", "marginal:100"],
        help="method:N, method in {path, marginal}",
    )
    # defaults: the session-5 setting (stochastic Newton with the windowed score covariance, noise-space
    # pilot, stop-turn design); session 4's was --motion-design patrol --gain 8 --kappa 0.7 --t0 100
    # --window 0 --no-center --pilot-space state --pilot-stages 1
    p = sub.add_parser("robot")
    p.add_argument("--T", type=int, default=5000)
    p.add_argument("--N", type=int, default=800)
    p.add_argument("--beams", type=int, default=36)
    p.add_argument("--t0", type=float, default=20.0)
    p.add_argument("--burn-in", type=int, default=50)
    p.add_argument(
        "--gain", type=float, default=2.0, help="step gamma_t = gain / (t0 + t)^kappa * t0^(kappa-1)"
    )
    p.add_argument("--kappa", type=float, default=1.0)
    p.add_argument("--max-step", type=float, default=0.05, help="clip of each step component (0: none)")
    p.add_argument("--data-seed", type=int, default=7, help="seed of the simulated trajectory and scans")
    p.add_argument("--switch", type=int, default=0, help="step at which the schedule turns to 1/t (0: never)")
    p.add_argument("--tau", type=float, default=300.0, help="time constant of the 1/t phase")
    p.add_argument("--filter-seed", type=int, default=8, help="seed of the particle filter")
    _add_pilot_args(p, 3200, space="noise", stages=2)
    p.add_argument("--average-from", type=int, default=0, help="first step of the Polyak average (0: T/2)")
    p.add_argument("--motion-design", default="stop-turn", choices=DESIGNS)
    p.add_argument("--window", type=int, default=200, help="forgetting window of the Fisher matrix (0: none)")
    p.add_argument(
        "--center", action=argparse.BooleanOptionalAction, default=True,
        help="Fisher matrix: covariance (not second moment) of the score increments",
    )  # fmt: skip
    p.add_argument("--tag", default="", help="write marginal_robot<tag>.json")
    p = sub.add_parser("robot-cd", help="complete-data MLE of alpha over seeds (identifiability)")
    p.add_argument("--T", type=int, default=5000)
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--data-seeds", type=int, nargs="*", default=[], help="the data of robot --data-seed S")
    p.add_argument("--tag", default="", help="write marginal_robot-cd<tag>.json")
    p.add_argument("--motion-design", default="stop-turn", choices=DESIGNS)
    p = sub.add_parser("semireal", help="beam model learned on the first half of a semi-real log")
    p.add_argument("--sites", nargs="+", default=["intel"])
    p.add_argument("--data", default=None, help="data root (default: PFSLAM_DATA or ../shared/datasets)")
    p = sub.add_parser("robot-info", help="observed-data information of the robot parameters")
    p.add_argument("--T", type=int, default=1000)
    p.add_argument("--N", type=int, default=200)
    p.add_argument("--seed", type=int, default=8, help="seed of the filter")
    p.add_argument("--data-seed", type=int, default=7, help="seed of the simulated trajectory and scans")
    _add_pilot_args(p, 0)
    p.add_argument("--tag", default="", help="write marginal_robot-info<tag>.json")
    p.add_argument("--motion-design", default="stop-turn", choices=DESIGNS)
    sub.add_parser("plot-score")
    p = sub.add_parser("plot-robot", help="relative-error paths of several robot runs, and their table")
    p.add_argument("tags", nargs="+", help="the --tag of each run (marginal_robot<tag>.json)")
    p.add_argument("--name", default="marginal_robot_estimation.png", help="file written under --docs")
    args = ap.parse_args(argv)
    if args.cmd == "plot-score":
        _plot_score(
            json.loads((Path(args.out) / "marginal_score.json").read_text()),
            Path(args.docs) / "marginal_score_variance.png",
        )
        return 0
    if args.cmd == "plot-robot":
        runs = [json.loads((Path(args.out) / f"marginal_robot{t}.json").read_text()) for t in args.tags]
        _plot_robot(runs, Path(args.docs) / args.name if args.docs else None)
        return 0
    if args.cmd == "merge-filters":
        merge_filters(Path(args.out))
        return 0
    fn = {
        "filters": cmd_filters,
        "score": cmd_score,
        "robot": cmd_robot,
        "robot-cd": cmd_robot_cd,
        "robot-info": cmd_robot_info,
        "semireal": cmd_semireal,
    }[args.cmd]
    t0 = time.perf_counter()
    res = fn(args)
    res["total_wall_s"] = round(time.perf_counter() - t0, 1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = getattr(args, "tag", "") if args.cmd in ("filters", "robot", "robot-info", "robot-cd") else ""
    (out / f"marginal_{args.cmd}{tag}.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
