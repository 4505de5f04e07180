"""End-to-end CLI runs: simulate -> map -> eval, maps of real logs, the demo, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam.cli.main import main


def test_simulate_map_eval_roundtrip(tmp_path, capsys):
    sim = tmp_path / "sim"
    assert (
        main(
            [
                "simulate",
                "--seed",
                "4",
                "--out",
                str(sim),
                "--width",
                "24",
                "--height",
                "18",
                "--loops",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    for f in ("log.clf", "groundtruth.tum", "world.png", "summary.json"):
        assert (sim / f).exists(), f
    out = tmp_path / "map"
    rc = main(
        [
            "map",
            str(sim / "log.clf"),
            "--poses",
            str(sim / "groundtruth.tum"),
            "--out",
            str(out),
            "--quiet",
            "--max-insert-range",
            "5",
        ]
    )
    assert rc == 0
    for f in ("map.pgm", "map.yaml", "map.png", "summary.json"):
        assert (out / f).exists(), f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["unmatched"] == 0 and summary["inserted"] == summary["scans"] > 100

    # the map built from ground truth agrees with the world it was simulated from
    from pfslam.eval.map_quality import map_agreement
    from pfslam.maps import load_map
    from pfslam.sim import make_office

    grid = load_map(out / "map.yaml")
    world = make_office(4, width=24, height=18)
    agree = map_agreement(grid, world.to_grid(0.05), tol=0.1)
    # random readings and people end off the walls: a few percent of occupied cells are not on a wall
    assert agree.precision > 0.9, agree
    assert agree.recall > 0.6, agree

    # ground truth scored against itself: zero ATE
    capsys.readouterr()
    assert main(["eval", "ate", str(sim / "groundtruth.tum"), str(sim / "groundtruth.tum"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["ate_rmse"] < 1e-9


def test_map_with_odometry_poses_is_worse_than_ground_truth(tmp_path):
    """Known poses matter: the same log mapped with its own (noisy) odometry agrees less with the world."""
    from pfslam.eval.map_quality import map_agreement
    from pfslam.maps import load_map
    from pfslam.sim import make_office

    sim = tmp_path / "sim"
    main(
        [
            "simulate",
            "--seed",
            "5",
            "--out",
            str(sim),
            "--width",
            "24",
            "--height",
            "18",
            "--loops",
            "1",
            "--quiet",
        ]
    )
    world = make_office(5, width=24, height=18).to_grid(0.05)
    scores = {}
    for name, extra in [("gt", ["--poses", str(sim / "groundtruth.tum")]), ("odom", [])]:
        o = tmp_path / name
        assert main(["map", str(sim / "log.clf"), "--out", str(o), "--quiet", *extra]) == 0
        scores[name] = map_agreement(load_map(o / "map.yaml"), world, tol=0.1).precision
    # the odometry frame starts at the true start pose (sim default), so the two are comparable
    assert scores["gt"] > scores["odom"] + 0.05, scores


@pytest.mark.parametrize("name", ["semi/fr101", "duke-loop5", "mines1"])
def test_map_real_logs(tmp_path, dataset_path, name):
    from pfslam.datasets import registry

    dataset_path(registry.get(name).path)  # skip (or fail under CI) when missing
    extra = []
    if name.startswith("semi/"):
        from pfslam.datasets.laserlogs import semi_real

        extra = ["--poses", str(semi_real(name.split("/")[1]).reference)]
    out = tmp_path / "m"
    assert main(["map", name, "--out", str(out), "--quiet", "--max-insert-range", "5", *extra]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["inserted"] == s["scans"] and s["unmatched"] == 0
    from pfslam.maps import load_map

    g = load_map(out / "map.yaml")
    assert g.occupied_mask().sum() > 300


def test_map_semi_real_reference_is_sharp(tmp_path, dataset_path):
    """With the reference poses, scan end points of Freiburg 101 fall on the walls of the map built from
    them (median distance to the nearest occupied cell about one cell); with raw odometry they do not."""
    from pfslam.datasets import registry
    from pfslam.datasets.laserlogs import open_laser_log, semi_real
    from pfslam.datasets.tum import read_tum
    from pfslam.geometry import compose, transform_points
    from pfslam.maps import load_map
    from pfslam.types import LaserScan

    dataset_path(registry.get("semi/fr101").path)
    ref = semi_real("fr101").reference
    t_ref, p_ref = read_tum(ref)
    scans = [r for r in open_laser_log("semi/fr101") if isinstance(r, LaserScan)]
    med = {}
    for name, extra in [("ref", ["--poses", str(ref)]), ("odom", [])]:
        o = tmp_path / name
        main(["map", "semi/fr101", "--out", str(o), "--quiet", "--max-insert-range", "5", *extra])
        g = load_map(o / "map.yaml")
        df = g.distance_field()
        d = []
        for k, sc in enumerate(scans[::10]):
            pose = compose(p_ref[10 * k], sc.laser_offset) if name == "ref" else sc.laser_pose
            ok = sc.ranges < sc.max_range
            pts = transform_points(
                pose,
                np.stack([sc.ranges[ok] * np.cos(sc.angles[ok]), sc.ranges[ok] * np.sin(sc.angles[ok])], -1),
            )
            c = g.world_to_cell(pts)
            inside = (c[:, 0] >= 0) & (c[:, 0] < g.shape[1]) & (c[:, 1] >= 0) & (c[:, 1] < g.shape[0])
            d.append(df[c[inside, 1], c[inside, 0]])
        med[name] = float(np.median(np.concatenate(d)))
    assert np.allclose(t_ref[::10][: len(scans[::10])], [s.timestamp for s in scans[::10]], atol=1e-3)
    assert med["ref"] <= 0.06, med
    assert med["odom"] > 2 * med["ref"], med


def test_demo_runs(tmp_path):
    out = tmp_path / "demo"
    args = ["--loops", "1", "--people", "1", "--width", "24", "--height", "18", "--particles", "8"]
    assert main(["demo", "--out", str(out), "--quiet", *args]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["map_agreement"]["precision"] > 0.95
    assert s["map_agreement"]["recall"] > 0.6
    for f in ("map.pgm", "map.yaml", "map.png", "demo.png", "groundtruth.tum", "log.clf"):
        assert (out / f).exists(), f
    # the SLAM figure, to the bar of tests/cli/test_demo.py (5 cm ATE RMSE, at most a fifth of the
    # odometry's); measured here: 0.68 cm against the odometry's 0.76 m over 857 scans
    slam = s["slam"]
    assert slam["scans"] == s["scans"] and slam["ate"]["n"] == s["scans"] and slam["ate"]["unmatched"] == 0
    ate, odo = slam["ate"]["ate_rmse"], slam["ate_odometry"]["ate_rmse"]
    assert ate < 0.05 and ate < 0.2 * odo, (ate, odo)


def test_same_seed_same_output(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for o in (a, b):
        main(
            [
                "simulate",
                "--seed",
                "9",
                "--out",
                str(o),
                "--width",
                "24",
                "--height",
                "18",
                "--loops",
                "1",
                "--quiet",
            ]
        )
    assert (a / "log.clf").read_bytes() == (b / "log.clf").read_bytes()
    assert (a / "groundtruth.tum").read_bytes() == (b / "groundtruth.tum").read_bytes()
    for o in (a, b):
        main(
            [
                "map",
                str(o / "log.clf"),
                "--poses",
                str(o / "groundtruth.tum"),
                "--out",
                str(o / "m"),
                "--quiet",
            ]
        )
    assert (a / "m" / "map.pgm").read_bytes() == (b / "m" / "map.pgm").read_bytes()


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    assert main(["map", str(tmp_path / "nope.clf"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "nope.clf" in err and "Traceback" not in err
    bad = tmp_path / "bad.clf"
    bad.write_text("FLASER 3 1.0 2.0\n")
    assert main(["map", str(bad), "--out", str(tmp_path / "o2"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bad.clf:1" in err and "expected" in err
    traj = tmp_path / "t.tum"
    traj.write_text("0 1 2\n")
    sim = tmp_path / "sim"
    main(
        [
            "simulate",
            "--seed",
            "1",
            "--out",
            str(sim),
            "--width",
            "24",
            "--height",
            "18",
            "--loops",
            "1",
            "--quiet",
        ]
    )
    assert (
        main(["map", str(sim / "log.clf"), "--poses", str(traj), "--out", str(tmp_path / "o3"), "--quiet"])
        == 2
    )
    err = capsys.readouterr().err
    assert "t.tum" in err


def test_unknown_dataset_name_says_where_to_download(tmp_path, capsys):
    assert main(["map", "semi/nowhere", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "semi/nowhere" in err


def test_version(capsys):
    import importlib.metadata

    import pfslam

    assert main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out.strip() == pfslam.__version__ == importlib.metadata.version("pfslam")


def test_poses_that_are_a_folder_are_a_clear_error(tmp_path, capsys):
    log = tmp_path / "one.clf"
    log.write_text("FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 host 1.0\n")
    rc = main(["map", str(log), "--poses", str(tmp_path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert "Is a directory" in err and str(tmp_path) in err


def test_missing_mrclam_file_is_a_clear_error(tmp_path, capsys):
    folder = tmp_path / "mr"
    folder.mkdir()
    (folder / "Barcodes.dat").write_text("1 5\n")
    (folder / "Landmark_Groundtruth.dat").write_text("6 1.0 2.0 0.01 0.01\n")
    (folder / "Robot1_Odometry.dat").write_text("0.0 0.1 0.0\n")
    (folder / "Robot1_Measurement.dat").write_text("0.0 5 1.0 0.0\n")
    rc = main(["slam", "ekf", str(folder), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    assert "Groundtruth" in err and err.count(str(folder)) <= 2, err


def test_reader_warnings_are_one_line_messages(tmp_path, capsys):
    """A log of laser records the reader does not use: one ``pfslam: warning:`` line naming them, no
    Python source line, then the error saying what the file holds."""
    log = tmp_path / "rem.clf"
    log.write_text("".join(f"REMISSIONFLASER 2 1.0 1.0 0 0 0 0 0 0 {i}.0 host {i}.0\n" for i in range(3)))
    rc = main(["slam", "grid", str(log), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines[0].startswith("pfslam: warning: ") and "REMISSIONFLASER" in lines[0]
    assert lines[-1].startswith("pfslam: error: no laser scans found") and "3 REMISSIONFLASER lines" in err
    assert len(lines) == 2


def _flaser(n, t, x=0.0):
    ranges = " ".join(["2.0"] * n)
    pose = f"{x} 0.0 0.0 {x} 0.0 0.0"
    return f"FLASER {n} {ranges}{' ' if n else ''}{pose} {t} host {t}\n"


@pytest.mark.parametrize("command", ["map", "localize"])
def test_scans_without_beams_are_a_clear_error(tmp_path, capsys, command):
    """A log whose scans all have 0 beams used to give a 1x1 map (``map``) or a trajectory from
    nothing (``localize``); like ``slam grid`` it is an error saying so."""
    from pfslam.maps import OccupancyGrid, save_map

    log = tmp_path / "empty_scans.clf"
    log.write_text("".join(_flaser(0, 1.0 + k, 0.1 * k) + f"ODOM {0.1 * k} 0 0 0 0 0 {1.5 + k} h 0\n"
                           for k in range(5)))
    args = [command, str(log), "--out", str(tmp_path / "o"), "--quiet"]
    if command == "localize":
        _, yml = save_map(OccupancyGrid.empty(4.0, 4.0, 0.1, origin=(-2.0, -2.0)), tmp_path / "m")
        args += ["--map", str(yml)]
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    assert f"pfslam: error: {log}: expected laser readings, found 5 scans with no beams" in err
    assert not (tmp_path / "o" / "map.yaml").exists() and not (tmp_path / "o" / "trajectory.tum").exists()


def test_map_with_some_scans_without_beams_still_works(tmp_path):
    log = tmp_path / "some.clf"
    log.write_text(_flaser(0, 1.0) + _flaser(5, 2.0) + _flaser(0, 3.0))
    assert main(["map", str(log), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    # every scan has a pose (its odometry), so all three count as inserted; the beamless ones add nothing
    assert summary["scans"] == 3 and summary["inserted"] == 3 and summary["unmatched"] == 0
    from pfslam.maps import load_map

    # the five 2 m beams of the middle scan end in five occupied cells
    assert load_map(tmp_path / "o" / "map.yaml").occupied_mask().sum() == 5
