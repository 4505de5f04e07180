"""``pfslam localize --filter standard|marginal`` end to end on a simulated office (simulate, map from
ground truth, localize, score against ground truth)."""

from __future__ import annotations

import json
import math

import pytest

from pfslam.cli.main import main


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    d = tmp_path_factory.mktemp("mpfloc")
    args = ["simulate", "--seed", "4", "--out", str(d / "sim"), "--width", "24", "--height", "18"]
    assert main(args + ["--loops", "1", "--quiet"]) == 0
    args = ["map", str(d / "sim" / "log.clf"), "--poses", str(d / "sim" / "groundtruth.tum")]
    assert main(args + ["--out", str(d / "map"), "--quiet", "--max-insert-range", "5"]) == 0
    # the first 150 scans are enough (and keep the test fast)
    lines, n = [], 0
    for line in (d / "sim" / "log.clf").read_text().splitlines(keepends=True):
        n += "LASER" in line.split(" ", 1)[0]
        if n > 150:
            break
        lines.append(line)
    (d / "short.clf").write_text("".join(lines))
    first = (d / "sim" / "groundtruth.tum").read_text().splitlines()[1].split()
    return d, first


def _localize(d, first, out, *extra):
    x, y = first[1], first[2]
    yaw = 2.0 * math.atan2(float(first[6]), float(first[7]))
    return main(
        [
            "localize",
            str(d / "short.clf"),
            "--map",
            str(d / "map" / "map.yaml"),
            "--out",
            str(out),
            "--quiet",
            "--particles",
            "100",
            "--initial-pose",
            f"{x},{y},{yaw}",
            "--initial-std",
            "0.02,0.02,0.01",
            "--reference",
            str(d / "sim" / "groundtruth.tum"),
            *extra,
        ]
    )


@pytest.mark.parametrize("filt", ["standard", "marginal"])
def test_filter_choice_runs_and_tracks(sim, filt):
    """Both filters track the simulated drive (median < 3 cm, never > 0.5 m off) and summary.json
    says which filter ran; only the marginal one makes marginal updates (all but the first)."""
    d, first = sim
    out = d / f"out-{filt}"
    extra = [] if filt == "standard" else ["--filter", "marginal"]
    assert _localize(d, first, out, *extra) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["parameters"]["filter"] == filt
    assert s["errors"]["pos_median_m"] < 0.03 and s["errors"]["lost_over_0.5m"] == 0
    if filt == "marginal":
        assert s["parameters"]["proposal_fraction"] == 0.5
        assert s["counters"]["marginal_updates"] == s["updates"] - 1
    else:
        assert s["parameters"]["proposal_fraction"] is None
        assert s["counters"]["marginal_updates"] == 0
    assert (out / "trajectory.tum").exists() and (out / "localization.png").exists()


def test_bad_filter_options_are_clear_errors(sim, capsys):
    d, first = sim
    with pytest.raises(SystemExit) as e:
        _localize(d, first, d / "bad1", "--filter", "kalman")
    assert e.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
    rc = _localize(d, first, d / "bad2", "--filter", "marginal", "--proposal-fraction", "1.5")
    assert rc == 2
    assert "--proposal-fraction" in capsys.readouterr().err
