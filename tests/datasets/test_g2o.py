"""Pose-graph readers: known record counts, information-matrix conventions, odometry chains,
g2o round trips, malformed lines, and a hypothesis fuzz that only DataFormatError escapes."""

from __future__ import annotations

import gzip
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pfslam.datasets.errors import DataFormatError, DataFormatWarning
from pfslam.datasets.g2o import PoseGraph, read_g2o, write_g2o
from pfslam.geometry.se2 import angle_diff, between


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    if name.endswith(".gz"):
        with gzip.open(p, "wt") as f:
            f.write(text)
    else:
        p.write_text(text)
    return p


# ----------------------------------------------------------------------------------------------
# synthetic known answers


def test_g2o_records_and_upper_triangular_information(tmp_path):
    p = _write(
        tmp_path,
        "g.g2o",
        "# comment\n"
        "VERTEX_SE2 0 0 0 0\n"
        "VERTEX_SE2 1 1.5 -2 3.5\n"  # theta wrapped to [-pi, pi)
        "VERTEX_XY 7 4 5\n"
        "FIX 0\n"
        "EDGE_SE2 0 1 1 2 0.3 1 2 3 4 5 6\n"
        "EDGE_SE2_XY 1 7 0.5 0.25 10 1 20\n"
        "VERTEX_SE3:QUAT 9 0 0 0 0 0 0 1\n"
        "PARAMS_SE2OFFSET 0 0 0 0\n"
        "\n",
    )
    g = read_g2o(p)
    assert g.format == "g2o"
    assert g.pose_ids.tolist() == [0, 1]
    np.testing.assert_allclose(g.poses[1], [1.5, -2.0, 3.5 - 2 * np.pi])
    assert g.landmark_ids.tolist() == [7]
    np.testing.assert_array_equal(g.landmarks, [[4.0, 5.0]])
    assert g.fixed.tolist() == [0]
    assert g.edges.tolist() == [[0, 1]]
    np.testing.assert_array_equal(g.measurements, [[1.0, 2.0, 0.3]])
    np.testing.assert_array_equal(g.information[0], [[1, 2, 3], [2, 4, 5], [3, 5, 6]])
    assert g.landmark_edges.tolist() == [[1, 7]]
    np.testing.assert_array_equal(g.landmark_information[0], [[10, 1], [1, 20]])
    assert g.skipped == {"VERTEX_SE3:QUAT": 1, "PARAMS_SE2OFFSET": 1}


def test_toro_information_order(tmp_path):
    # inf_ff inf_fs inf_ss inf_rr inf_fr inf_sr -> [[ff fs fr] [fs ss sr] [fr sr rr]]
    p = _write(tmp_path, "t.toro", "VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nEDGE2 0 1 1 0 0 11 12 22 33 13 23\n")
    g = read_g2o(p)
    assert g.format == "toro"
    np.testing.assert_array_equal(g.information[0], [[11, 12, 13], [12, 22, 23], [13, 23, 33]])


def test_isam_square_root_information(tmp_path):
    # Omega = R^T R with R upper triangular, entries row by row
    r3 = np.array([[2.0, 0.5, 0.1], [0.0, 3.0, -0.2], [0.0, 0.0, 4.0]])
    r2 = np.array([[1.5, 0.3], [0.0, 2.5]])
    text = "ODOMETRY 0 1 1 0 0 2 0.5 0.1 3 -0.2 4\nLANDMARK 1 0 3 4 1.5 0.3 2.5\n"
    g = read_g2o(_write(tmp_path, "s.txt", text))
    assert g.format == "isam"
    np.testing.assert_allclose(g.information[0], r3.T @ r3, rtol=1e-15)
    np.testing.assert_allclose(g.landmark_information[0], r2.T @ r2, rtol=1e-15)
    # iSAM landmarks have their own id space: pose 0 and landmark 0 coexist
    assert g.pose_ids.tolist() == [0, 1] and g.landmark_ids.tolist() == [0]


def test_covariance_format_inverts(tmp_path):
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.002], [0.0, 0.002, 0.01]])
    iu = np.triu_indices(3)
    text = "ODOMETRY 0 1 1 0 0 " + " ".join(repr(float(v)) for v in cov[iu]) + "\n"
    g = read_g2o(_write(tmp_path, "c.txt", text), format="covariance")
    np.testing.assert_allclose(g.information[0] @ cov, np.eye(3), atol=1e-12)


def test_bearing_range_linearization(tmp_path):
    # bearing 0: point (r, 0), covariance diag(sr^2, (r sb)^2)
    r, sb, sr = 8.0, 0.05, 0.1
    text = f"VERTEX2 0 0 0 0\nBR 0 3 0 {r} {sb} {sr}\nBR 0 4 {np.pi / 2} {r} {sb} {sr}\n"
    g = read_g2o(_write(tmp_path, "b.graph", text))
    assert g.landmark_ids.tolist() == [3, 4]
    np.testing.assert_allclose(g.landmark_measurements[0], [r, 0.0], atol=1e-15)
    np.testing.assert_allclose(g.landmark_information[0], np.diag([1 / sr**2, 1 / (r * sb) ** 2]), rtol=1e-12)
    np.testing.assert_allclose(g.landmark_measurements[1], [0.0, r], atol=1e-12)
    np.testing.assert_allclose(
        g.landmark_information[1], np.diag([1 / (r * sb) ** 2, 1 / sr**2]), rtol=1e-9, atol=1e-9
    )


def test_auto_detection_of_leading_edge2(tmp_path):
    isam = "EDGE2 0 1 1 0 0 3.16228 0 0 3.16228 0 5\n"  # third entry 0: iSAM (s13)
    toro = "EDGE2 0 1 1 0 0 100 0 100 400 0 0\n"  # third entry inf_ss > 0: TORO
    assert read_g2o(_write(tmp_path, "a.txt", isam)).format == "isam"
    assert read_g2o(_write(tmp_path, "b.txt", toro)).format == "toro"
    assert read_g2o(_write(tmp_path, "c.graph", isam)).format == "toro"  # extension wins
    assert read_g2o(_write(tmp_path, "d.txt", isam), format="toro").format == "toro"


def test_odometry_chain_reversed_edges_and_gap_bridging(tmp_path):
    rng = np.random.default_rng(3)
    truth = np.cumsum(rng.normal(size=(6, 3)), axis=0)
    lines = []
    for i in range(5):
        if i == 2:
            continue  # no edge 2-3: the chain breaks here
        a, b = (i, i + 1) if i % 2 == 0 else (i + 1, i)  # odd links written backwards
        z = between(truth[a], truth[b])
        lines.append(f"EDGE_SE2 {a} {b} {float(z[0])!r} {float(z[1])!r} {float(z[2])!r} 1 0 0 1 0 1\n")
    z = between(truth[1], truth[4])  # the bridge into the second run
    lines.append(f"EDGE_SE2 1 4 {float(z[0])!r} {float(z[1])!r} {float(z[2])!r} 1 0 0 1 0 1\n")
    lines.append("EDGE_SE2_XY 5 9 1 2 1 0 1\n")
    g = read_g2o(_write(tmp_path, "gap.g2o", "".join(lines)))
    assert np.isnan(g.poses).all()
    gi = g.odometry_initial_guess(start=truth[0])
    np.testing.assert_allclose(gi.poses[:, :2], truth[:, :2], atol=1e-9)
    assert np.abs(angle_diff(gi.poses[:, 2], truth[:, 2])).max() < 1e-9
    # landmark placed from its first measurement: truth[5] ⊕ (1, 2)
    c, s = np.cos(truth[5, 2]), np.sin(truth[5, 2])
    np.testing.assert_allclose(gi.landmarks[0], truth[5, :2] + [c - 2 * s, s + 2 * c], atol=1e-9)
    # without the bridge the second run cannot be placed
    g2 = read_g2o(_write(tmp_path, "gap2.g2o", "".join(lines[:-2])))
    with pytest.raises(ValueError, match="no edge joins pose 3"):
        g2.odometry_initial_guess()


def _random_graph(rng: np.random.Generator) -> PoseGraph:
    V, M, E, K = 12, 4, 20, 9
    pose_ids = np.sort(rng.choice(100, V, replace=False)).astype(np.int64)
    lm_ids = np.sort(rng.choice(np.setdiff1d(np.arange(200), pose_ids), M, replace=False)).astype(np.int64)
    a = rng.normal(size=(E, 3, 3))
    la = rng.normal(size=(K, 2, 2))
    poses = rng.normal(size=(V, 3)) * [10, 10, 1]
    poses[:, 2] = (poses[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return PoseGraph(
        pose_ids=pose_ids,
        poses=poses,
        landmark_ids=lm_ids,
        landmarks=rng.normal(size=(M, 2)) * 10,
        edges=rng.choice(pose_ids, size=(E, 2)),
        measurements=rng.normal(size=(E, 3)),
        information=a @ np.swapaxes(a, 1, 2) + np.eye(3),
        landmark_edges=np.stack([rng.choice(pose_ids, K), rng.choice(lm_ids, K)], axis=1),
        landmark_measurements=rng.normal(size=(K, 2)),
        landmark_information=la @ np.swapaxes(la, 1, 2) + np.eye(2),
        fixed=pose_ids[:1].copy(),
    )


@pytest.mark.parametrize("name", ["rt.g2o", "rt.g2o.gz"])
def test_write_read_round_trip_is_exact(tmp_path, name):
    g = _random_graph(np.random.default_rng(7))
    keep = g.edges[:, 0] != g.edges[:, 1]  # self-loops are malformed on reading
    from dataclasses import replace

    g = replace(g, edges=g.edges[keep], measurements=g.measurements[keep], information=g.information[keep])
    write_g2o(tmp_path / name, g)
    h = read_g2o(tmp_path / name)
    for f in (
        "pose_ids",
        "poses",
        "landmark_ids",
        "landmarks",
        "edges",
        "measurements",
        "information",
        "landmark_edges",
        "landmark_measurements",
        "landmark_information",
        "fixed",
    ):
        np.testing.assert_array_equal(getattr(h, f), getattr(g, f), err_msg=f)


# ----------------------------------------------------------------------------------------------
# malformed input


@pytest.mark.parametrize(
    "body, line, what",
    [
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0\n", 2, "5 fields"),
        ("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 a 0 0 1 0 0 1 0 1\n", 2, "numbers"),
        ("VERTEX_SE2 0 0 0 nan\n", 1, "finite"),
        ("VERTEX_SE2 -1 0 0 0\n", 1, "id in"),
        ("VERTEX_SE2 1.5 0 0 0\n", 1, "integer id"),
        ("VERTEX_SE2 99999999999999999999 0 0 0\n", 1, "id in"),
        ("\n\nVERTEX_SE2 3 0 0 0\nVERTEX_SE2 3 1 1 1\n", 4, "declared on line 3"),
        ("VERTEX_SE2 3 0 0 0\nVERTEX_XY 3 1 1\n", 2, "declared on line 1"),
        ("EDGE_SE2 2 2 0 0 0 1 0 0 1 0 1\n", 1, "two different"),
        ("VERTEX_XY 5 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 1 5 0 0 0 1 0 0 1 0 1\n", 3, "pose vertices"),
        ("VERTEX_SE2 1 0 0 0\nVERTEX_SE2 2 0 0 0\nEDGE_SE2_XY 1 2 0 0 1 0 1\n", 3, "landmark"),
    ],
)
def test_malformed_g2o_lines_name_file_and_line(tmp_path, body, line, what):
    p = _write(tmp_path, "bad.g2o", body)
    with pytest.raises(DataFormatError) as exc:
        read_g2o(p)
    assert exc.value.line == line
    assert exc.value.path == str(p)
    assert f"{p}:{line}: expected" in str(exc.value)
    assert what in exc.value.expected
    g = read_g2o(p, skip_bad_lines=True)
    assert line in g.bad_lines


def test_malformed_covariance_and_truncated_gzip(tmp_path):
    p = _write(tmp_path, "c.txt", "ODOMETRY 0 1 1 0 0 1 0 0 1 0 1\nODOMETRY 1 2 1 0 0 1 2 0 1 0 1\n")
    with pytest.raises(DataFormatError, match=":2: expected a positive definite covariance"):
        read_g2o(p, format="covariance")
    good = gzip.compress("".join(f"VERTEX_SE2 {i} 0 0 0\n" for i in range(5000)).encode())
    t = tmp_path / "trunc.g2o.gz"
    t.write_bytes(good[: len(good) // 2])
    with pytest.raises(DataFormatError, match="gzip"):
        read_g2o(t)
    with pytest.raises(ValueError, match="format"):
        read_g2o(p, format="json")


def test_skip_bad_lines_keeps_the_rest(tmp_path):
    body = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 x 0 0\nVERTEX_SE2 2 1 2 3\nEDGE_SE2 0 2 1 0 0 1 0 0 1 0\n"
    g = read_g2o(_write(tmp_path, "s.g2o", body), skip_bad_lines=True)
    assert g.bad_lines == (2, 4)
    assert g.pose_ids.tolist() == [0, 2] and g.n_edges == 0


# hypothesis: random and mutated lines raise DataFormatError or parse -- nothing else escapes

_TAGS = [
    "VERTEX_SE2",
    "VERTEX_XY",
    "EDGE_SE2",
    "EDGE_SE2_XY",
    "FIX",
    "VERTEX2",
    "EDGE2",
    "EQUIV",
    "BR",
    "ODOMETRY",
    "LANDMARK",
    "#",
    "FOO",
]
_VALID = [
    "VERTEX_SE2 0 0.5 1.5 0.1",
    "VERTEX_SE2 1 1.5 1.5 0.2",
    "VERTEX_XY 9 3 4",
    "EDGE_SE2 0 1 1 0 0.1 10 0 0 10 0 20",
    "EDGE_SE2_XY 1 9 1 2 5 0 5",
    "FIX 0",
    "VERTEX2 0 0 0 0",
    "EDGE2 0 1 1 0 0 100 0 100 400 0 0",
    "EQUIV 0 1",
    "BR 0 5 0.1 8.0 0.03 0.1",
    "ODOMETRY 0 1 1 0 0 44.7 0 0 44.7 0 44.7",
    "LANDMARK 1 5 3 4 1.58 0 1.58",
]
_token = st.one_of(
    st.sampled_from(_TAGS),
    st.integers(-5, 2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(min_size=1, max_size=6),
)
_random_line = st.lists(_token, min_size=0, max_size=14).map(" ".join)


@st.composite
def _mutated_line(draw):
    toks = draw(st.sampled_from(_VALID)).split()
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["drop", "dup", "replace", "insert"]))
        k = draw(st.integers(0, len(toks) - 1)) if toks else 0
        if op == "drop" and toks:
            toks.pop(k)
        elif op == "dup" and toks:
            toks.insert(k, toks[k])
        elif op == "replace" and toks:
            toks[k] = draw(_token)
        else:
            toks.insert(k, draw(_token))
    return " ".join(toks)


_FORMATS = st.sampled_from(["auto", "g2o", "toro", "isam", "covariance"])


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    lines=st.lists(st.one_of(_random_line, _mutated_line(), st.sampled_from(_VALID)), max_size=12),
    fmt=_FORMATS,
    suffix=st.sampled_from([".g2o", ".txt", ".graph"]),
)
def test_fuzz_only_data_format_errors_escape(lines, fmt, suffix):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / ("fuzz" + suffix)
        p.write_text("\n".join(lines) + "\n", encoding="utf-8", errors="surrogatepass")
        try:
            g = read_g2o(p, format=fmt)
        except DataFormatError as exc:
            assert exc.line >= 1
        else:
            assert isinstance(g, PoseGraph)
        g = read_g2o(p, format=fmt, skip_bad_lines=True)  # never raises on content
        assert np.all(np.isfinite(g.measurements)) and np.all(np.isfinite(g.information))


# ----------------------------------------------------------------------------------------------
# the real files: counts from the files themselves and from the publications

# (path, format, poses, edges, landmarks, landmark edges)
GRAPHS = [
    ("posegraphs/se-sync/intel.g2o.gz", "g2o", 1728, 2512, 0, 0),
    ("posegraphs/se-sync/MIT.g2o.gz", "g2o", 808, 827, 0, 0),
    ("posegraphs/se-sync/ais2klinik.g2o.gz", "g2o", 15115, 16727, 0, 0),
    ("posegraphs/se-sync/city10000.g2o.gz", "g2o", 10000, 20687, 0, 0),
    ("posegraphs/se-sync/manhattan.g2o.gz", "g2o", 3500, 5453, 0, 0),
    ("posegraphs/se-sync/kitti_00.g2o.gz", "g2o", 4541, 4677, 0, 0),
    ("posegraphs/se-sync/kitti_02.g2o.gz", "g2o", 4661, 4703, 0, 0),
    ("posegraphs/se-sync/kitti_05.g2o.gz", "g2o", 2761, 2826, 0, 0),
    ("posegraphs/other/intel-carlone.g2o", "g2o", 1228, 1483, 0, 0),
    ("posegraphs/other/M3500b.g2o", "g2o", 3500, 5453, 0, 0),
    ("posegraphs/other/killian-input.g2o.gz", "g2o", 3873, 4987, 0, 0),
    ("posegraphs/other/M3500.toro", "toro", 3500, 5453, 0, 0),
    ("posegraphs/other/killian-small.toro", "toro", 1941, 3995, 0, 0),
    ("posegraphs/other/w10000.graph.gz", "toro", 10000, 64311, 0, 0),
    # iSAM README: poses, constraints (odometry + loops), landmarks, landmark measurements
    ("posegraphs/isam/manhattanOlson3500.txt.gz", "isam", 3500, 5598, 0, 0),
    ("posegraphs/isam/city10000.txt.gz", "isam", 10000, 20687, 0, 0),
    ("posegraphs/isam/cityTrees10000.txt.gz", "isam", 10000, 9999, 100, 4443),
    ("posegraphs/isam/victoriaPark.txt.gz", "isam", 6969, 6968, 151, 3640),
    ("landmarks/victoria-park/g2o/victoriaPark-full.g2o", "g2o", 6969, 6968, 151, 3640),
    ("landmarks/gtsam-examples/w100.graph", "toro", 100, 300, 0, 0),
    ("landmarks/gtsam-examples/example.graph", "toro", 95, 94, 24, 422),
]


@pytest.mark.dataset
@pytest.mark.parametrize("rel, fmt, V, E, M, K", GRAPHS, ids=[g[0].split("/")[-1] for g in GRAPHS])
def test_real_graph_counts(dataset_path, rel, fmt, V, E, M, K):
    g = read_g2o(dataset_path(rel))
    assert g.format == fmt
    assert (g.n_poses, g.n_edges, g.n_landmarks, g.n_landmark_edges) == (V, E, M, K)
    assert g.skipped == {} and g.bad_lines == ()
    # every pose is chained by odometry: one edge per consecutive id pair (ais2klinik: one gap)
    assert g.odometry_mask().sum() >= V - 2
    ev = np.linalg.eigvalsh(g.information)
    assert ev.min() > 0, "information matrices must be positive definite"


@pytest.mark.dataset
def test_noassoc_graph_counts_skipped_records(dataset_path):
    g = read_g2o(dataset_path("landmarks/victoria-park/g2o/victoriaPark-noassoc.g2o"))
    assert g.skipped == {"DATA_FEATURE_POINTXY": 3640}
    assert g.fixed.tolist() == [0]
    assert (g.n_poses, g.n_edges, g.n_landmarks) == (6969, 6968, 0)


@pytest.mark.dataset
def test_w100_equivalences(dataset_path):
    g = read_g2o(dataset_path("landmarks/gtsam-examples/w100.graph"))
    assert g.equivalences.shape == (40, 2)
    assert g.equivalences[0].tolist() == [21, 1]


@pytest.mark.dataset
@pytest.mark.parametrize(
    "rel, tol",
    [
        # files whose vertex values are the odometry chain; tol: 6-decimal rounding accumulated
        ("posegraphs/other/killian-input.g2o.gz", 1e-5),
        ("posegraphs/other/M3500.toro", 5e-3),
        ("posegraphs/se-sync/MIT.g2o.gz", 1e-3),
        ("landmarks/victoria-park/g2o/victoriaPark-full.g2o", 2e-3),
    ],
)
def test_odometry_chain_reproduces_vertex_values(dataset_path, rel, tol):
    g = read_g2o(dataset_path(rel))
    gi = g.odometry_initial_guess()
    assert np.abs(gi.poses[:, :2] - g.poses[:, :2]).max() < tol
    assert np.abs(angle_diff(gi.poses[:, 2], g.poses[:, 2])).max() < tol
    if g.n_landmarks:
        assert np.all(np.isfinite(gi.landmarks))


@pytest.mark.dataset
def test_isam_chain_matches_toro_vertices(dataset_path):
    # iSAM's manhattanOlson3500 (edges only) chained == the odometry vertices of M3500.toro
    a = read_g2o(dataset_path("posegraphs/isam/manhattanOlson3500.txt.gz")).odometry_initial_guess()
    b = read_g2o(dataset_path("posegraphs/other/M3500.toro"))
    assert np.isnan(read_g2o(dataset_path("posegraphs/isam/manhattanOlson3500.txt.gz")).poses).all()
    assert np.abs(a.poses[:, :2] - b.poses[:, :2]).max() < 1e-5
    assert np.abs(angle_diff(a.poses[:, 2], b.poses[:, 2])).max() < 1e-5


@pytest.mark.dataset
def test_ais2klinik_gap_bridged_by_loop_edge(dataset_path):
    g = read_g2o(dataset_path("posegraphs/se-sync/ais2klinik.g2o.gz"))
    gi = g.odometry_initial_guess()
    assert np.all(np.isfinite(gi.poses))
    k = np.flatnonzero((g.edges[:, 0] == 4494) & (g.edges[:, 1] == 7290))[0]
    p = gi.poses[gi.pose_index([4494, 7290])]
    np.testing.assert_allclose(between(p[0], p[1]), g.measurements[k], atol=1e-9)


@pytest.mark.dataset
def test_information_conventions_on_real_files(dataset_path):
    # TORO order: killian-small holds "20 0 20 100000 0 0" = diag(ff, ss, rr) = (20, 20, 1e5)
    t = read_g2o(dataset_path("posegraphs/other/killian-small.toro"))
    np.testing.assert_array_equal(t.information[0], np.diag([20.0, 20.0, 1e5]))
    # iSAM: "50 0 0 50 0 100" is square-root information -> diag(2500, 2500, 10000)
    i = read_g2o(dataset_path("posegraphs/isam/city10000.txt.gz"))
    np.testing.assert_array_equal(i.information[0], np.diag([2500.0, 2500.0, 10000.0]))
    # gtsam-examples/victoria_park.txt is iSAM's victoriaPark.txt written as covariances
    a = read_g2o(dataset_path("landmarks/gtsam-examples/victoria_park.txt"), format="covariance")
    b = read_g2o(dataset_path("posegraphs/isam/victoriaPark.txt.gz"))
    np.testing.assert_array_equal(a.edges, b.edges)
    np.testing.assert_array_equal(a.landmark_edges, b.landmark_edges)
    np.testing.assert_allclose(a.information, b.information, rtol=1e-6)
    np.testing.assert_allclose(a.landmark_information, b.landmark_information, rtol=1e-6)


@pytest.mark.dataset
def test_graph_files_hold_information_not_covariance(dataset_path):
    # w10000.graph: its vertex values fit the edges with chi^2 of order the 3 degrees of freedom
    # when the entries are information (sigma 0.1 m, 0.05 rad); read as covariance (sigma 10 m,
    # 20 rad) the chi^2 would be ~1e-4 of that.
    g = read_g2o(dataset_path("posegraphs/other/w10000.graph.gz"))
    p = g.poses[g.pose_index(g.edges)]
    r = between(p[:, 0], p[:, 1]) - g.measurements
    r[:, 2] = angle_diff(r[:, 2], 0.0)
    chi2 = np.einsum("ei,eij,ej->e", r, g.information, r)
    assert 1.0 < np.median(chi2) < 30.0
    chi2_cov = np.einsum("ei,eij,ej->e", r, np.linalg.inv(g.information), r)
    assert np.median(chi2_cov) < 1e-2


@pytest.mark.dataset
def test_real_round_trips(dataset_path, tmp_path):
    g = read_g2o(dataset_path("landmarks/victoria-park/g2o/victoriaPark-full.g2o"))
    write_g2o(tmp_path / "v.g2o", g)
    h = read_g2o(tmp_path / "v.g2o")
    for f in ("pose_ids", "poses", "landmark_ids", "landmarks", "edges", "measurements", "information"):
        np.testing.assert_array_equal(getattr(h, f), getattr(g, f), err_msg=f)
    np.testing.assert_array_equal(h.landmark_information, g.landmark_information)
    # iSAM landmark ids collide with pose ids: written after the largest pose id
    c = read_g2o(dataset_path("posegraphs/isam/cityTrees10000.txt.gz")).odometry_initial_guess()
    write_g2o(tmp_path / "c.g2o.gz", c)
    d = read_g2o(tmp_path / "c.g2o.gz")
    np.testing.assert_array_equal(d.landmark_ids, 10000 + np.arange(100))
    np.testing.assert_array_equal(d.landmark_edges[:, 1] - 10000, c.landmark_edges[:, 1])
    np.testing.assert_array_equal(d.landmark_measurements, c.landmark_measurements)
    np.testing.assert_allclose(d.poses, c.poses, rtol=0, atol=0)


# ----------------------------------------------------------------------------------------------
# audit regressions

_EDGE = "EDGE_SE2 {i} {j} 1 0 0 1 0 0 1 0 1\n"


def test_unknown_records_are_counted_and_warned(tmp_path):
    """A misspelled tag used to be skipped silently: now counted with its first line, and warned once."""
    body = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n"
    body += _EDGE.format(i=0, j=1).replace("EDGE_SE2", "EDGE_SE2x") + _EDGE.format(i=1, j=2)
    body += _EDGE.format(i=0, j=2).replace("EDGE_SE2", "EDGE_SE2x")
    p = _write(tmp_path, "typo.g2o", body)
    with pytest.warns(DataFormatWarning) as rec:
        g = read_g2o(p)
    msgs = [str(w.message) for w in rec if issubclass(w.category, DataFormatWarning)]
    assert len(msgs) == 1
    assert "typo.g2o: 2 EDGE_SE2x records skipped (the first on line 4)" in msgs[0]
    assert "did you mean EDGE_SE2?" in msgs[0]
    assert g.skipped == {"EDGE_SE2x": 2} and g.skipped_first_line == {"EDGE_SE2x": 4} and g.n_edges == 1


def test_bom_at_file_start_is_dropped(tmp_path):
    p = tmp_path / "bom.g2o"
    p.write_bytes(
        b"\xef\xbb\xbfVERTEX_SE2 0 0 0 0\r\nVERTEX_SE2 1 1 0 0\r\n" + _EDGE.format(i=0, j=1).encode()
    )
    g = read_g2o(p)
    assert g.pose_ids.tolist() == [0, 1] and g.skipped == {} and np.all(np.isfinite(g.poses))


def test_edge_to_an_undeclared_vertex(tmp_path):
    body = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n" + _EDGE.format(i=0, j=1) + _EDGE.format(i=1, j=99)
    p = _write(tmp_path, "u.g2o", body)
    with pytest.raises(DataFormatError, match=r"u.g2o:4: expected an edge between vertices declared .*99"):
        read_g2o(p)
    g = read_g2o(p, skip_bad_lines=True)
    assert g.bad_lines == (4,) and g.pose_ids.tolist() == [0, 1] and g.n_edges == 1
    # landmark end checked against the declared landmarks
    lm = "VERTEX_SE2 0 0 0 0\nVERTEX_XY 5 1 1\nEDGE_SE2_XY 0 5 1 1 1 0 1\nEDGE_SE2_XY 0 6 1 1 1 0 1\n"
    with pytest.raises(DataFormatError, match=r"l.g2o:4: expected an edge between vertices declared .*6"):
        read_g2o(_write(tmp_path, "l.g2o", lm))
    # files that declare no vertices (edge-only) are fine
    g = read_g2o(_write(tmp_path, "e.g2o", _EDGE.format(i=0, j=1) + _EDGE.format(i=1, j=2)))
    assert g.pose_ids.tolist() == [0, 1, 2] and g.bad_lines == ()


@pytest.mark.parametrize(
    "name,line",
    [
        ("g.g2o", "EDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1"),
        ("x.g2o", "EDGE_SE2_XY 0 1 1 1 1 0 -2"),
        ("t.toro", "EDGE2 0 1 1 0 0 1 0 1 -3 0 0"),
    ],
)
def test_negative_information_diagonal(tmp_path, name, line):
    p = _write(tmp_path, name, "# graph\n" + line + "\n")
    with pytest.raises(
        DataFormatError, match=rf"{name}:2: expected a positive semi-definite information matrix"
    ):
        read_g2o(p)
    assert read_g2o(p, skip_bad_lines=True).bad_lines == (2,)
