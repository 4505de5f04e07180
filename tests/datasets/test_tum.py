"""TUM trajectories: yaw <-> quaternion known answers, round trips, bad input, the semi-real references."""

from __future__ import annotations

import gzip
import math

import numpy as np
import pytest

from pfslam.datasets.carmen import iter_carmen
from pfslam.datasets.errors import DataFormatError
from pfslam.datasets.tum import quaternion_from_yaw, read_tum, write_tum, yaw_from_quaternion
from pfslam.types import LaserScan


def test_quaternion_known_values():
    q = quaternion_from_yaw([0.0, math.pi / 2, -math.pi / 2])
    s = math.sqrt(0.5)
    np.testing.assert_allclose(q, [[0, 0, 0, 1], [0, 0, s, s], [0, 0, -s, s]], atol=1e-15)
    np.testing.assert_allclose(yaw_from_quaternion(q), [0, math.pi / 2, -math.pi / 2], atol=1e-15)
    # a scaled quaternion has the same yaw; a 180 deg turn about z wraps to -pi
    assert yaw_from_quaternion([0, 0, 2.0, 2.0]) == pytest.approx(math.pi / 2)
    assert yaw_from_quaternion([0, 0, 1.0, 0.0]) == pytest.approx(-math.pi)


def test_yaw_of_tilted_quaternion_is_zyx_yaw():
    # R = Rz(0.7) Ry(0.2) Rx(-0.1): the yaw of the z-y-x Euler decomposition is 0.7
    cy, sy = math.cos(0.35), math.sin(0.35)
    cp, sp = math.cos(0.1), math.sin(0.1)
    cr, sr = math.cos(-0.05), math.sin(-0.05)
    q = [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
    assert yaw_from_quaternion(q) == pytest.approx(0.7, abs=1e-12)


@pytest.mark.parametrize("name", ["traj.tum", "traj.tum.gz"])
def test_round_trip(tmp_path, name, rng):
    t = np.sort(rng.uniform(0, 1e9, 200))
    t = np.round(t, 6)
    poses = np.column_stack([rng.uniform(-50, 50, (200, 2)), rng.uniform(-math.pi, math.pi, 200)])
    p = tmp_path / name
    write_tum(p, t, poses)
    assert (p.read_bytes()[:2] == b"\x1f\x8b") == name.endswith(".gz")
    t2, p2 = read_tum(p)
    np.testing.assert_allclose(t2, t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(p2[:, :2], poses[:, :2], rtol=0, atol=5e-7)
    # quaternions to 9 decimals -> yaw to ~2e-9 rad (wrapped difference)
    d = (p2[:, 2] - poses[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(d)) < 1e-8


def test_evo_layout(tmp_path):
    """One line per pose, 8 columns, z = 0, qx = qy = 0, unit quaternion (what evo's TUM reader takes)."""
    p = tmp_path / "t.txt"
    write_tum(p, [1.5, 2.5], [[1, 2, 0.3], [3, 4, -2.0]])
    rows = [line.split() for line in p.read_text().splitlines() if not line.startswith("#")]
    a = np.array(rows, dtype=float)
    assert a.shape == (2, 8)
    np.testing.assert_array_equal(a[:, 3:6], 0.0)
    np.testing.assert_allclose(np.linalg.norm(a[:, 4:], axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(a[0, 6:], [math.sin(0.15), math.cos(0.15)], atol=1e-9)


@pytest.mark.parametrize(
    ("line", "expected", "found"),
    [
        ("1 2 3 4 5 6 7", "8 fields", "7 fields"),
        ("1 2 3 0 0 0 x 1", "a finite number (qz)", "x"),
        ("nan 2 3 0 0 0 0 1", "a finite number (timestamp)", "nan"),
        ("1 2 3 0 0 0 0 0", "a non-zero quaternion", "0 0 0 0"),
    ],
)
def test_bad_lines(tmp_path, line, expected, found):
    p = tmp_path / "bad.tum"
    p.write_text("# header\n1 0 0 0 0 0 0 1\n" + line + "\n")
    with pytest.raises(DataFormatError) as ei:
        read_tum(p)
    assert ei.value.line == 3 and expected in ei.value.expected and ei.value.found == found


def test_empty_and_truncated(tmp_path):
    p = tmp_path / "empty.tum"
    p.write_text("# nothing\n")
    t, poses = read_tum(p)
    assert t.shape == (0,) and poses.shape == (0, 3)
    g = tmp_path / "cut.tum.gz"
    g.write_bytes(gzip.compress(b"".join(b"%d 0 0 0 0 0 0 1\n" % k for k in range(5000)))[:-200])
    with pytest.raises(DataFormatError, match="gzip"):
        read_tum(g)


def test_write_checks_shapes(tmp_path):
    with pytest.raises(ValueError, match="poses"):
        write_tum(tmp_path / "x.tum", [1.0, 2.0], np.zeros((3, 3)))
    with pytest.raises(ValueError, match="timestamps"):
        write_tum(tmp_path / "x.tum", np.zeros((2, 2)), np.zeros((2, 3)))


def test_semi_real_reference_matches_the_log(dataset_path):
    """README: the Intel reference holds the 910 corrected keyframe poses at the FLASER timestamps, and
    the semi-real log's first keyframe pose is the corrected one (the chain starts there)."""
    t, poses = read_tum(dataset_path("laser/semi-real/intel.reference.tum.gz"))
    assert t.shape == (910,) and poses.shape == (910, 3)
    scans = [r for r in iter_carmen(dataset_path("laser/semi-real/intel.clf.gz")) if isinstance(r, LaserScan)]
    ts = np.array([s.timestamp for s in scans])
    np.testing.assert_allclose(ts, t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(poses[0], scans[0].laser_pose, atol=2e-6)
    assert np.all(np.abs(poses[:, 2]) <= math.pi)
