"""DLR map.circles reader: synthetic records, the frame conversion, counts of the real file, and
the odometry convention checked by re-observed landmarks."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from pfslam.datasets.dlr import read_dlr
from pfslam.datasets.errors import DataFormatError
from pfslam.geometry.se2 import transform_points

TEXT = (
    "# header\r\n"
    " \r\n"
    "STEP img.0000 0.1 -0.2 0.05 1e-4 2e-6 3e-4 4e-6 5e-6 6e-4\r\n"
    "LANDMARK_C 0.5 -3.0 0.9 0.0017 0.0001 0.0037 6\r\n"
    "LANDMARK_C -0.2 -2.0 0.6 0.0018 -0.0002 0.0030 -1 4 5\r\n"
    "STEP img.0001 0 0 0 1 0 1 0 0 1\r\n"
    "STEP img.0002 0 -0.1 0 1 0 1 0 0 1\r\n"
    "LANDMARK_C 1 1 1 1 0 1 3\r\n"
    "OTHER 1 2 3\r\n"
)


@pytest.mark.parametrize("gz", [False, True])
def test_synthetic_native(tmp_path, gz):
    p = tmp_path / ("m.circles.gz" if gz else "m.circles")
    if gz:
        with gzip.open(p, "wt", newline="") as f:
            f.write(TEXT)
    else:
        p.write_bytes(TEXT.encode())
    d = read_dlr(p, native=True)
    assert d.frame == "native" and d.n_steps == 3 and d.n_observations == 3
    assert d.images == ("img.0000", "img.0001", "img.0002")
    np.testing.assert_array_equal(d.odometry[0], [0.1, -0.2, 0.05])
    # covariance order cXX cXY cYY cXPhi cYPhi cPhiPhi
    np.testing.assert_array_equal(
        d.odometry_cov[0], [[1e-4, 2e-6, 4e-6], [2e-6, 3e-4, 5e-6], [4e-6, 5e-6, 6e-4]]
    )
    np.testing.assert_array_equal(d.offsets, [0, 2, 2, 3])
    assert d.obs_step.tolist() == [0, 0, 2]
    assert d.observations(1) == slice(2, 2)
    assert d.obs_id.tolist() == [6, -1, 3] and d.obs_extra_ids == {1: (4, 5)}
    np.testing.assert_array_equal(d.obs_cov[0], [[0.0017, 0.0001], [0.0001, 0.0037]])
    np.testing.assert_array_equal(d.obs_quality, [0.9, 0.6, 1.0])
    assert d.skipped == {"OTHER": 1}


def test_conversion_to_pfslam_frame(tmp_path):
    p = tmp_path / "m.circles"
    p.write_text(TEXT)
    nat = read_dlr(p, native=True)
    d = read_dlr(p)
    # x = -Y (forward), y = -X (left), theta = -Phi
    np.testing.assert_array_equal(d.odometry[0], [0.2, -0.1, -0.05])
    np.testing.assert_array_equal(d.obs_xy[0], [3.0, -0.5])
    j3 = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1.0]])
    np.testing.assert_allclose(d.odometry_cov, j3 @ nat.odometry_cov @ j3.T)
    np.testing.assert_array_equal(d.obs_cov[0], [[0.0037, 0.0001], [0.0001, 0.0017]])
    # a landmark 3 m ahead and 0.5 m to the right: bearing negative
    np.testing.assert_allclose(d.range_bearing()[0], [np.hypot(3.0, 0.5), np.arctan2(-0.5, 3.0)])
    # composition commutes with the conversion: p_old = step ⊕ p_new in both frames
    pn = transform_points(nat.odometry[0], nat.obs_xy[:1][None])[0, 0]
    pp = transform_points(d.odometry[0], d.obs_xy[:1][None])[0, 0]
    np.testing.assert_allclose(pp, [-pn[1], -pn[0]], atol=1e-15)


@pytest.mark.parametrize(
    "body, line, what",
    [
        ("LANDMARK_C 1 1 1 1 0 1 3\n", 1, "STEP before"),
        ("STEP a 0 0 0 1 0 1 0 0\n", 1, "STEP image"),
        ("STEP a 0 0 0 1 0 1 0 0 1\nLANDMARK_C 1 1 1 1 0 1\n", 2, "ID"),
        ("STEP a 0 0 0 1 0 1 0 0 1\nLANDMARK_C 1 1 1 1 0 1 x\n", 2, "integer"),
        ("STEP a 0 0 zero 1 0 1 0 0 1\n", 1, "numbers"),
        ("STEP a 0 0 inf 1 0 1 0 0 1\n", 1, "finite"),
        ("STEP a 0 0 0 1 0 1 0 0 1\nLANDMARK_C 1 1 1 1 0 1 -2\n", 2, ">= -1"),
    ],
)
def test_bad_lines(tmp_path, body, line, what):
    p = tmp_path / "b.circles"
    p.write_text(body)
    with pytest.raises(DataFormatError) as exc:
        read_dlr(p)
    assert exc.value.line == line and exc.value.path == str(p)
    assert what in exc.value.expected


@pytest.mark.dataset
def test_real_file(dataset_path):
    d = read_dlr(dataset_path("landmarks/dlr/map.circles.gz"))
    assert d.n_steps == 3297 and d.n_observations == 14745  # STEP and LANDMARK_C lines of the file
    assert d.skipped == {} and d.obs_extra_ids == {}
    assert (d.obs_id == -1).sum() == 436
    assert d.images[0] == "dlr-spatial_cognition-e.0000"
    assert np.all(np.diff(d.offsets) >= 0) and d.offsets[-1] == d.n_observations
    assert np.all(np.linalg.eigvalsh(d.odometry_cov) > 0) and np.all(np.linalg.eigvalsh(d.obs_cov) > 0)
    assert np.all((d.obs_quality >= 0) & (d.obs_quality <= 1))
    # the robot drives forward: about 0.15 m per step along +x in the pfslam frame
    assert 0.1 < d.odometry[:, 0].mean() < 0.2
    # camera looks ahead: the landmarks are in front of the robot
    assert np.median(d.obs_xy[:, 0]) > 1.0


@pytest.mark.dataset
def test_odometry_predicts_reobserved_landmarks(dataset_path):
    # landmark i seen after steps s-1 and s: p_{s-1} = odometry_s ⊕ p_s.  With the file's
    # convention the median prediction error is 2.4 cm; with the rotation sign flipped 12 cm and
    # with no motion at all 17 cm.  Tolerances sit between.
    d = read_dlr(dataset_path("landmarks/dlr/map.circles.gz"))
    prev, cur, step = [], [], []
    for s in range(1, d.n_steps):
        a, b = d.observations(s - 1), d.observations(s)
        ia, ib = d.obs_id[a], d.obs_id[b]
        for i in np.intersect1d(ia[ia >= 0], ib[ib >= 0]):
            prev.append(d.obs_xy[a][ia == i][0])
            cur.append(d.obs_xy[b][ib == i][0])
            step.append(s)
    prev, cur, step = np.array(prev), np.array(cur), np.array(step)
    assert len(step) > 10000

    def err(odo):
        return np.median(np.linalg.norm(transform_points(odo[step], cur[:, None])[:, 0] - prev, axis=1))

    assert err(d.odometry) < 0.04
    flipped = d.odometry * [1, 1, -1]
    assert err(flipped) > 0.08
