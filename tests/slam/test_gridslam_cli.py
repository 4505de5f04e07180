"""``pfslam slam grid``: outputs, summary, interruption, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam.cli.main import main
from pfslam.datasets import read_tum
from pfslam.eval import ate
from pfslam.sim import make_office, simulate, write_log


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    run = simulate(4, world=make_office(4, 24.0, 18.0), n_loops=1, rate=2.0, lidar={"n_beams": 120})
    write_log(run, out, picture=False)
    return out / "log.clf", run


def test_slam_grid_writes_everything(sim_log, tmp_path):
    log, run = sim_log
    out = tmp_path / "grid"
    gif = out / "anim.gif"
    rc = main(["slam", "grid", str(log), "--out", str(out), "--particles", "4", "--max-scans", "70",
               "--seed", "3", "--quiet", "--animate", str(gif)])  # fmt: skip
    assert rc == 0
    for f in ("trajectory.tum", "map.pgm", "map.yaml", "map.png", "summary.json"):
        assert (out / f).exists(), f
    assert gif.exists() and gif.stat().st_size > 0
    t, poses = read_tum(out / "trajectory.tum")
    assert t.shape == (70,)  # a pose for every scan
    np.testing.assert_allclose(t, run.timestamps[:70], atol=1e-6)
    s = json.loads((out / "summary.json").read_text())
    assert s["scans"] == 70 and 0 < s["updates"] < 70
    assert s["seed"] == 3 and s["parameters"]["particles"] == 4 and not s["interrupted"]
    assert len(s["ess"]) == s["updates"] - 1  # the first scan initialises, no weighting
    for k in ("scan_matching", "map_update", "resampling", "other", "total"):
        assert k in s["timings_s"]
    assert s["peak_memory_mb"] > 0 and s["data_duration_s"] > 0 and s["wall_s"] > 0
    assert isinstance(s["log_evidence"], float) and s["log_evidence"] < 0
    assert s["map"]["shared_tiles"] > 0  # the first scan's tiles at least (measured: 9)
    _check_resamplings(s)
    # the poses: ATE RMSE against the simulated truth over these 70 scans measured 2.1 cm (seeds 0-3:
    # 1.2-2.1 cm), the odometry's 7.3 cm
    err = ate(t, poses, run.timestamps[:70], run.true_poses[:70]).summary()["ate_rmse"]
    odo = ate(run.timestamps[:70], run.odom_poses[:70], run.timestamps[:70], run.true_poses[:70]).summary()
    assert err < 0.04 < odo["ate_rmse"], (err, odo["ate_rmse"])
    yaml = (out / "map.yaml").read_text()
    assert "resolution: 0.05" in yaml and "mode: trinary" in yaml


def _check_resamplings(s):
    """GridSLAM resamples exactly at the updates whose ESS fell below ``resampleThreshold * particles``."""
    p = s["parameters"]
    assert s["resamplings"] == sum(e < p["resampleThreshold"] * p["particles"] for e in s["ess"])


def test_slam_grid_odometry_proposal(sim_log, tmp_path):
    log, run = sim_log
    rc = main(["slam", "grid", str(log), "--out", str(tmp_path / "o"), "--particles", "3",
               "--max-scans", "30", "--proposal", "odometry", "--quiet"])  # fmt: skip
    assert rc == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["parameters"]["proposal"] == "odometry" and s["scans"] == 30
    _check_resamplings(s)
    assert s["resamplings"] > 0  # three particles from the motion model: the weights soon degenerate
    t, poses = read_tum(tmp_path / "o" / "trajectory.tum")
    np.testing.assert_allclose(t, run.timestamps[:30], atol=1e-6)
    # ATE RMSE over these 30 scans measured 8.1 cm: three motion-model particles do not beat the
    # odometry (3.5 cm) this early, so the bound only keeps the trajectory on the truth
    err = ate(t, poses, run.timestamps[:30], run.true_poses[:30]).summary()["ate_rmse"]
    assert err < 0.2, err


def test_slam_grid_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.clf"
    bad.write_text("FLASER 3 1.0 2.0 x 0 0 0 0 0 0 0 host 0\n")
    rc = main(["slam", "grid", str(bad), "--out", str(tmp_path / "x"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "pfslam: error:" in err and "bad.clf:1" in err
    rc = main(["slam", "grid", "no/such/log", "--out", str(tmp_path / "y"), "--quiet"])
    assert rc == 2
    rc = main(["slam", "grid", str(bad), "--out", str(tmp_path / "z"), "--particles", "0", "--quiet"])
    assert rc == 2
    rc = main(["slam", "grid", str(bad), "--out", str(tmp_path / "z"), "--set", "ogain", "--quiet"])
    assert rc == 2


def test_slam_grid_graph_backend(sim_log, tmp_path):
    """``--backend graph`` writes the back end's trajectory beside the filter's, a pose for every scan at
    the same timestamps, and it stays on the simulated truth (ATE below 10 cm; the filter's is ~2 cm)."""
    log, run = sim_log
    out = tmp_path / "g"
    rc = main(["slam", "grid", str(log), "--out", str(out), "--particles", "4", "--max-scans", "120",
               "--backend", "graph", "--no-refine-between", "--quiet"])  # fmt: skip
    assert rc == 0
    t0, p0 = read_tum(out / "trajectory.tum")
    t1, p1 = read_tum(out / "trajectory_graph.tum")
    np.testing.assert_array_equal(t0, t1)
    assert p1.shape == (120, 3)
    s = json.loads((out / "summary.json").read_text())
    assert s["backend"]["name"] == "graph" and s["backend"]["loops"] >= 0
    assert s["parameters"]["refine_between"] is False
    assert "trajectory_graph.tum" in s["outputs"]
    err = ate(t1, p1, run.timestamps[:120], run.true_poses[:120]).summary()
    assert err["ate_rmse"] < 0.1


def test_slam_grid_bad_line_keeps_what_was_done(sim_log, tmp_path, capsys):
    """A log with a line cut in half: the scans before it are processed and written, the error
    names the file and line; ``--skip-bad-lines`` reads on past it."""
    log, _ = sim_log
    lines = log.read_text().splitlines(keepends=True)
    n_scans = 40
    k = [i for i, ln in enumerate(lines) if ln.startswith("ROBOTLASER1")][n_scans]
    cut = tmp_path / "cut.clf"
    cut.write_text("".join(lines[:k]) + lines[k][: len(lines[k]) // 2] + "\n" + "".join(lines[k + 1 :]))
    out = tmp_path / "o"
    rc = main(["slam", "grid", str(cut), "--out", str(out), "--particles", "3", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert f"cut.clf:{k + 1}:" in err and f"the {n_scans} scans before it" in err
    assert err.count("cut.clf") == 1  # named once, not "cut.clf: cut.clf:..."
    t, _ = read_tum(out / "trajectory.tum")
    assert t.shape == (n_scans,)
    assert json.loads((out / "summary.json").read_text())["scans"] == n_scans
    rc = main(["slam", "grid", str(cut), "--out", str(tmp_path / "o2"), "--particles", "3", "--quiet",
               "--skip-bad-lines"])  # fmt: skip
    assert rc == 0
    t2, _ = read_tum(tmp_path / "o2" / "trajectory.tum")
    assert t2.shape[0] > n_scans  # the scans after the bad line are read too


@pytest.mark.parametrize("cmd", [["slam", "grid"], ["map"], ["slam", "graph-refine"]])
def test_laser_commands_reject_folders_and_landmark_logs(tmp_path, capsys, cmd):
    for target, words in ((str(tmp_path), "folder"), ("mrclam6", "landmarks dataset")):
        rc = main([*cmd, target, "--out", str(tmp_path / "o"), "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err, err
        assert words in err and f"{target}: {target}:" not in err, err


def test_slam_grid_scans_without_beams_are_an_error(tmp_path, capsys):
    log = tmp_path / "empty_scans.clf"
    log.write_text("".join(f"FLASER 0 {0.1 * i} 0 0 {0.1 * i} 0 0 {i}.0 host {i}.0\n" for i in range(5)))
    rc = main(["slam", "grid", str(log), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "no beams" in err and "empty_scans.clf" in err
