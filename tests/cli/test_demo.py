"""``pfslam demo``: grid SLAM on a simulated office, scored against the simulator's ground truth.

Known answer: the simulator's true poses.  The small world (24 x 18 m, one lap round the ring corridor,
one person, 8 particles) keeps the test to a few seconds.  Bounds: the lidar's range noise is 1 cm and
the grid 5 cm, so a run that closes its loop is at 1-2 cm ATE RMSE (seeds 0-5 of this setting:
1.28-1.51 cm, maxima 4.4-6.4 cm); 5 cm is the issue's bar.  The odometry drifts by decimetres here
(0.47-0.93 m ATE RMSE on those seeds), so "well below odometry" is checked as at most a fifth of it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam.cli.main import main

SMALL = ["--width", "24", "--height", "18", "--loops", "1", "--people", "1", "--particles", "8"]


def _tum_rows(path):
    return [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def test_demo_slam_beats_odometry_on_small_world(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quiet", "--seed", "1", *SMALL]) == 0
    s = json.loads((out / "summary.json").read_text())
    slam = s["slam"]
    assert slam["particles"] == 8 and s["parameters"]["width"] == 24.0
    assert slam["scans"] == s["scans"] and not s["interrupted"]
    assert slam["ate"]["n"] == s["scans"] and slam["ate"]["unmatched"] == 0
    ate, odo = slam["ate"]["ate_rmse"], slam["ate_odometry"]["ate_rmse"]
    assert ate < 0.05, (ate, odo)
    assert ate < 0.2 * odo, (ate, odo)
    # the SLAM map is in the odometry frame, which starts at the true pose: its walls are the world's
    assert slam["map_agreement"]["precision"] > 0.9, slam["map_agreement"]
    assert s["map_agreement"]["precision"] > 0.95  # known poses, the reference map
    for f in ("slam_trajectory.tum", "slam_map.pgm", "slam_map.yaml", "slam_map.png", "map.pgm", "demo.png"):
        assert (out / f).exists(), f
    assert len(_tum_rows(out / "slam_trajectory.tum")) == s["scans"]


def test_demo_interrupted_writes_what_it_has(tmp_path, monkeypatch):
    from pfslam.slam.gridslam import GridSLAM

    step = GridSLAM.step

    def stop_after_80(self, scan, rng):
        if self.n_scans >= 80:
            raise KeyboardInterrupt
        return step(self, scan, rng)

    monkeypatch.setattr(GridSLAM, "step", stop_after_80)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quiet", *SMALL]) == 130
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["slam"]["interrupted"] is True
    assert s["slam"]["scans"] == 80 and s["scans"] > 80
    assert s["slam"]["ate"]["n"] == 80
    assert len(_tum_rows(out / "slam_trajectory.tum")) == 80
    assert (out / "slam_map.pgm").exists() and (out / "demo.png").exists()
    assert not (out / "map.pgm").exists()  # the known-pose step is skipped after Ctrl-C


@pytest.mark.parametrize(
    "extra", [["--particles", "0"], ["--loops", "0"], ["--people", "-1"], ["--width", "10"]]
)
def test_demo_bad_options_exit_2(tmp_path, extra, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--quiet", *extra]) == 2
    assert "pfslam: error:" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_plot_demo_checks_shapes(tmp_path):
    from pfslam.sim import make_office, simulate
    from pfslam.viz.demo import plot_demo

    r = simulate(3, world=make_office(3, 24, 18), n_loops=1, duration=5.0)
    with pytest.raises(ValueError, match="slam_t, slam_poses"):
        plot_demo(r, tmp_path / "x.png", slam_t=r.timestamps, slam_poses=np.zeros((2, 3)))
    p = plot_demo(r, tmp_path / "y.png", slam_t=r.timestamps, slam_poses=r.true_poses, particles=4)
    assert p.stat().st_size > 10_000
