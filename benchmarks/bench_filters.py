"""Benchmark of the filters layer: resampling 10^6 weights, one particle-filter step.

``run() -> dict`` times every resampler of :data:`pfslam.filters.RESAMPLERS` on ``N = M = 10^6``
random normalized weights (best of several repeats, after a warm-up call that triggers numba
compilation / cache loading), as wall-clock and as thread CPU time.  The kernels are
single-threaded numba loops, so the figures are one-core figures.  The time includes the input
checks and the drawing of the uniforms, i.e. the cost of a call of the public function.
Target: systematic <= 10 ms.

Run ``python benchmarks/bench_filters.py`` to print the results.
"""

from __future__ import annotations

import time

import numpy as np

from pfslam.filters import RESAMPLERS, ParticleFilter, ParticleState


def _best_of(fn, repeats: int) -> tuple[float, float]:
    """Best wall-clock and best thread-CPU time of ``repeats`` calls, in seconds."""
    wall = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        c1, t1 = time.thread_time(), time.perf_counter()
        wall, cpu = min(wall, t1 - t0), min(cpu, c1 - c0)
    return wall, cpu


def run(n: int = 1_000_000, repeats: int = 7, seed: int = 0) -> dict:
    """Time the resamplers and one bootstrap-filter step.

    Parameters
    ----------
    n : int
        Number of weights (and of indices drawn).
    repeats : int
        Timed repeats; the best is reported.
    seed : int

    Returns
    -------
    dict
        Flat figures: ``"<resampler>_ms"`` (best wall-clock) and ``"<resampler>_cpu_ms"`` (best
        thread CPU time, which excludes time the thread was not scheduled -- it matters on a
        shared machine) for every resampler, ``"pf_step_ms"``, ``"systematic_target_ms"`` (10) and
        ``"systematic_ok"``.
    """
    rng = np.random.default_rng(seed)
    W = rng.random(n)
    W /= W.sum()
    out: dict = {"n": n, "repeats": repeats}
    for name, res in RESAMPLERS.items():
        res(W, n, rng)  # warm-up: compile or load the numba cache
        wall, cpu = _best_of(lambda res=res: res(W, n, rng), repeats)
        out[f"{name}_ms"] = round(1e3 * wall, 3)
        out[f"{name}_cpu_ms"] = round(1e3 * cpu, 3)

    # One step of a 3-D random-walk bootstrap filter with a Gaussian likelihood (N = n).
    def propose(p, u, g):
        return p + g.normal(0.0, 0.1, size=p.shape)

    def log_weight(p, y):
        return -0.5 * np.sum((p - y) ** 2, axis=1)

    pf = ParticleFilter(propose=propose, log_weight=log_weight, ess_threshold=1.0)
    state = ParticleState.initial(rng.normal(size=(n, 3)))
    y = np.zeros(3)
    pf.step(state, None, y, rng)
    out["pf_step_ms"] = round(
        1e3 * _best_of(lambda: pf.step(state, None, y, rng), max(2, repeats // 2))[0], 1
    )
    out["systematic_target_ms"] = 10.0
    out["systematic_ok"] = out["systematic_ms"] <= 10.0
    return out


if __name__ == "__main__":
    r = run()
    print(f"resampling N = M = {r['n']:,} weights (best of {r['repeats']}, one core):")
    print(f"  {'':20s} {'wall':>8s}    {'thread CPU':>10s}")
    for name in RESAMPLERS:
        print(f"  {name:20s} {r[name + '_ms']:8.2f} ms {r[name + '_cpu_ms']:8.2f} ms")
    print(f"bootstrap PF step, N = {r['n']:,}, 3-D state: {r['pf_step_ms']:.1f} ms")
    ok = "ok" if r["systematic_ok"] else "ABOVE TARGET"
    print(f"systematic target <= {r['systematic_target_ms']:.0f} ms: {ok}")
