"""Tests of the ``pfslam slam graph-opt`` / ``graph-refine`` commands (pfslam.cli.slam_graph)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from pfslam.cli import slam_graph
from pfslam.cli.main import InputError
from pfslam.datasets.g2o import PoseGraph, read_g2o, write_g2o
from pfslam.geometry import between, compose


def _parser():
    p = argparse.ArgumentParser(prog="pfslam slam")
    slam_graph.register(p.add_subparsers(dest="algorithm"))
    return p


def _square_graph(tmp_path):
    """A 4 m square, 4 poses per side, exact edges (odometry and one loop back to 0); the vertex values
    chain the odometry with a 0.05 rad heading bias per step."""
    true = [np.zeros(3)]
    for k in range(1, 17):
        true.append(compose(true[-1], [1.0, 0.0, np.pi / 2 if k % 4 == 0 else 0.0]))
    true = np.array(true)
    edges = [(k, k + 1) for k in range(16)] + [(0, 16)]
    Z = between(true[[i for i, _ in edges]], true[[j for _, j in edges]])
    P = [true[0]]
    for k in range(16):
        P.append(compose(P[-1], Z[k] + [0.0, 0.0, 0.05]))
    g = PoseGraph(
        pose_ids=np.arange(17, dtype=np.int64),
        poses=np.array(P),
        edges=np.array(edges, np.int64),
        measurements=Z,
        information=np.tile(np.diag([100.0, 100.0, 400.0]), (17, 1, 1)),
    )
    path = tmp_path / "square.g2o"
    write_g2o(path, g)
    return path


def test_graph_opt_writes_outputs(tmp_path):
    """The optimized graph is the true square (χ² ~ 0, poses to 1e-6), the summary's χ² is the χ² of
    the written file, and the PNG exists."""
    path = _square_graph(tmp_path)
    out = tmp_path / "out"
    a = _parser().parse_args(["graph-opt", str(path), "--out", str(out), "--quiet"])
    assert a.func(a) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["initial_chi2"] > 100 and s["chi2"] < 1e-12
    assert s["converged"]
    g = read_g2o(out / "optimized.g2o")
    corners = g.poses[[0, 4, 8, 12, 16]]
    np.testing.assert_allclose(corners[:, :2], [[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]], atol=1e-5)
    from pfslam.slam.graph import graph_chi2

    assert graph_chi2(read_g2o(out / "optimized.g2o")) == pytest.approx(s["chi2"], rel=1e-4, abs=1e-6)
    assert (out / "graph.png").stat().st_size > 1000


def test_graph_opt_bad_input(tmp_path):
    bad = tmp_path / "bad.g2o"
    bad.write_text("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 x\n")
    a = _parser().parse_args(["graph-opt", str(bad), "--out", str(tmp_path / "o"), "--quiet"])
    with pytest.raises(InputError, match="bad.g2o"):
        a.func(a)
    a = _parser().parse_args(
        ["graph-opt", str(tmp_path / "nope.g2o"), "--out", str(tmp_path / "o"), "--quiet"]
    )
    with pytest.raises(InputError):
        a.func(a)


def test_graph_refine_on_simulated_log(tmp_path):
    """``graph-refine`` on a simulated CARMEN log: a pose for every scan, closer to the truth than the
    odometry (ATE RMSE at most a tenth of it), and the keyframe graph written."""
    from pfslam.datasets.tum import read_tum
    from pfslam.eval.trajectory import ate
    from pfslam.sim import scenario
    from pfslam.sim.world import make_office

    r = scenario.simulate(
        2, world=make_office(2, 24, 18), n_loops=2, visit_rooms=0.0, rate=2.0,
        lidar={"n_beams": 180, "max_range": 12.0}, alpha=[0.02, 0.005, 0.02, 0.005],
    )  # fmt: skip
    paths = scenario.write_log(r, tmp_path / "sim", picture=False)
    out = tmp_path / "out"
    a = _parser().parse_args(
        ["graph-refine", str(paths["log"]), "--out", str(out), "--quiet", "--set", "match_range=12"]
    )
    assert a.func(a) == 0
    t, P = read_tum(out / "trajectory.tum")
    assert P.shape == (len(r.scans), 3)
    a0 = ate(r.timestamps, r.odom_poses, r.timestamps, r.true_poses).summary()["ate_rmse"]
    a1 = ate(t, P, r.timestamps, r.true_poses).summary()["ate_rmse"]
    assert a1 < 0.1 * a0
    s = json.loads((out / "summary.json").read_text())
    assert s["loops_accepted"] > 10 and (out / "keyframes.g2o").exists()
