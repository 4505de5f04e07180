"""MRCLAM reader: record counts of the released dataset 6 and the 50 Hz copies of datasets 1 and 2,
barcode -> subject mapping checked against the Vicon ground truth, synthetic folders, bad lines."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from pfslam.datasets.errors import DataFormatError
from pfslam.datasets.mrclam import MRCLAMMeasurements, read_mrclam, split_measurements
from pfslam.geometry.se2 import angle_diff

RAW6 = "landmarks/mrclam/raw/MRCLAM_Dataset6"
SYNC1 = "landmarks/mrclam/synced-50hz/MRCLAM_Dataset1"
SYNC2 = "landmarks/mrclam/synced-50hz/MRCLAM_Dataset2"

HEADER = "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\n# Time [s] ...\n"


def _folder(tmp_path: Path, *, header: bool, gz: bool, meas: str | None = None) -> Path:
    d = tmp_path / ("hdr" if header else "sync")
    d.mkdir()
    h = HEADER if header else ""

    def put(name: str, body: str, always_header: bool = False) -> None:
        text = (HEADER if always_header else h) + body
        if gz:
            with gzip.open(d / (name + ".gz"), "wt") as f:
                f.write(text)
        else:
            (d / name).write_text(text)

    put("Barcodes.dat", "1\t5\n2\t14\n6\t63\n7\t81\n", always_header=True)
    put("Landmark_Groundtruth.dat", "6\t1.0\t2.0\t0.001\t0.002\n7\t-1.0\t0.5\t0.003\t0.004\n", True)
    for r in (1, 2):
        put(f"Robot{r}_Odometry.dat", "0 0 0\n0.02 0.1 -0.2\n0.04 0.1 -0.2\n")
        put(f"Robot{r}_Groundtruth.dat", "0 0 0 3.141592653589793\n0.02 0.001 0 0\n")
        put(
            f"Robot{r}_Measurement.dat",
            meas if (meas is not None and r == 2) else "0.02 63 1.5 0.1\n0.02 43 2.0 0.0\n0.04 14 3.0 -0.5\n",
        )
    return d


@pytest.mark.parametrize("header, gz", [(True, False), (False, True)])
def test_synthetic_folder(tmp_path, header, gz):
    m = read_mrclam(_folder(tmp_path, header=header, gz=gz))
    assert m.synced is (not header)
    assert m.n_robots == 2 and [r.number for r in m.robots] == [1, 2]
    r = m.robot(1)
    np.testing.assert_array_equal(r.odometry_time, [0, 0.02, 0.04])
    np.testing.assert_array_equal(r.odometry, [[0, 0], [0.1, -0.2], [0.1, -0.2]])
    np.testing.assert_allclose(r.groundtruth[0], [0, 0, -np.pi])  # wrapped to [-pi, pi)
    # barcode 63 -> subject 6 (landmark), 14 -> subject 2 (robot), 43 unknown: skipped and counted
    assert r.measurements.subject.tolist() == [6, 2]
    assert r.measurements.barcode.tolist() == [63, 14]
    np.testing.assert_array_equal(r.measurements.z, [[1.5, 0.1], [3.0, -0.5]])
    assert r.skipped_barcodes == {43: 1}
    assert m.skipped_barcodes == {43: 2}
    lm, rb = split_measurements(r.measurements)
    assert lm.subject.tolist() == [6] and rb.subject.tolist() == [2]
    np.testing.assert_array_equal(m.landmark_position([7, 6]), [[-1.0, 0.5], [1.0, 2.0]])
    np.testing.assert_array_equal(m.landmark_std, [[0.001, 0.002], [0.003, 0.004]])
    with pytest.raises(ValueError):
        m.robot(3)
    with pytest.raises(ValueError):
        m.landmark_position([1])


@pytest.mark.parametrize(
    "meas, line, what",
    [
        ("0.02 63 1.5\n", 3, "4 columns"),
        ("0.02 63 1.5 0.1\n0.04 6x3 1.5 0.1\n", 4, "numbers"),
        ("0.02 63.5 1.5 0.1\n", 3, "integer"),
        ("0.02 63 nan 0.1\n", 3, "finite"),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path, meas, line, what):
    d = _folder(tmp_path, header=True, gz=False, meas=meas)
    with pytest.raises(DataFormatError) as exc:
        read_mrclam(d)
    assert exc.value.path.endswith("Robot2_Measurement.dat")
    assert exc.value.line == line  # two header lines come first
    assert what in exc.value.expected


def test_missing_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_mrclam(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="Barcodes"):
        read_mrclam(tmp_path)


def test_measurements_shape_check():
    with pytest.raises(ValueError):
        MRCLAMMeasurements(np.zeros(3), np.zeros(3, np.int64), np.zeros(2, np.int64), np.zeros((3, 2)))


# ----------------------------------------------------------------------------------------------
# the real datasets

# data lines of each released file of dataset 6 (file lines minus the 4 header lines)
RAW6_COUNTS = {
    1: (61785, 1942, 49241),
    2: (65005, 4031, 59705),
    3: (61158, 5627, 56977),
    4: (52916, 2399, 61714),
    5: (60567, 5378, 57467),
}


@pytest.mark.dataset
def test_dataset6_counts(dataset_path):
    m = read_mrclam(dataset_path(RAW6))
    assert not m.synced
    assert [r.number for r in m.robots] == [1, 2, 3, 4, 5]
    assert m.landmark_subjects.tolist() == list(range(6, 21))  # 15 landmarks
    assert m.barcode_subjects.tolist() == list(range(1, 21))
    for r in m.robots:
        n_odo, n_meas, n_gt = RAW6_COUNTS[r.number]
        assert len(r.odometry_time) == n_odo
        assert len(r.groundtruth_time) == n_gt
        assert len(r.measurements) + sum(r.skipped_barcodes.values()) == n_meas
    # unknown barcodes: 43 once (robot 1), 34 twice (robot 3), 50 three times (robot 4)
    assert m.skipped_barcodes == {34: 2, 43: 1, 50: 3}
    assert m.robot(1).skipped_barcodes == {43: 1}
    # README: robot 1's ground truth covers 772 s of its 888 s of odometry
    r1 = m.robot(1)
    assert abs((r1.groundtruth_time[-1] - r1.groundtruth_time[0]) - 772) < 1
    assert abs((r1.odometry_time[-1] - r1.odometry_time[0]) - 888) < 1


def _residuals(m, r, meas):
    """Measured minus predicted (range, bearing) from the Vicon poses (nearest-later sample)."""
    t = r.groundtruth_time
    meas = meas.select((meas.time >= t[0]) & (meas.time <= t[-1]))
    i = np.searchsorted(t, meas.time)
    pose = r.groundtruth[i]
    if meas.subject.size and meas.subject.min() >= 6:
        target = m.landmark_position(meas.subject)
    else:
        target = np.empty((len(meas), 2))
        for s in np.unique(meas.subject):
            other = m.robot(int(s))
            sel = meas.subject == s
            j = np.searchsorted(other.groundtruth_time, meas.time[sel])
            j = np.clip(j, 0, len(other.groundtruth) - 1)
            target[sel] = other.groundtruth[j, :2]
    d = target - pose[:, :2]
    dr = meas.z[:, 0] - np.hypot(d[:, 0], d[:, 1])
    db = angle_diff(meas.z[:, 1], np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2])
    return dr, db


@pytest.mark.dataset
def test_dataset6_subjects_agree_with_groundtruth(dataset_path):
    # with the right barcode -> subject map the measurements fit the Vicon geometry to ~0.1 m and
    # ~0.01 rad (median); a wrong map puts landmarks metres away (the room is 15 m x 8 m)
    raw6 = read_mrclam(dataset_path(RAW6))
    for r in raw6.robots:
        lm, rb = r.split_measurements()
        assert lm.subject.min() >= 6 and set(rb.subject.tolist()) == {1, 2, 3, 4, 5} - {r.number}
        dr, db = _residuals(raw6, r, lm)
        assert np.median(np.abs(dr)) < 0.2 and np.median(np.abs(db)) < 0.03
        dr, db = _residuals(raw6, r, rb)
        assert np.median(np.abs(dr)) < 0.3 and np.median(np.abs(db)) < 0.05


@pytest.mark.dataset
@pytest.mark.parametrize("rel, n, skipped", [(SYNC1, 75000, {43: 3}), (SYNC2, 94999, {34: 1, 43: 2, 52: 8})])
def test_synced_datasets(dataset_path, rel, n, skipped):
    m = read_mrclam(dataset_path(rel))
    assert m.synced
    assert [r.number for r in m.robots] == [1, 2, 3, 4, 5]
    assert len(m.landmark_subjects) == 15
    assert m.skipped_barcodes == skipped
    for r in m.robots:
        # one 50 Hz clock from 0 s shared by odometry and ground truth; the files print it with 5
        # significant digits (1000, 1000, 1000, 1000.1, ...) and the reader restores 0.02 k
        assert len(r.odometry_time) == len(r.groundtruth_time) == n
        np.testing.assert_allclose(r.odometry_time, 0.02 * np.arange(n), rtol=0, atol=1e-9)
        assert np.all(np.diff(r.odometry_time) > 0.019)
        np.testing.assert_array_equal(r.groundtruth_time, r.odometry_time)
        lm, _ = r.split_measurements()
        dr, db = _residuals(m, r, lm)
        assert np.median(np.abs(dr)) < 0.2 and np.median(np.abs(db)) < 0.03


def test_synced_clock_restored_from_five_digit_times(tmp_path):
    d = _folder(tmp_path, header=False, gz=False)
    ticks = 999.9 + 0.02 * np.arange(20)
    (d / "Robot1_Odometry.dat").write_text("".join(f"{t:.5g} 0.1 0\n" for t in ticks))
    (d / "Robot2_Odometry.dat").write_text("0 0 0\n0.02 0 0\n0.05 0 0\n")  # not a grid: kept
    m = read_mrclam(d)
    assert m.synced
    np.testing.assert_allclose(m.robot(1).odometry_time, ticks, rtol=0, atol=1e-9)
    assert len(np.unique(np.round(ticks, 1))) < 20  # the printed clock did repeat
    np.testing.assert_array_equal(m.robot(2).odometry_time, [0, 0.02, 0.05])


def test_repair_wrapped_headings_restores_circular_interpolation():
    from pfslam.datasets.mrclam import repair_wrapped_headings

    # a robot turning at 0.3 rad/s through +pi, sampled at 50 Hz; a resampler interpolated the
    # wrapped heading linearly between 10 Hz source samples, so each crossing sweeps through 0
    t = 0.02 * np.arange(496)  # ends on a source sample
    true = 2.8 + 0.3 * t  # crosses pi at t = 1.13 s
    src_t = t[::5]
    src = (true[::5] + np.pi) % (2 * np.pi) - np.pi
    bad = np.interp(t, src_t, src)  # the long way round at the crossing
    wrapped_true = (true + np.pi) % (2 * np.pi) - np.pi
    n_bad = int(np.sum(np.abs(angle_diff(bad, wrapped_true)) > 0.05))
    assert n_bad == 4  # the four samples between the source samples either side of pi
    fixed, n = repair_wrapped_headings(t, bad)
    assert n == n_bad
    np.testing.assert_allclose(angle_diff(fixed, wrapped_true), 0.0, atol=1e-9)
    # a clean signal and a real jump (that never returns) are left alone
    same, n0 = repair_wrapped_headings(t, wrapped_true)
    assert n0 == 0 and np.array_equal(same, (wrapped_true + np.pi) % (2 * np.pi) - np.pi)
    step = np.where(t < 5.0, 3.1, 0.5)
    kept, n1 = repair_wrapped_headings(t, step)
    assert n1 == 0 and np.allclose(kept, step)
    with pytest.raises(ValueError, match="theta"):
        repair_wrapped_headings(t, bad[:-1])


@pytest.mark.dataset
def test_synced_headings_repaired_and_dataset1_label_swap(dataset_path):
    from pfslam.datasets.mrclam import label_mismatches

    for rel, swaps in ((SYNC1, {11: 17, 17: 11}), (SYNC2, {}), (RAW6, {})):
        m = read_mrclam(dataset_path(rel))
        for r in m.robots:
            # no robot turns faster than 1.5 rad/s (the commands stay below 0.6 rad/s)
            rate = angle_diff(r.groundtruth[1:, 2], r.groundtruth[:-1, 2]) / np.diff(r.groundtruth_time)
            assert np.abs(rate).max() < 1.5
            assert (r.repaired_headings > 10) == m.synced  # released data: none to repair
        assert label_mismatches(m) == swaps
