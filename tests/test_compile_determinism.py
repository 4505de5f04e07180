"""Same input, same output, whether numba compiles the kernels now or loads them from its cache.

Each case runs a small script in fresh interpreters that share one empty ``NUMBA_CACHE_DIR``: the
first compiles every kernel it calls (and writes the cache), the second loads them.  Both must print
the same hashes.  Kernel pairs that share an inlined helper are also called in both orders, since the
first compilation of a shared helper must not decide how the other kernel computes.  (The likelihood-field
kernels once differed in the last bits between a cold and a warm cache: a helper with ``fastmath`` was
inlined into a kernel without it.)
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import hashlib, sys
    import numpy as np
    from pfslam.localization.kernels import beam_loglik_kernel, field_loglik_kernel, field_loglik_skip_kernel
    from pfslam.models import OdometryMotionModel

    def h(x):
        return hashlib.sha1(np.ascontiguousarray(x).tobytes()).hexdigest()[:16]

    rng = np.random.default_rng(0)
    table = rng.normal(-2.0, 1.0, (300, 400)).astype(np.float32)
    dist = rng.uniform(0.0, 2.0, (300, 400)).astype(np.float32)
    n = 700
    P = np.column_stack([rng.uniform(3, 17, n), rng.uniform(3, 12, n), rng.uniform(-3, 3, n)])
    off = np.array([0.12, -0.03, 0.02])
    r = rng.uniform(0.3, 6.0, 60)
    a = np.linspace(-1.6, 1.6, 60)
    ex, ey = r * np.cos(a), r * np.sin(a)
    out = {}
    for name in sys.argv[1].split(","):
        o = np.empty(n)
        if name == "plain":
            field_loglik_kernel(P, off, ex, ey, table, 0.05, 0.0, 0.0, -5.0, o)
        elif name == "skip":
            use = np.ones(60, dtype=np.bool_)
            field_loglik_skip_kernel(P, off, ex, ey, table, dist, 0.05, 0.0, 0.0, -5.0, 0.3, 0.3, 0.9, o, use)
        elif name == "beam":
            zs = rng.uniform(0.0, 8.0, (n, 60))
            prm = np.array([0.8, 0.1, 0.05, 0.05, 0.1, 0.5])
            beam_loglik_kernel(zs, r, 8.0, prm, True, o, np.zeros((0, 0)))
        elif name == "motion":
            o = OdometryMotionModel((0.05, 0.005, 0.02, 0.005)).sample(P, np.array([0.4, 0.02, 0.1]), rng)
        out[name] = h(o)
    print(sorted(out.items()))
    """
)


def _run(order: str, cache: str) -> str:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT, order], env=env, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr
    return res.stdout.strip()


@pytest.mark.parametrize("order", ["plain,skip,beam,motion", "skip,plain,beam,motion"])
def test_kernels_give_the_same_bits_cold_and_warm(tmp_path, order):
    cache = str(tmp_path / "numba")
    cold = _run(order, cache)
    warm = _run(order, cache)
    assert cold == warm
    # and the other order, on a cache written by this one
    other = ",".join(reversed(order.split(",")[:2])) + ",beam,motion"
    assert _run(other, cache) == cold
