"""``pfslam localize`` end to end on a small simulated log (the CLI of ``pfslam/cli/localize.py``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam.cli.main import main
from pfslam.datasets.carmen import write_carmen
from pfslam.datasets.tum import read_tum, write_tum
from pfslam.maps import save_map


@pytest.fixture(scope="module")
def files(tmp_path_factory, scenario):
    d = tmp_path_factory.mktemp("loc")
    n = 80
    write_carmen(d / "run.clf", scenario.scans[:n])
    save_map(scenario.grid, d / "map")
    write_tum(d / "truth.tum", np.array([s.timestamp for s in scenario.scans[:n]]), scenario.true[:n])
    return d, n


def test_tracking_run_writes_every_output(files, scenario):
    d, n = files
    out = d / "out-track"
    x, y, t = scenario.true[0]
    rc = main(
        [
            "localize",
            str(d / "run.clf"),
            "--map",
            str(d / "map.yaml"),
            "--out",
            str(out),
            "--quiet",
            "--initial-pose",
            f"{x},{y},{t}",
            "--initial-std",
            "0.02,0.02,0.01",
            "--particles",
            "400",
            "--reference",
            str(d / "truth.tum"),
            "--update-min-d",
            "0",
            "--update-min-a",
            "0",
            "--animate",
            str(out / "cloud.gif"),
            "--frames",
            "6",
        ]
    )
    assert rc == 0
    ts, poses = read_tum(out / "trajectory.tum")
    assert len(ts) == n  # a pose for every scan
    e = np.hypot(*(poses[:, :2] - scenario.true[:n, :2]).T)
    assert np.median(e) < 0.02 and e.max() < 0.08
    s = json.loads((out / "summary.json").read_text())
    assert s["scans"] == n and s["updates"] == n
    assert s["parameters"]["beam_skip"] == 0.5  # the standard filter's default
    assert s["particles"]["final"] == 400
    assert s["errors"]["matched"] == n and s["errors"]["pos_median_m"] < 0.02
    assert s["convergence"]["first_converged_scan"] == 0
    assert s["timings"]["ms_per_update"] > 0
    assert (out / "localization.png").stat().st_size > 1000
    gif = out / "cloud.gif"
    assert gif.stat().st_size > 1000 and gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert 6 <= s["outputs"]["frames"] <= 7  # every 14th scan of 80, and the last one


def test_no_refine_reports_the_cluster_mean(files, scenario):
    """Same seed with and without ``--no-refine``: the summaries say which, the trajectories differ, and
    the refined one is no less accurate (median, 2 mm tolerance)."""
    d, n = files
    x, y, t = scenario.true[0]
    med = {}
    for flag in ([], ["--no-refine"]):
        out = d / f"out-refine{len(flag)}"
        argv = ["localize", str(d / "run.clf"), "--map", str(d / "map.yaml"), "--out", str(out), "--quiet"]
        argv += ["--initial-pose", f"{x},{y},{t}", "--initial-std", "0.02,0.02,0.01", "--particles", "300"]
        assert main(argv + ["--update-min-d", "0", "--update-min-a", "0"] + flag) == 0
        s = json.loads((out / "summary.json").read_text())
        assert s["parameters"]["refine"] is (not flag)
        _, poses = read_tum(out / "trajectory.tum")
        med[bool(flag)] = (np.median(np.hypot(*(poses[:, :2] - scenario.true[:n, :2]).T)), poses)
    assert not np.array_equal(med[False][1], med[True][1])
    assert med[False][0] <= med[True][0] + 0.002


def test_global_run_converges(files, scenario):
    d, n = files
    out = d / "out-global"
    rc = main(
        [
            "localize",
            str(d / "run.clf"),
            "--map",
            str(d / "map.yaml"),
            "--out",
            str(out),
            "--quiet",
            "--global",
            "--kld",
            "300:20000",
            "--seed",
            "3",
            "--update-min-d",
            "0",
            "--update-min-a",
            "0",
        ]
    )
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["particles"]["initial"] == 20000 and s["particles"]["final"] < 2000
    assert 0 <= s["convergence"]["first_converged_scan"] <= 15
    _, poses = read_tum(out / "trajectory.tum")
    assert np.hypot(*(poses[-1, :2] - scenario.true[n - 1, :2])) < 0.2


def test_map_yaml_missing_field_is_a_clear_error(files, tmp_path, capsys):
    d, _ = files
    bad = tmp_path / "bad.yaml"
    text = (d / "map.yaml").read_text().replace("resolution:", "# resolution:")
    bad.write_text(text)
    (tmp_path / "map.pgm").write_bytes((d / "map.pgm").read_bytes())
    rc = main(["localize", str(d / "run.clf"), "--map", str(bad), "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("pfslam: error:") and "resolution" in err and "bad.yaml" in err


def test_missing_map_image_is_a_clear_error(files, tmp_path, capsys):
    d, _ = files
    y = tmp_path / "lonely.yaml"
    y.write_text((d / "map.yaml").read_text())  # refers to map.pgm, which is not in tmp_path
    rc = main(["localize", str(d / "run.clf"), "--map", str(y), "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("pfslam: error:") and "image" in err


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--initial-pose", "1,2"], "--initial-pose"),
        (["--kld", "5000:100"], "--kld"),
        (["--animate", "x.mp4"], "--animate"),
        (["--global", "--initial-pose", "0,0,0"], "exclude"),
        (["--beam-skip", "-1"], "--beam-skip"),
        (["--model", "beam", "--beam-skip", "0.5"], "--beam-skip"),
    ],
)
def test_bad_options(files, tmp_path, capsys, argv, msg):
    d, _ = files
    rc = main(
        [
            "localize",
            str(d / "run.clf"),
            "--map",
            str(d / "map.yaml"),
            "--out",
            str(tmp_path / "o"),
            "--quiet",
            *argv,
        ]
    )
    assert rc == 2
    assert msg in capsys.readouterr().err


def test_missing_log(files, tmp_path, capsys):
    d, _ = files
    rc = main(
        [
            "localize",
            str(tmp_path / "nope.clf"),
            "--map",
            str(d / "map.yaml"),
            "--out",
            str(tmp_path / "o"),
            "--quiet",
        ]
    )
    assert rc == 2
    assert "pfslam: error:" in capsys.readouterr().err
