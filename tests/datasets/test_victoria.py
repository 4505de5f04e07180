"""Victoria Park ASCII release read from its zip: streaming of LASER.txt on synthetic zips, record
counts of the real release, time unit (seconds) against the MATLAB copies, GPS columns, vehicle."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
import scipy.io

from pfslam.datasets.errors import DataFormatError
from pfslam.datasets.victoria import (
    VictoriaSensor,
    VictoriaVehicle,
    iter_victoria_laser,
    read_victoria_events,
    read_victoria_graph,
    read_victoria_info,
    read_victoria_laser,
    read_victoria_park,
)

VP = "landmarks/victoria-park"


def _zip(tmp_path, laser: str, name="vp.zip"):
    p = tmp_path / name
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("LASER.txt", laser)
        z.writestr("DRS.txt", "0.973\t 0.000\t-0.0011\r\n0.998\t 1.500\t-0.0019\r\n")
        z.writestr("GPS.txt", "0.000\t  0.00\t  0.00\r\n1.001\t  0.05\t -0.08\r\n")
        z.writestr("Sensors_manager.txt", "0.000\t1\t1\r\n0.852\t3\t1\r\n0.973\t2\t1\r\n0.998\t2\t2\r\n")
    return p


def _scans(rng, n):
    t = np.round(0.852 + 0.2134 * np.arange(n), 3)
    r = np.round(rng.uniform(0.05, 81.91, size=(n, 361)), 2)
    r[:, ::7] = 81.91
    return t, r


def _laser_text(t, r):
    return "".join(f"{ti:.3f}\t" + "\t".join(f"{v:.2f}" for v in row) + "\t" for ti, row in zip(t, r))


@pytest.mark.parametrize("chunk", [1, 2, 7, 1000])
def test_laser_stream_in_chunks(tmp_path, rng, chunk):
    t, r = _scans(rng, 9)
    p = _zip(tmp_path, _laser_text(t, r))
    blocks = list(iter_victoria_laser(p, chunk_scans=chunk))
    assert [len(b[0]) for b in blocks] == [min(chunk, 9 - k) for k in range(0, 9, chunk)]
    np.testing.assert_array_equal(np.concatenate([b[0] for b in blocks]), t)
    np.testing.assert_array_equal(np.concatenate([b[1] for b in blocks]), r)
    laser = read_victoria_laser(p)
    assert laser.ranges.shape == (9, 361)
    np.testing.assert_array_equal(laser.no_return, r >= 80.0)
    np.testing.assert_allclose(laser.angles[[0, 180, 360]], [-np.pi / 2, 0.0, np.pi / 2], atol=1e-15)
    np.testing.assert_allclose(np.diff(laser.angles), np.deg2rad(0.5))


def test_laser_stream_errors(tmp_path, rng):
    t, r = _scans(rng, 3)
    text = _laser_text(t, r)
    with pytest.raises(DataFormatError, match="whole number of scans") as exc:
        list(iter_victoria_laser(_zip(tmp_path, text + "1.0\t2.0\t", "a.zip")))
    assert exc.value.path.endswith("a.zip:LASER.txt") and exc.value.line == 1
    bad = text.split("\t")
    bad[362 + 5] = "x.yz"  # a range of the second scan
    with pytest.raises(DataFormatError, match=r"numbers \(scan 2\)"):
        list(iter_victoria_laser(_zip(tmp_path, "\t".join(bad), "b.zip"), chunk_scans=1))
    with pytest.raises(ValueError):
        list(iter_victoria_laser(_zip(tmp_path, text, "c.zip"), chunk_scans=0))
    notzip = tmp_path / "n.zip"
    notzip.write_bytes(b"not a zip")
    with pytest.raises(DataFormatError, match="zip"):
        list(iter_victoria_laser(notzip))


def test_small_tables_and_events(tmp_path, rng):
    t, r = _scans(rng, 1)
    p = _zip(tmp_path, _laser_text(t, r))
    vp = read_victoria_park(p)
    np.testing.assert_array_equal(vp.drs.speed, [0.0, 1.5])
    np.testing.assert_array_equal(vp.gps.latitude, [0.0, 0.05])
    np.testing.assert_array_equal(vp.gps.xy[1], [-0.08, 0.05])  # (east, north) = (lon, lat)
    assert vp.events.sensor.tolist() == [1, 3, 2, 2]
    assert vp.events.index.tolist() == [0, 0, 0, 1]  # 0-based
    assert vp.vehicle == VictoriaVehicle()
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("Sensors_manager.txt", "0.000\t1\t1\r\n0.852\t4\t1\r\n")
    with pytest.raises(DataFormatError) as exc:
        read_victoria_events(bad)
    assert exc.value.line == 2


def test_vehicle_model():
    v = VictoriaVehicle()
    np.testing.assert_allclose(v.laser_offset, [2.83 + 0.95, 0.5, 0.0])
    # tan(alpha) = L / (2 H) halves the denominator: the centre moves twice as fast as the encoder
    alpha = np.arctan(v.L / (2 * v.H))
    np.testing.assert_allclose(v.center_speed(np.array([1.0, 2.0]), np.array([0.0, alpha])), [1.0, 4.0])
    with pytest.raises(ValueError):
        v.center_speed(np.zeros(2), np.zeros(3))


# ----------------------------------------------------------------------------------------------
# the real release


@pytest.mark.dataset
def test_real_release_counts(dataset_path):
    zpath = dataset_path(f"{VP}/ascii-original/victoria_park_ascii.zip")
    vp = read_victoria_park(zpath.parents[1])
    assert vp.laser.ranges.shape == (7230, 361)  # README: 7230 scans of 361 ranges
    assert len(vp.drs.time) == 61763 and len(vp.gps.time) == 948
    assert len(vp.events.time) == 7230 + 61763 + 948
    assert np.all(np.diff(vp.laser.time) > 0) and np.all(np.diff(vp.events.time) >= 0)
    assert vp.laser.ranges.max() == pytest.approx(81.91)
    assert 0.5 < vp.laser.no_return.mean() < 0.95  # an open park: most beams see nothing
    # seconds from the start: the run lasts about 26 minutes
    assert vp.laser.time[0] == pytest.approx(0.852) and vp.laser.time[-1] == pytest.approx(1545.182)
    # the event list indexes every record of every sensor once, in order, at its own time
    for sensor, times in (
        (VictoriaSensor.GPS, vp.gps.time),
        (VictoriaSensor.DRS, vp.drs.time),
        (VictoriaSensor.LASER, vp.laser.time),
    ):
        sel = vp.events.sensor == sensor
        np.testing.assert_array_equal(vp.events.index[sel], np.arange(len(times)))
        np.testing.assert_array_equal(vp.events.time[sel], times)
    assert vp.vehicle == VictoriaVehicle(a=0.95, b=0.5, H=0.76, L=2.83)


@pytest.mark.dataset
def test_time_unit_and_gps_columns_against_mat_files(dataset_path):
    # ASCII times are seconds; the .mat copies are milliseconds of a clock 20967 ms ahead
    zpath = dataset_path(f"{VP}/ascii-original/victoria_park_ascii.zip")
    vp = read_victoria_park(zpath)
    dr = scipy.io.loadmat(dataset_path(f"{VP}/aa3_dr.mat"))
    tm = dr["time"].ravel().astype(float)
    k = np.searchsorted(tm, vp.drs.time * 1000 + 20967 - 0.5)
    np.testing.assert_allclose(tm[k], vp.drs.time * 1000 + 20967, atol=0.5)
    np.testing.assert_allclose(dr["speed"].ravel()[k], vp.drs.speed, atol=1e-3)
    g = scipy.io.loadmat(dataset_path(f"{VP}/aa3_gpsx.mat"))
    tg = g["timeGps"].ravel().astype(float)
    j = np.searchsorted(tg, vp.gps.time * 1000 + 20967 - 0.5)
    np.testing.assert_allclose(tg[j], vp.gps.time * 1000 + 20967, atol=0.5)
    la, lo = g["La_m"].ravel(), g["Lo_m"].ravel()
    # column 2 is La_m, column 3 Lo_m, both relative to the first fix, printed to 0.01 m
    # (measured differences up to 0.0055 m)
    np.testing.assert_allclose(vp.gps.latitude, la[j] - la[j[0]], atol=0.006)
    np.testing.assert_allclose(vp.gps.longitude, lo[j] - lo[j[0]], atol=0.006)


@pytest.mark.dataset
def test_info_and_graphs(dataset_path):
    assert read_victoria_info(dataset_path(f"{VP}/info.txt")) == VictoriaVehicle()
    folder = dataset_path(f"{VP}/g2o").parent
    full = read_victoria_graph(folder, "full")
    assert (full.n_poses, full.n_landmarks, full.n_edges, full.n_landmark_edges) == (6969, 151, 6968, 3640)
    noassoc = read_victoria_graph(folder, "noassoc")
    assert noassoc.skipped == {"DATA_FEATURE_POINTXY": 3640}
    with pytest.raises(ValueError):
        read_victoria_graph(folder, "other")
