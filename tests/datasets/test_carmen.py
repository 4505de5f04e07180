"""CARMEN reader/writer: known answers on hand-written logs, every documented bad-input behaviour,
round trips, and the real logs (Killian timestamps vs. its relations, streaming memory on fr079)."""

from __future__ import annotations

import gzip
import math
import re
import tracemalloc
import warnings
import zlib

import numpy as np
import pytest

from pfslam.datasets.carmen import (
    DEFAULT_SICK_MAX_RANGE,
    ReadStats,
    flaser_angles_resolution,
    is_gzip,
    iter_carmen,
    iter_lines,
    read_carmen,
    write_carmen,
)
from pfslam.datasets.errors import DataFormatError, DataFormatWarning
from pfslam.datasets.relations import read_relations
from pfslam.geometry.se2 import compose
from pfslam.types import LaserScan, Odometry


def flaser(ranges, pose=(1.0, 2.0, 0.5), odom=(1.0, 2.0, 0.5), t=10.0, kind="FLASER") -> str:
    r = " ".join(str(v) for v in ranges)
    p = " ".join(str(v) for v in (*pose, *odom))
    return f"{kind} {len(ranges)} {r} {p} {t} host {t + 0.5}"


def odom(x=0.0, y=0.0, th=0.0, t=1.0, tv=0.1, rv=0.2) -> str:
    return f"ODOM {x} {y} {th} {tv} {rv} 0 {t} host {t}"


def robotlaser(ranges, start=-1.0, res=0.01, mr=30.0, lp=(1, 2, 0.3), rp=(0.9, 2, 0.3), t=5.0, rem=()) -> str:
    r = " ".join(str(v) for v in ranges)
    e = " ".join(str(v) for v in rem)
    head = f"ROBOTLASER1 0 {start} {res * len(ranges)} {res} {mr} 0.01 0 {len(ranges)} {r} {len(rem)}"
    if rem:
        head += " " + e
    p = " ".join(str(v) for v in (*lp, *rp))
    return f"{head} {p} 0 0 0 0 0 {t} host {t}"


def rl_geometry(fov, res, n) -> str:
    """A ROBOTLASER1 line of n 1 m readings with the given field of view and angular resolution."""
    r = "1.0 " * n
    return f"ROBOTLASER1 0 -1.570796 {fov} {res} 50.0 0.01 0 {n} {r}0 {'0 ' * 11}5.0 h 5.0"


def write(tmp_path, lines, name="log.clf", gz=False):
    p = tmp_path / name
    data = ("\n".join(lines) + "\n").encode()
    p.write_bytes(gzip.compress(data) if gz else data)
    return p


# ------------------------------------------------------------------------------------ known answers


def test_flaser_geometry_poses_and_timestamp(tmp_path):
    p = write(tmp_path, ["# a comment", "", flaser([1.0] * 180, pose=(1, 2, 0.5), odom=(3, 4, 0.25), t=12.5)])
    stats = ReadStats()
    (s,) = list(iter_carmen(p, stats=stats))
    assert isinstance(s, LaserScan)
    assert s.timestamp == 12.5  # the IPC timestamp, not the logger's 13.0
    assert s.line == 3
    np.testing.assert_allclose(s.laser_pose, [1, 2, 0.5])
    np.testing.assert_allclose(s.odom_pose, [3, 4, 0.25])
    # 180 beams: -90 deg, 1 deg apart -> last at +89 deg
    np.testing.assert_allclose(s.angles[[0, 1, -1]], np.deg2rad([-90, -89, 89]), atol=1e-12)
    assert s.max_range == DEFAULT_SICK_MAX_RANGE
    assert not s.angles.flags.writeable
    assert stats.lines == 3 and stats.comments == 2 and stats.scans == 1


@pytest.mark.parametrize(("n", "deg"), [(180, 1.0), (181, 1.0), (360, 0.5), (361, 0.5)])
def test_flaser_resolution_rule(n, deg):
    assert flaser_angles_resolution(n) == pytest.approx(math.radians(deg), abs=1e-15)


def test_flaser_361_spans_minus_to_plus_90(tmp_path):
    (s,) = list(iter_carmen(write(tmp_path, [flaser([2.0] * 361)])))
    np.testing.assert_allclose(s.angles[[0, 180, 360]], np.deg2rad([-90, 0, 90]), atol=1e-12)


def test_laser_offset_always_from_the_two_poses(tmp_path):
    """laser_pose = odom_pose ⊕ laser_offset holds for every record; PARAM offsets stay in params."""
    lp, op = (1.0, 2.0, 0.5), (0.9, 1.95, 0.5)
    p = write(tmp_path, [flaser([1.0] * 4, pose=lp, odom=op)])
    (s,) = list(iter_carmen(p))
    np.testing.assert_allclose(compose(s.odom_pose, s.laser_offset), s.laser_pose, atol=1e-12)
    # semi-real logs: both poses equal, PARAM says -0.04 m -> the FLASER pose is the laser pose, offset 0
    p2 = write(tmp_path, ["PARAM robot_frontlaser_offset -0.04 nohost 0", flaser([1.0] * 4)], name="b.clf")
    params: dict[str, str] = {}
    (s2,) = list(iter_carmen(p2, params=params))
    np.testing.assert_array_equal(s2.laser_offset, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(s2.laser_pose, s2.odom_pose)
    assert params == {"robot_frontlaser_offset": "-0.04"}


def test_param_max_range_applies_to_later_scans_and_override(tmp_path):
    p = write(tmp_path, [flaser([1.0] * 4), "PARAM robot_front_laser_max 80.99 h 0", flaser([1.0] * 4, t=11)])
    a, b = list(iter_carmen(p))
    assert a.max_range == DEFAULT_SICK_MAX_RANGE and b.max_range == 80.99
    a, b = list(iter_carmen(p, max_range=50.0))
    assert a.max_range == b.max_range == 50.0
    with pytest.raises(ValueError, match="max_range"):
        list(iter_carmen(p, max_range=-1.0))


def test_robotlaser1_angles_max_range_remissions(tmp_path):
    line = robotlaser([1.0, 2.0, 3.0], start=-1.0, res=0.01, mr=30.0, rem=(7, 8), t=5.25)
    (s,) = list(iter_carmen(write(tmp_path, [line])))
    np.testing.assert_allclose(s.angles, [-1.0, -0.99, -0.98], atol=1e-15)
    np.testing.assert_array_equal(s.ranges, [1.0, 2.0, 3.0])
    assert s.max_range == 30.0 and s.timestamp == 5.25
    np.testing.assert_allclose(s.laser_pose, [1, 2, 0.3])
    np.testing.assert_allclose(s.odom_pose, [0.9, 2, 0.3])
    # derived offset = between(robot, laser): (0.1, 0) in the world, rotated by -0.3 into the robot frame
    np.testing.assert_allclose(s.laser_offset, [0.1 * math.cos(0.3), -0.1 * math.sin(0.3), 0], atol=1e-12)


def test_odom_and_rawlaser_take_last_odom_pose(tmp_path):
    """A RAWLASER scan takes the last ODOM pose; one before the first ODOM line has none: it is skipped
    (not placed at the zero pose), counted and warned about once."""
    raw = "RAWLASER1 0 -1.5 3.0 0.5 20.0 0.01 0 3 1 2 3 0 7.0 host 7.0"
    p = write(tmp_path, [raw, raw, odom(1, 2, 0.3, t=6.0, tv=0.5, rv=-0.1), raw])
    stats = ReadStats()
    with pytest.warns(DataFormatWarning, match=r"log.clf:1: RAWLASER1 scan before the first ODOM") as rec:
        o, r1 = list(iter_carmen(p, stats=stats))
    assert sum(issubclass(w.category, DataFormatWarning) for w in rec) == 1
    assert isinstance(o, Odometry) and o.timestamp == 6.0 and o.tv == 0.5 and o.rv == -0.1
    np.testing.assert_array_equal(o.pose, [1, 2, 0.3])
    np.testing.assert_array_equal(r1.odom_pose, [1, 2, 0.3])
    np.testing.assert_allclose(r1.angles, [-1.5, -1.0, -0.5])
    assert r1.line == 4
    assert stats.scans_without_pose == 2 and stats.odometry == 1 and stats.scans == 1
    assert "2 RAWLASER scans before the first ODOM line were skipped" in stats.no_scans_message(p)


def test_unknown_messages_counted_and_skipped(tmp_path):
    p = write(tmp_path, ["NEFF 15", "SYNC a b", "NEFF 3", odom()])
    stats = ReadStats()
    recs = list(iter_carmen(p, stats=stats))
    assert len(recs) == 1
    assert stats.unknown == 3 and stats.unknown_types == {"NEFF": 2, "SYNC": 1}


def test_crlf_and_missing_final_newline(tmp_path):
    p = tmp_path / "crlf.clf"
    p.write_bytes((odom(t=1) + "\r\n" + odom(t=2)).encode())
    recs = list(iter_carmen(p))
    assert [r.timestamp for r in recs] == [1.0, 2.0]


def test_gzip_detected_by_magic_not_suffix(tmp_path):
    lines = [odom(t=1), odom(t=2)]
    gz_named_plain = write(tmp_path, lines, name="plain.clf.gz", gz=False)
    plain_named_gz = write(tmp_path, lines, name="packed.clf", gz=True)
    assert not is_gzip(gz_named_plain) and is_gzip(plain_named_gz)
    for p in (gz_named_plain, plain_named_gz):
        assert [r.timestamp for r in iter_carmen(p)] == [1.0, 2.0]


# ------------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("line", "expected", "found"),
    [
        ("FLASER 3 1 2 3 1 2 0.5 1 2", "12 to 14 fields for FLASER with 3 readings", "10 fields"),
        ("FLASER 3 1.0 abc 3.0 1 2 0.5 1 2 0.5 10 h 10", "a number (range reading 2 of 3)", "abc"),
        ("FLASER -3 1 2 3", "a non-negative count", "-3"),
        ("FLASER x 1 2", "an integer count", "x"),
        ("FLASER 2 1 1 nan 2 0.5 1 2 0.5 10 h 10", "a finite number (laser pose x)", "nan"),
        ("FLASER 2 1 1 1 2 0.5 1 2 0.5 inf h 10", "a finite number (IPC timestamp)", "inf"),
        ("ODOM 1 2 3", "8 to 10 fields for ODOM", "4 fields"),
        ("ODOM 1 2 z 0 0 0 1 h 1", "a number (odometry pose theta)", "z"),
        ("12.5 3 4", "a CARMEN message name", "12.5"),
        (
            "PARAM robot_frontlaser_offset abc h 0",
            "finite number as the value of PARAM robot_frontlaser_offset",
            "abc",
        ),
        ("PARAM robot_front_laser_max -5 h 0", "positive finite number", "-5"),
        ("PARAM onlyname", "PARAM name value", "PARAM onlyname"),
        (robotlaser([1.0, 2.0], mr=0.0), "a positive maximum range", "0.0"),
        ("ROBOTLASER1 0 -1 3 0.01 30 0.01 0 5 1 2", "at least 15 fields", "11 fields"),
        (rl_geometry("0.03", "0", 3), "a positive angular resolution for ROBOTLASER1 with 3 readings", "0"),
        (rl_geometry("0.02", "-0.01", 2), "a positive angular resolution", "-0.01"),
        (rl_geometry("0.02", "nan", 2), "a finite number (angular resolution)", "nan"),
        (rl_geometry("0.02", "inf", 2), "a finite number (angular resolution)", "inf"),
        (rl_geometry("0", "-0.01", 1), "a non-negative angular resolution", "-0.01"),
        (rl_geometry("nan", "0.01", 2), "a finite number (field of view)", "nan"),
        (rl_geometry("x", "0.01", 2), "a number (field of view)", "x"),
        (rl_geometry("3.14", "0.01", 3), "a field of view of 2 to 3 x the angular resolution 0.01", "3.14"),
    ],
)
def test_malformed_line_raises_with_file_line_expected_found(tmp_path, line, expected, found):
    p = write(tmp_path, [odom(t=1), line, odom(t=3)])
    it = iter_carmen(p)
    assert isinstance(next(it), Odometry)  # the good line before is yielded first
    with pytest.raises(DataFormatError) as ei:
        next(it)
    e = ei.value
    assert e.path == str(p) and e.line == 2
    assert expected in e.expected and e.found == found
    assert str(e) == f"{p}:2: expected {e.expected}, found {found!r}"
    assert isinstance(e, ValueError)


@pytest.mark.parametrize(
    ("fov", "res", "n"),
    [
        ("3.141593", "0.017453", 180),  # Killian: fov = n * res
        ("3.141593", "0.017453", 181),  # CARMEN's SICK: fov = (n - 1) * res
        ("3.142593", "0.017453", 180),  # within the tolerance
        ("4.712389", "0.004363", 1081),  # a Hokuyo UTM-30LX, resolution rounded to 6 decimals
        ("0", "0", 1),  # what write_carmen writes for one beam
        ("0", "0", 0),  # and for none
        ("0", "0.5", 0),  # no beams: the resolution does not matter
    ],
)
def testrl_geometry_accepted(tmp_path, fov, res, n):
    p = write(tmp_path, [rl_geometry(fov, res, n)])
    (scan,) = list(iter_carmen(p))
    assert scan.n_beams == n
    if n > 1:
        assert scan.angles[1] - scan.angles[0] == pytest.approx(float(res))


@pytest.mark.parametrize(
    ("fov", "res", "n", "expected"),
    [
        ("3.141593", "0", 180, "a positive angular resolution for ROBOTLASER1 with 180 readings"),
        ("3.141593", "0.017453", 90, "a field of view of 89 to 90 x the angular resolution 0.017453"),
        ("3.141593", "0.017453", 200, "a field of view of 199 to 200 x"),
        ("3.145", "0.017453", 180, "a field of view of 179 to 180 x"),  # beyond the tolerance
        ("0.5", "0", 1, "a field of view of 0 to 1 x"),
    ],
)
def test_robotlaser_bad_geometry_is_an_error_and_skippable(tmp_path, fov, res, n, expected):
    good = rl_geometry("3.141593", "0.017453", 180)
    p = write(tmp_path, [good, rl_geometry(fov, res, n), good.replace("ROBOTLASER1", "ROBOTLASER2")])
    with pytest.raises(DataFormatError, match="^" + re.escape(f"{p}:2: expected {expected}")) as ei:
        list(iter_carmen(p))
    assert ei.value.line == 2 and ei.value.found in (fov, res)
    stats = ReadStats()
    assert len(list(iter_carmen(p, skip_bad_lines=True, stats=stats))) == 2
    assert stats.bad_line_numbers == [2]
    # ROBOTLASER2 lines are checked alike
    p2 = write(tmp_path, [rl_geometry(fov, res, n).replace("ROBOTLASER1", "ROBOTLASER2")], "r2.clf")
    with pytest.raises(DataFormatError, match="ROBOTLASER2"):
        list(iter_carmen(p2))


def test_skip_bad_lines_reads_on_and_counts(tmp_path):
    p = write(tmp_path, [odom(t=1), "ODOM 1 2", "FLASER 2 1 x 0 0 0 0 0 0 5 h 5", odom(t=4), "%%%"])
    stats = ReadStats()
    recs = list(iter_carmen(p, skip_bad_lines=True, stats=stats))
    assert [r.timestamp for r in recs] == [1.0, 4.0]
    assert stats.bad_lines == 3 and stats.bad_line_numbers == [2, 3, 5]
    assert [e.line for e in stats.errors] == [2, 3, 5]
    assert stats.lines == 5


def test_invalid_ranges_replaced_by_max_range_and_counted(tmp_path):
    p = write(
        tmp_path,
        ["PARAM robot_front_laser_max 40 h 0", flaser([1.0, "nan", "inf", -2.0, "-inf", 81.91, 3.0])],
    )
    stats = ReadStats()
    (s,) = list(iter_carmen(p, stats=stats))
    np.testing.assert_array_equal(s.ranges, [1.0, 40.0, 40.0, 40.0, 40.0, 81.91, 3.0])
    assert stats.invalid_ranges == 4  # nan, inf, -2, -inf; 81.91 is a valid no-return reading
    assert stats.max_range_readings == 5  # the four replaced + 81.91 >= 40


def test_beam_count_change_allowed_counted_warned_once(tmp_path):
    p = write(tmp_path, [flaser([1.0] * 180, t=1), flaser([1.0] * 360, t=2), flaser([1.0] * 180, t=3)])
    stats = ReadStats()
    with pytest.warns(DataFormatWarning, match="number of beams changes from 180 to 360") as rec:
        scans = list(iter_carmen(p, stats=stats))
    assert [s.n_beams for s in scans] == [180, 360, 180]
    np.testing.assert_allclose(scans[1].angles[-1], math.radians(89.5))
    assert stats.beam_count_changes == 2
    assert sum(issubclass(w.category, DataFormatWarning) for w in rec) == 1


def test_backward_timestamps_kept_in_order_counted_warned(tmp_path):
    lines = [
        flaser([1.0], t=5),
        odom(t=4),
        flaser([1.0], t=3),
        odom(t=4.5),
        flaser([1.0], t=3),
        flaser([1.0], t=1),
    ]
    p = write(tmp_path, lines)
    stats = ReadStats()
    with pytest.warns(DataFormatWarning, match="earlier than the previous scan") as rec:
        recs = list(iter_carmen(p, stats=stats))
    assert [r.timestamp for r in recs] == [5, 4, 3, 4.5, 3, 1]  # file order
    assert stats.backward_scan_timestamps == 2  # 5 -> 3 and 3 -> 1; 3 -> 3 is not backwards
    assert stats.backward_odometry_timestamps == 0
    assert sum(issubclass(w.category, DataFormatWarning) for w in rec) == 1


def _gz_log(tmp_path, n=3000):
    lines = [flaser([1.0 + (k % 7) * 0.25] * 90, t=float(k), pose=(k * 0.01, 0.0, 0.0)) for k in range(n)]
    full = gzip.compress(("\n".join(lines) + "\n").encode(), compresslevel=6)
    return lines, full


@pytest.mark.parametrize("keep", [0.3, 0.7, 0.999])
def test_truncated_gzip_raises_at_last_good_line_after_yielding(tmp_path, keep):
    lines, full = _gz_log(tmp_path)
    p = tmp_path / "cut.clf.gz"
    p.write_bytes(full[: int(len(full) * keep)])
    got = []
    with pytest.raises(DataFormatError) as ei:
        for r in iter_carmen(p):
            got.append(r)
    e = ei.value
    assert "gzip" in e.expected
    assert len(got) > 0.8 * keep * len(lines)  # nearly everything decodable came out
    assert e.line == len(got)  # the error names the last complete line, which was yielded
    assert [s.timestamp for s in got] == [float(k) for k in range(len(got))]


def test_truncated_gzip_trailer_only(tmp_path):
    lines, full = _gz_log(tmp_path, n=50)
    p = tmp_path / "cut.clf.gz"
    p.write_bytes(full[:-8])  # CRC and size missing: all data there, stream not complete
    got = []
    with pytest.raises(DataFormatError) as ei:
        got.extend(iter_carmen(p))
    assert len(got) == 50 and ei.value.line == 50


def test_truncated_gzip_with_skip_bad_lines_ends_the_stream(tmp_path):
    lines, full = _gz_log(tmp_path)
    p = tmp_path / "cut.clf.gz"
    p.write_bytes(full[: len(full) // 2])
    stats = ReadStats()
    with pytest.warns(DataFormatWarning, match="stream ends here"):
        got = list(iter_carmen(p, skip_bad_lines=True, stats=stats))
    assert stats.truncated and stats.bad_lines == 1 and stats.scans == len(got) > 0


def test_corrupt_gzip_is_a_data_format_error(tmp_path):
    lines, full = _gz_log(tmp_path, n=200)
    bad = bytearray(full)
    for i in range(len(bad) // 2, len(bad) // 2 + 40):
        bad[i] ^= 0x5A
    p = tmp_path / "bad.clf.gz"
    p.write_bytes(bytes(bad))
    with pytest.raises(DataFormatError):
        list(iter_carmen(p))


def test_iter_lines_nonascii_bytes_replaced(tmp_path):
    p = tmp_path / "x.clf"
    p.write_bytes(b"# caf\xe9\nODOM 0 0 0 0 0 0 1 h 1\n")
    assert [t for _, t in iter_lines(p)] == ["# caf\ufffd", "ODOM 0 0 0 0 0 0 1 h 1"]
    assert len(list(iter_carmen(p))) == 1


# ------------------------------------------------------------------------------------ writing


@pytest.mark.filterwarnings("ignore::pfslam.datasets.errors.DataFormatWarning")  # 181/360 beams alternate
@pytest.mark.parametrize("name", ["out.clf", "out.clf.gz"])
def test_write_read_round_trip(tmp_path, name, rng):
    records = []
    off = np.array([0.12, -0.03, 0.05])
    for k in range(20):
        n = 181 if k % 2 else 360
        ang = np.linspace(-np.pi / 2, np.pi / 2, n)
        op = rng.uniform(-10, 10, 3)
        op[2] = rng.uniform(-3, 3)
        ranges = np.round(rng.uniform(0.1, 30.0, n), 4)
        ranges[:3] = [np.nan, np.inf, 30.0]
        records.append(Odometry(timestamp=1000.0 + k, pose=np.round(op, 6), tv=0.25, rv=-0.5))
        records.append(
            LaserScan(
                timestamp=1000.5 + k,
                ranges=ranges,
                angles=ang,
                max_range=30.0,
                laser_pose=compose(op, off),
                odom_pose=op,
                laser_offset=off,
            )
        )
    p = tmp_path / name
    assert write_carmen(p, records, params={"robot_use_laser": "on", "mapper_resolution": 0.025}) == 40
    assert is_gzip(p) == name.endswith(".gz")
    log = read_carmen(p)
    assert log.params == {"robot_use_laser": "on", "mapper_resolution": "0.025"}
    assert len(log.scans) == 20 and len(log.odometry) == 20
    for a, b in zip([r for r in records if isinstance(r, LaserScan)], log.scans):
        want = np.where(np.isfinite(a.ranges), a.ranges, 30.0)
        np.testing.assert_allclose(b.ranges, want, rtol=0, atol=5e-5)
        np.testing.assert_allclose(b.angles, a.angles, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.laser_pose, a.laser_pose, rtol=0, atol=5e-7)
        np.testing.assert_allclose(b.odom_pose, a.odom_pose, rtol=0, atol=5e-7)
        np.testing.assert_allclose(b.laser_offset, off, rtol=0, atol=5e-6)
        assert b.timestamp == pytest.approx(a.timestamp, abs=5e-7) and b.max_range == 30.0
    for a, b in zip([r for r in records if isinstance(r, Odometry)], log.odometry):
        np.testing.assert_allclose(b.pose, a.pose, rtol=0, atol=1e-12)  # already at the printed precision
        assert (b.tv, b.rv) == (0.25, -0.5)
    # writing what was read gives the same file (the printed precision is a fixed point)
    p2 = tmp_path / ("again_" + name)
    write_carmen(p2, [*log.odometry, *log.scans], params=log.params)
    log2 = read_carmen(p2)
    for a, b in zip(log.scans, log2.scans):
        np.testing.assert_array_equal(a.ranges, b.ranges)
        np.testing.assert_array_equal(a.laser_pose, b.laser_pose)


def test_write_rejects_bad_records(tmp_path):
    with pytest.raises(ValueError, match="expected LaserScan or Odometry"):
        write_carmen(tmp_path / "x.clf", [object()])
    uneven = LaserScan(
        timestamp=0.0,
        ranges=np.ones(4),
        angles=np.array([0.0, 0.1, 0.3, 0.4]),
        max_range=10.0,
        laser_pose=np.zeros(3),
        odom_pose=np.zeros(3),
    )
    with pytest.raises(ValueError, match="evenly spaced"):
        write_carmen(tmp_path / "y.clf", [uneven])
    with pytest.raises(ValueError, match="must be finite"):
        write_carmen(tmp_path / "w.clf", [Odometry(timestamp=0.0, pose=np.array([0.0, np.nan, 0.0]))])
    with pytest.raises(ValueError, match="without whitespace"):
        write_carmen(tmp_path / "z.clf", [], params={"a b": 1})


# ------------------------------------------------------------------------------------ real logs


def test_killian_scans_match_the_relations(dataset_path):
    """README: 3873 ROBOTLASER1 scans, 180 beams from -90 deg 1 deg apart, max 50 m; of the 4677
    relations 658 have both ends within 1 ms of a scan timestamp."""
    log = read_carmen(dataset_path("laser/mit-killian/killian.clf.gz"))
    assert len(log.scans) == 3873 and not log.odometry
    s = log.scans[0]
    assert s.n_beams == 180 and s.max_range == 50.0
    np.testing.assert_allclose(s.angles[[0, -1]], [-1.570796, -1.570796 + 179 * 0.017453], atol=1e-9)
    assert max(float(x.ranges.max()) for x in log.scans) == pytest.approx(51.16)
    rel = read_relations(dataset_path("laser/mit-killian/mit-killian.relations"))
    ts = log.scan_timestamps()
    assert np.all(np.diff(ts) > 0)

    def matched(q):
        i = np.clip(np.searchsorted(ts, q), 1, len(ts) - 1)
        return np.minimum(np.abs(ts[i] - q), np.abs(ts[i - 1] - q)) <= 1e-3

    assert len(rel) == 4677 and int(np.count_nonzero(matched(rel.t1) & matched(rel.t2))) == 658


def test_corrected_intel_backward_scan_timestamps(dataset_path):
    """The corrected Intel log has 4 scans stamped before their predecessor (counted with awk) and an
    ODOM chain that restarts at each keyframe; NEFF lines are unknown messages."""
    stats = ReadStats()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataFormatWarning)
        n = sum(1 for r in iter_carmen(dataset_path("laser/corrected/intel-corrected.log.gz"), stats=stats))
    assert n == 910 + 14541
    assert stats.backward_scan_timestamps == 4 and stats.backward_odometry_timestamps == 1498
    assert stats.unknown_types == {"NEFF": 910}


def test_streaming_fr079_peak_memory_under_5mb(dataset_path):
    """Iterating the Freiburg 079 semi-real log (4791 x 360-beam scans, ~2 MB gzip) scan by scan keeps
    the peak traced memory under 5 MB: nothing accumulates."""
    p = dataset_path("laser/semi-real/freiburg-079.clf.gz")
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        n = 0
        for r in iter_carmen(p):
            n += isinstance(r, LaserScan)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert n == 4791
    assert peak < 5e6, f"peak {peak / 1e6:.2f} MB"


# ------------------------------------------------------------------------------- audit regressions


def _gz_members_intact(tmp_path, n=200):
    lines, full = _gz_log(tmp_path, n=n)
    intact = list(iter_carmen(write(tmp_path, lines, name="intact.clf")))
    return lines, full, intact


def test_corrupt_gzip_yields_every_line_before_the_damage(tmp_path):
    """zlib raising inside a chunk used to lose the whole decompressed chunk (0 records, line 0)."""
    lines, _, intact = _gz_members_intact(tmp_path)
    head = ("\n".join(lines[:120]) + "\nFLASER 90 1.0").encode()  # 120 lines and a cut one
    c = zlib.compressobj(6, zlib.DEFLATED, 31)
    first = c.compress(head) + c.flush(zlib.Z_FULL_FLUSH)  # byte-aligned: the next block starts here
    rest = bytearray(c.compress(("\n".join(lines[120:]) + "\n").encode()) + c.flush())
    rest[0] = 0x07  # a final block of the reserved type 3: zlib stops right there ("invalid block type")
    p = tmp_path / "bad.clf.gz"
    p.write_bytes(first + bytes(rest))
    assert p.stat().st_size < 1 << 16  # one read chunk: the old reader lost all of it
    got = []
    with pytest.raises(DataFormatError) as ei:
        for r in iter_carmen(p):
            got.append(r)
    assert [s.timestamp for s in got] == [s.timestamp for s in intact[:120]]
    e = ei.value
    assert e.path == str(p) and e.line == 120 and "corrupt gzip data" in e.expected
    assert e.found == "FLASER 90 1.0"
    # skip_bad_lines: the same records, then the stream ends with a warning
    stats = ReadStats()
    with pytest.warns(
        DataFormatWarning, match=r"bad.clf.gz:120: expected a complete gzip .*stream ends here"
    ):
        kept = list(iter_carmen(p, skip_bad_lines=True, stats=stats))
    assert len(kept) == 120 and stats.truncated and stats.bad_line_numbers == [120]


def test_gzip_bad_crc_yields_all_lines_then_raises(tmp_path):
    lines, full, intact = _gz_members_intact(tmp_path, n=50)
    bad = bytearray(full)
    bad[-8] ^= 0xFF  # CRC32 of the trailer
    p = tmp_path / "crc.clf.gz"
    p.write_bytes(bytes(bad))
    got = []
    with pytest.raises(DataFormatError, match=r"crc.clf.gz:50: expected a complete gzip stream"):
        got.extend(iter_carmen(p))
    assert len(got) == 50


def test_multi_member_gzip_and_zero_padding(tmp_path):
    a = (odom(t=1) + "\n").encode()
    b = (odom(t=2) + "\n").encode()
    p = tmp_path / "m.clf.gz"
    p.write_bytes(gzip.compress(a) + gzip.compress(b) + b"\0" * 16)
    assert [r.timestamp for r in iter_carmen(p)] == [1.0, 2.0]


@pytest.mark.parametrize("gz", [False, True])
def test_bom_and_old_mac_line_endings(tmp_path, gz):
    body = "\r".join(["# header", odom(t=1), odom(t=2), flaser([1.0, 2.0], t=3)]) + "\r"
    data = b"\xef\xbb\xbf" + body.encode()
    p = tmp_path / "mac.clf"
    p.write_bytes(gzip.compress(data) if gz else data)
    assert [t for _, t in iter_lines(p)][0] == "# header"
    stats = ReadStats()
    recs = list(iter_carmen(p, stats=stats))
    assert [r.timestamp for r in recs] == [1.0, 2.0, 3.0] and stats.lines == 4
    bom_first = tmp_path / "bom_first.clf"
    bom_first.write_bytes(b"\xef\xbb\xbf" + (odom(t=5) + "\n").encode())
    assert [r.timestamp for r in iter_carmen(bom_first)] == [5.0]  # used to be a bad message name


def test_bom_in_tum_file(tmp_path):
    from pfslam.datasets.tum import read_tum

    p = tmp_path / "t.tum"
    p.write_bytes(b"\xef\xbb\xbf1.0 1 2 0 0 0 0 1\n2.0 3 4 0 0 0 0 1\n")
    ts, poses = read_tum(p)
    assert ts.tolist() == [1.0, 2.0] and poses[0, :2].tolist() == [1.0, 2.0]


def test_crlf_split_across_read_chunks(tmp_path):
    """A \\r\\n whose \\r ends one 64 KiB read and whose \\n starts the next is one line end."""
    first = "# " + "x" * ((1 << 16) - 3)  # with its \r this line fills the first chunk exactly
    p = tmp_path / "c.clf"
    p.write_bytes((first + "\r\n" + odom(t=1) + "\r\n" + odom(t=2) + "\r\n").encode())
    got = list(iter_lines(p))
    assert [n for n, _ in got] == [1, 2, 3] and got[1][1] == odom(t=1)


def robotlaser2(ranges, **kw) -> str:
    return robotlaser(ranges, **kw).replace("ROBOTLASER1", "ROBOTLASER2", 1)


def test_robotlaser2_is_read_as_the_rear_laser(tmp_path):
    """ROBOTLASER2 used to be counted as unknown and never reported; like RLASER it is read."""
    p = write(tmp_path, [robotlaser2([1.0, 2.0], start=1.5, mr=20.0, lp=(1, 2, 3.0), rp=(1.2, 2, -0.1), t=4)])
    stats = ReadStats()
    (s,) = list(iter_carmen(p, stats=stats))
    np.testing.assert_allclose(s.angles, [1.5, 1.51])
    assert s.max_range == 20.0 and s.timestamp == 4.0 and stats.unknown == 0
    np.testing.assert_allclose(compose(s.odom_pose, s.laser_offset), s.laser_pose, atol=1e-12)


def test_unused_laser_types_are_warned_counted_and_explained(tmp_path):
    rem = "REMISSIONFLASER 2 1.0 0.5 2.0 0.5 0 0 0 0 0 0 3.0 host 3.0"
    p = write(tmp_path, ["NEFF 3", rem, odom(t=1), rem, rem], name="rem.clf")
    stats = ReadStats()
    with pytest.warns(DataFormatWarning) as rec:
        recs = list(iter_carmen(p, stats=stats))
    msgs = [str(w.message) for w in rec if issubclass(w.category, DataFormatWarning)]
    assert len(msgs) == 1  # once per type, with the count, the file and the first line
    assert "rem.clf: 3 REMISSIONFLASER lines (the first on line 2)" in msgs[0]
    assert len(recs) == 1 and stats.scans == 0
    assert stats.unused_laser_types == {"REMISSIONFLASER": 3}
    assert stats.unknown_types == {"NEFF": 1, "REMISSIONFLASER": 3}
    msg = stats.no_scans_message(p)
    assert msg.startswith(
        f"no laser scans found in {p}; it holds 3 REMISSIONFLASER lines, which are not read"
    )
    assert "ROBOTLASER2" in msg  # says what is read


def rawlaser(kind, ranges, t) -> str:
    r = " ".join(str(v) for v in ranges)
    return f"{kind} 0 -1.0 2.0 1.0 20.0 0.01 0 {len(ranges)} {r} 0 {t} host {t}"


def test_rawlaser2_gets_the_rear_laser_mount_from_params(tmp_path):
    lines = [
        "PARAM robot_frontlaser_offset 0.1",
        "PARAM robot_rearlaser_offset -0.2",
        f"PARAM robot_rearlaser_angular_offset {math.pi}",
        odom(1.0, 2.0, 0.5, t=1),
        rawlaser("RAWLASER1", [1, 2, 3], t=2),
        rawlaser("RAWLASER2", [1, 2, 3], t=2),
        rawlaser("RAWLASER3", [1, 2, 3], t=2),
    ]
    f, r, other = [s for s in iter_carmen(write(tmp_path, lines)) if isinstance(s, LaserScan)]
    np.testing.assert_allclose(f.laser_offset, [0.1, 0, 0])
    np.testing.assert_allclose(r.laser_offset, [-0.2, 0, math.pi])
    np.testing.assert_allclose(r.laser_pose, compose(np.array([1.0, 2.0, 0.5]), r.laser_offset))
    np.testing.assert_allclose(other.laser_offset, 0)
    with pytest.raises(
        DataFormatError, match=r":1: expected a finite number as the value of PARAM robot_rear"
    ):
        list(iter_carmen(write(tmp_path, ["PARAM robot_rearlaser_side_offset abc"], name="bad.clf")))


def test_rawlaser_duplicates_of_robotlaser_are_skipped(tmp_path):
    """A log with RAWLASER1 and ROBOTLASER1 lines for the same scans used to give each scan twice."""
    lines = [odom(t=0.5)]
    for k in range(3):
        lines += [rawlaser("RAWLASER1", [1, 2, 3], t=k + 1), robotlaser([1, 2, 3], t=k + 1)]
    stats = ReadStats()
    with pytest.warns(DataFormatWarning, match=r"log.clf:2: skipping the RAWLASER1 lines") as rec:
        scans = [s for s in iter_carmen(write(tmp_path, lines), stats=stats) if isinstance(s, LaserScan)]
    assert sum(issubclass(w.category, DataFormatWarning) for w in rec) == 1
    assert [s.timestamp for s in scans] == [1.0, 2.0, 3.0] and [s.line for s in scans] == [3, 5, 7]
    assert stats.duplicate_scans == {"RAWLASER1": 3} and stats.scans == 3


def test_robotlaser_appearing_late_switches_rawlaser_off(tmp_path, monkeypatch):
    import pfslam.datasets.carmen as carmen

    monkeypatch.setattr(carmen, "_HEAD_LINES", 2)  # the first ROBOTLASER1 is past the look-ahead
    lines = [odom(t=0.5), rawlaser("RAWLASER1", [1], t=1), rawlaser("RAWLASER1", [1], t=2)]
    lines += [robotlaser([1], t=2), rawlaser("RAWLASER1", [1], t=3), robotlaser([1], t=3)]
    stats = ReadStats()
    with pytest.warns(DataFormatWarning, match="the first ROBOTLASER1 line comes after 2 RAWLASER1 lines"):
        scans = [s for s in iter_carmen(write(tmp_path, lines), stats=stats) if isinstance(s, LaserScan)]
    assert [s.line for s in scans] == [2, 3, 4, 6] and stats.duplicate_scans == {"RAWLASER1": 1}
