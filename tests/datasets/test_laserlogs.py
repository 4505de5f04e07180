"""Laser logs by name: every laser log of the registry read with the README's counts, DP-SLAM and Mines
geometry (known values and a scan-overlap check), bad input of those formats, dispatch."""

from __future__ import annotations

import functools
import gzip
import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from pfslam.datasets import registry
from pfslam.datasets.carmen import ReadStats, iter_carmen
from pfslam.datasets.errors import DataFormatError, DataFormatWarning, DatasetNotFound
from pfslam.datasets.laserlogs import (
    DPSLAM_MAX_RANGE,
    MINES_MAX_RANGE,
    detect_format,
    iter_dpslam,
    iter_mines,
    open_laser_log,
    semi_real,
)
from pfslam.geometry.se2 import angle_diff, compose, transform_points
from pfslam.types import LaserScan, Odometry

LASER = registry.known_datasets("laser")


@functools.cache
def _read(path_str: str, name: str):
    """Read a whole log once per test session: (scans, odometry, stats)."""
    stats = ReadStats()
    scans, odo = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataFormatWarning)
        for r in open_laser_log(path_str if name == "" else name, stats=stats):
            (scans if isinstance(r, LaserScan) else odo).append(r)
    return scans, odo, stats


def _scans(dataset_path, name):
    d = registry.get(name)
    p = dataset_path(d.path)  # skip (or fail under CI=true) when missing
    return _read(str(p), name)


@pytest.mark.parametrize("name", [d.name for d in LASER])
def test_every_laser_log_reads_with_the_readme_counts(dataset_path, name):
    d = registry.get(name)
    scans, odo, stats = _scans(dataset_path, name)
    assert len(scans) == d.counts["scans"]
    if "odometry" in d.counts:
        assert len(odo) == d.counts["odometry"]
    assert stats.bad_lines == 0 and not stats.truncated
    for s in scans[:: max(1, len(scans) // 50)]:
        assert s.ranges.dtype == np.float64 and np.all(np.isfinite(s.ranges)) and np.all(s.ranges >= 0)
        assert np.all(np.isfinite(s.laser_pose)) and np.all(np.isfinite(s.odom_pose))


# beams and max range per log, from the README and the data (see the registry / reader docstrings)
GEOMETRY = {
    "killian": (180, 50.0),
    "semi/intel": (180, 81.83),
    "semi/aces": (180, 50.0),
    "semi/fr079": (360, 80.99),
    "semi/fr101": (360, 80.99),
    "semi/fr-campus": (360, 80.99),
    "semi/inf-corridor": (180, 50.0),
    "corrected/aces": (180, 50.0),
    "corrected/freiburg-079": (360, 80.99),
    "duke-loop5": (181, 8.183),
    "mines1": (682, 5.6),
    "mines2": (682, 5.6),
}


@pytest.mark.parametrize("name", list(GEOMETRY))
def test_beams_and_max_range(dataset_path, name):
    beams, mr = GEOMETRY[name]
    scans, _, _ = _scans(dataset_path, name)
    assert {s.n_beams for s in scans} == {beams}
    assert {s.max_range for s in scans} == {mr}


def test_semi_real_laser_offsets(dataset_path):
    """README: robot_frontlaser_offset is -0.04 m on Freiburg 079/101/campus, 0 elsewhere, but the FLASER
    pose *is* the laser pose (both pose fields equal): the offset stays in params, the record's is 0."""
    for name, off in [
        ("semi/fr079", -0.04),
        ("semi/fr101", -0.04),
        ("semi/fr-campus", -0.04),
        ("semi/intel", None),
    ]:
        params: dict[str, str] = {}
        first = next(
            s
            for s in iter_carmen(dataset_path(registry.get(name).path), params=params)
            if isinstance(s, LaserScan)
        )
        scans = [first]
        np.testing.assert_allclose(scans[0].laser_offset, [0, 0, 0], atol=1e-15)
        np.testing.assert_array_equal(scans[0].laser_pose, scans[0].odom_pose)
        if off is None:
            assert "robot_frontlaser_offset" not in params or float(params["robot_frontlaser_offset"]) == 0.0
        else:
            assert float(params["robot_frontlaser_offset"]) == off


def test_semi_real_timestamps_increase_and_fake_clock(dataset_path):
    """README: fr-campus and inf-corridor keyframe k (from 1) is stamped k s; elsewhere repeated
    timestamps were moved, so scan timestamps strictly increase in every semi-real log."""
    for site in registry.SEMI_REAL_SITES:
        scans, _, stats = _scans(dataset_path, f"semi/{site}")
        t = np.array([s.timestamp for s in scans])
        assert np.all(np.diff(t) > 0) and stats.backward_scan_timestamps == 0
        if site in ("fr-campus", "inf-corridor"):
            np.testing.assert_array_equal(t, np.arange(1, len(t) + 1, dtype=float))


def _overlap(scans, step, *, mirror=False, min_turn=0.15, max_pairs=60):
    """Median over scan pairs (k, k+step) taken while turning of the median distance from the points of
    scan k+step to their nearest neighbour in scan k, both mapped with the log's laser poses."""

    def pts(s):
        ok = s.ranges < s.max_range
        a = -s.angles if mirror else s.angles
        return transform_points(s.laser_pose, np.stack([s.ranges * np.cos(a), s.ranges * np.sin(a)], -1)[ok])

    d = []
    for k in range(len(scans) - step):
        if abs(angle_diff(scans[k + step].odom_pose[2], scans[k].odom_pose[2])) < min_turn:
            continue
        a, b = pts(scans[k]), pts(scans[k + step])
        if len(a) > 20 and len(b) > 20:
            d.append(np.median(cKDTree(a).query(b)[0]))
        if len(d) >= max_pairs:
            break
    assert len(d) >= 20
    return float(np.median(d))


@pytest.mark.parametrize(
    ("name", "step", "limit"), [("duke-loop5", 3, 0.2), ("mines1", 10, 0.15), ("killian", 1, 0.1)]
)
def test_geometry_makes_scans_overlap_while_turning(dataset_path, name, step, limit):
    """With the assumed beam direction (counter-clockwise from the start angle), odometry and laser
    offset, scans taken a few steps apart during turns land on each other (median NN distance below
    ``limit``, ~2-5 cells of 5 cm); mirrored beam angles do at least 2.5x worse.  Values measured:
    loop5 0.11 vs 0.47 m, mines1 0.09 vs 0.25 m, killian 0.035 vs 0.51 m."""
    scans, _, _ = _scans(dataset_path, name)
    good = _overlap(scans, step)
    bad = _overlap(scans, step, mirror=True)
    assert good < limit and bad > 2.5 * good


def test_loop5_values(dataset_path):
    scans, odo, stats = _scans(dataset_path, "duke-loop5")
    s = scans[0]
    np.testing.assert_allclose(s.angles[[0, 90, 180]], np.deg2rad([-90, 0, 90]), atol=1e-12)
    assert s.ranges[0] == 0.642 and s.timestamp == 0.0 and scans[-1].timestamp == 550.0
    np.testing.assert_array_equal(odo[0].pose, [-2.424026, 4.800517, 2.590948])
    np.testing.assert_array_equal(s.odom_pose, odo[0].pose)
    assert stats.max_range_readings == 6726  # the 8.183-8.191 m "no return" spike: 1004+5464+186+2+67+3


def test_mines_values(dataset_path):
    """First line of exp1: t = 212387282 us; encoder counts 29221 / 25178 -> zero pose; 682 beams
    from -120 deg to +120 deg; readings below 20 mm are no-returns."""
    scans, odo, stats = _scans(dataset_path, "mines1")
    s, o = scans[0], odo[0]
    assert s.timestamp == o.timestamp == pytest.approx(212.387282)
    np.testing.assert_array_equal(o.pose, [0, 0, 0])
    np.testing.assert_allclose(s.angles[[0, -1]], np.deg2rad([-120, 120]), atol=1e-12)
    np.testing.assert_allclose(s.laser_pose, [0.145, 0, 0])
    assert stats.invalid_ranges == stats.max_range_readings  # no reading of the logs reaches 5.6 m
    assert 0.5 < stats.invalid_ranges / (756 * 682) < 0.6  # 284922 of 515592 are 0 or error codes
    # line 2: left 29221 -> 29221 (0), right 25178 -> 25178: the robot has not moved
    np.testing.assert_array_equal(odo[1].pose, [0, 0, 0])
    # travelled distance: sum of the wheel increments, 2 pi r / 2000 per tick
    path = sum(np.hypot(*(b.pose[:2] - a.pose[:2])) for a, b in zip(odo, odo[1:]))
    assert 30 < path < 60


# ------------------------------------------------------------------------------- synthetic files


def test_dpslam_synthetic(tmp_path):
    p = tmp_path / "x.log"
    p.write_text("Laser 3 1 2 3\nODOMETRY 1 2 0.5\nlaser 3 1 nan -1\nOdometry 2 2 7.0\n")
    stats = ReadStats()
    recs = list(iter_dpslam(p, stats=stats))
    assert [type(r).__name__ for r in recs] == ["LaserScan", "Odometry", "LaserScan", "Odometry"]
    assert stats.scans_without_pose == 1 and stats.invalid_ranges == 2
    np.testing.assert_array_equal(recs[2].ranges, [1, DPSLAM_MAX_RANGE, DPSLAM_MAX_RANGE])
    np.testing.assert_array_equal(recs[2].odom_pose, [1, 2, 0.5])
    np.testing.assert_allclose(recs[2].angles, np.deg2rad([-90, 0, 90]))
    assert recs[3].pose[2] == pytest.approx(7.0 - 2 * math.pi)


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("Odometry 1 2", "4 fields"),
        ("Laser 3 1 2", "5 fields"),
        ("Laser 2 1 x", "a number"),
        ("7 7", "'Odometry'"),
    ],
)
def test_dpslam_bad_lines(tmp_path, line, expected):
    p = tmp_path / "x.log"
    p.write_text(f"Odometry 0 0 0\n{line}\nOdometry 1 1 1\n")
    with pytest.raises(DataFormatError) as ei:
        list(iter_dpslam(p))
    assert ei.value.line == 2 and expected in ei.value.expected
    stats = ReadStats()
    assert len(list(iter_dpslam(p, skip_bad_lines=True, stats=stats))) == 2 and stats.bad_lines == 1


def _mines_line(t_us, left, right, mm):
    f = [str(t_us), "0", str(left), str(right)] + ["0"] * 20 + [str(v) for v in mm] + ["0"]
    assert len(f) == 707
    return " ".join(f)


def test_mines_synthetic_odometry_known_answer(tmp_path):
    """Both wheels +1000 ticks = half a turn = pi r = 0.2419 m straight; then right +1000, left -1000:
    turn on the spot by 2 pi r / 2 / (2 b) * 2 = pi r / b = 1.466 rad."""
    mm = np.full(682, 1000)
    mm[0], mm[1] = 0, 15
    lines = [
        _mines_line(1_000_000, 0, 0, mm),
        _mines_line(2_000_000, 1000, 1000, mm),
        _mines_line(3_000_000, 0, 2000, mm),
    ]
    p = tmp_path / "m.dat.gz"
    p.write_bytes(gzip.compress(("\n".join(lines) + "\n").encode()))
    assert detect_format(p) == "mines"
    stats = ReadStats()
    recs = list(iter_mines(p, stats=stats))
    o = [r for r in recs if isinstance(r, Odometry)]
    s = [r for r in recs if isinstance(r, LaserScan)]
    r = 0.077
    np.testing.assert_allclose(o[1].pose, [math.pi * r, 0, 0], atol=1e-12)
    np.testing.assert_allclose(o[2].pose, [math.pi * r, 0, math.pi * r / 0.165], atol=1e-12)
    assert o[1].tv == pytest.approx(math.pi * r) and o[2].rv == pytest.approx(math.pi * r / 0.165)
    np.testing.assert_allclose(s[2].laser_pose, compose(o[2].pose, [0.145, 0, 0]))
    assert s[0].ranges[2] == 1.0 and s[0].ranges[0] == s[0].ranges[1] == MINES_MAX_RANGE
    assert stats.invalid_ranges == 6


def test_mines_bad_lines(tmp_path):
    good = _mines_line(1, 0, 0, [100] * 682)
    p = tmp_path / "m.dat"
    p.write_text(good + "\n" + good.replace(" 100 ", " 1x0 ", 1) + "\n1 2 3\n" + good + "\n")
    with pytest.raises(DataFormatError) as ei:
        list(iter_mines(p))
    assert ei.value.line == 2 and ei.value.found == "1x0"
    stats = ReadStats()
    assert len(list(iter_mines(p, skip_bad_lines=True, stats=stats))) == 4 and stats.bad_line_numbers == [
        2,
        3,
    ]


def test_detect_format(tmp_path):
    a = tmp_path / "a"
    a.write_text("# c\nODOM 0 0 0 0 0 0 1 h 1\n")
    b = tmp_path / "b"
    b.write_text("Odometry 0 0 0\n")
    assert detect_format(a) == "carmen" and detect_format(b) == "dpslam"
    assert [type(r).__name__ for r in open_laser_log(b)] == ["Odometry"]


def test_open_laser_log_errors(tmp_path):
    with pytest.raises(DatasetNotFound):
        open_laser_log("no-such-dataset-name", data=tmp_path)
    with pytest.raises(DatasetNotFound, match="Download it from: derived from the MIT Killian"):
        open_laser_log("killian", data=tmp_path)  # known name, empty data root


def test_open_laser_log_registry_max_range_by_path(dataset_path):
    """ACES's 50 m no-return code applies when the log is opened by its path as well as by name."""
    p = dataset_path("laser/semi-real/aces.clf.gz")
    by_path = next(r for r in open_laser_log(p) if isinstance(r, LaserScan))
    assert by_path.max_range == 50.0
    assert next(r for r in open_laser_log(p, max_range=60.0) if isinstance(r, LaserScan)).max_range == 60.0
    with pytest.raises(ValueError, match="landmarks dataset"):
        open_laser_log("dlr", data=p.parents[2])


def test_semi_real_paths(dataset_path):
    dataset_path("laser/semi-real/intel.clf.gz")
    s = semi_real("fr079")
    assert s.log.name == "freiburg-079.clf.gz"
    assert (
        s.reference.name == "freiburg-079.reference.tum.gz"
        and s.relations.name == "freiburg-079.relations.gz"
    )
    assert semi_real("freiburg-079") == s == semi_real("semi/fr079")
    with pytest.raises(ValueError, match="site"):
        semi_real("mars")


_TOKEN = st.one_of(
    st.integers(-(10**20), 10**20).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(alphabet="0123456789.-+eaxnif_ \t", max_size=8),
)


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_fuzz_dpslam_and_mines_raise_only_data_format_errors(tmp_path_factory, data):
    """Mutated DP-SLAM and Mines lines: strict mode raises only DataFormatError, skip mode nothing."""
    mm = [str(v) for v in (np.arange(682) * 37) % 6000]  # fixed readings; the mutations are drawn
    mines = [str(data.draw(st.integers(0, 10**9))), "0", "5", "7", *["0"] * 20, *mm, "0"]
    dp = [["Odometry", "1", "2", "0.5"], ["Laser", "3", "1", "2", "3"]]
    d = tmp_path_factory.mktemp("fz")
    for reader, fields in ((iter_mines, [mines]), (iter_dpslam, dp)):
        lines = []
        for f in fields * 2:
            f = list(f)
            for _ in range(data.draw(st.integers(0, 2))):
                i = data.draw(st.integers(0, len(f) - 1))
                if data.draw(st.booleans()):
                    f[i] = data.draw(_TOKEN)
                else:
                    del f[i]
            lines.append(" ".join(f))
        p = d / "f.log"
        p.write_text("\n".join(lines) + "\n")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                list(reader(p))
            except DataFormatError:
                pass
            stats = ReadStats()
            recs = list(reader(p, skip_bad_lines=True, stats=stats))
        assert len(recs) == stats.scans + stats.odometry


# ------------------------------------------------------------------------------- audit regressions


def test_detect_format_looks_past_a_broken_first_line(tmp_path):
    """A Mines file whose first line is cut short used to be taken for CARMEN ("expected a CARMEN
    message name" on line 1); the well-formed lines after it decide."""
    good = _mines_line(1_000_000, 0, 0, [1000] * 682)
    p = tmp_path / "m.dat"
    p.write_text(
        " ".join(good.split()[:700]) + "\n" + good + "\n" + good.replace("1000000", "2000000", 1) + "\n"
    )
    assert detect_format(p) == "mines"
    with pytest.raises(DataFormatError, match=r"m.dat:1: expected 707 fields \(Mines .dat line\)"):
        list(open_laser_log(p))
    stats = ReadStats()
    recs = list(open_laser_log(p, skip_bad_lines=True, stats=stats))
    assert sum(isinstance(r, LaserScan) for r in recs) == 2 and stats.bad_line_numbers == [1]
    # numbers only, no well-formed line: still Mines (its reader names the fields it expected)
    q = tmp_path / "short.dat"
    q.write_text("1 2 3\n4 5 6\n")
    assert detect_format(q) == "mines"
    r = tmp_path / "c.clf"
    r.write_text("FLASER 2 1\nODOM 0 0 0 0 0 0 1 h 1\n")
    assert detect_format(r) == "carmen"


def test_detect_format_follows_skip_bad_lines_on_a_damaged_gzip(tmp_path):
    """The format is detected before reading; a gzip stream damaged before the first data line used to
    raise there even with skip_bad_lines=True."""
    text = "".join(f"# comment {k} {k * 7919 % 1000}\n" for k in range(3000)) + "ODOM 0 0 0 0 0 0 1 h 1\n"
    full = gzip.compress(text.encode())
    p = tmp_path / "cut.clf.gz"
    p.write_bytes(full[: len(full) // 2])
    with pytest.raises(DataFormatError, match="gzip"):
        detect_format(p)
    assert detect_format(p, skip_bad_lines=True) == "carmen"
    stats = ReadStats()
    with pytest.warns(DataFormatWarning, match="stream ends here"):
        assert list(open_laser_log(p, skip_bad_lines=True, stats=stats)) == []
    assert stats.truncated and stats.comments > 0
    with pytest.raises(DataFormatError, match="gzip"):
        list(open_laser_log(p))


def test_dpslam_and_mines_old_mac_line_endings(tmp_path):
    p = tmp_path / "x.log"
    p.write_bytes(b"\xef\xbb\xbfOdometry 1 2 0.5\rLaser 3 1 2 3\r")
    recs = list(open_laser_log(p))
    assert [type(r).__name__ for r in recs] == ["Odometry", "LaserScan"]
