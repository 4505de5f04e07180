"""Plots of pfslam.eval results (pfslam.viz.eval_plots): files written, plotted data as computed.

Kept in tests/eval beside the results they draw (the viz tests belong to another layer).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from pfslam.eval import ate, consistency, relation_error
from pfslam.geometry import between, compose
from pfslam.viz.eval_plots import plot_ate, plot_nees, plot_relation_errors

PNG = b"\x89PNG\r\n\x1a\n"


def _traj(n=60):
    rng = np.random.default_rng(4)
    x = np.zeros((n, 3))
    for k in range(1, n):
        x[k] = compose(x[k - 1], [0.3, 0.0, rng.normal(0, 0.2)])
    return np.arange(n, dtype=float), x


def test_relation_plot(tmp_path):
    t, x = _traj()
    i = np.arange(len(t) - 3)
    rel = SimpleNamespace(t1=t[i], t2=t[i + 3], delta=between(x[i], x[i + 3]))
    est = x.copy()
    est[:, :2] *= 1.1
    res = relation_error(t, est, rel)
    out = tmp_path / "rel.png"
    fig = plot_relation_errors(res, out, title="synthetic")
    assert out.read_bytes()[:8] == PNG
    assert len(fig.axes) == 3
    # the time panel shows exactly the per-relation translational errors
    line = fig.axes[2].lines[0]
    np.testing.assert_allclose(line.get_ydata(), res.trans[np.argsort(res.t1, kind="stable")])
    assert "synthetic" in fig.get_suptitle()
    # no matched relation: still a figure, says so
    empty = relation_error(t + 100.0, est, rel)
    assert "no matched" in plot_relation_errors(empty).get_suptitle()


def test_ate_plot(tmp_path):
    t, x = _traj()
    est = compose(np.array([1.0, 2.0, 0.5]), x)
    res = ate(t, est, t, x)
    out = tmp_path / "ate.png"
    fig = plot_ate(res, out)
    assert out.read_bytes()[:8] == PNG
    ax_xy, ax_e = fig.axes
    # the aligned estimate is drawn on top of the reference
    np.testing.assert_allclose(ax_xy.lines[1].get_xdata(), x[:, 0], atol=1e-9)
    np.testing.assert_allclose(ax_e.lines[0].get_ydata(), res.error_xy)


def test_nees_plot(tmp_path):
    rng = np.random.default_rng(0)
    res = consistency(rng.chisquare(3, size=(20, 50)), dof=3)
    out = tmp_path / "nees.png"
    fig = plot_nees(res, out)
    assert out.read_bytes()[:8] == PNG
    ax = fig.axes[0]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), res.mean)
    np.testing.assert_allclose(ax.lines[1].get_ydata(), res.lower)
    np.testing.assert_allclose(ax.lines[2].get_ydata(), res.upper)
