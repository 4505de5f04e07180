"""Landmark maps: nearest landmark, CSV round trip and its errors."""

import numpy as np
import pytest

from pfslam.maps import LandmarkMap, MapFormatError


def test_nearest_known_answers():
    m = LandmarkMap([[0.0, 0.0], [10.0, 0.0], [0.0, 5.0]], ids=[7, 3, 11])
    assert len(m) == 3 and m.ids.tolist() == [7, 3, 11]
    idx, d = m.nearest([[1.0, 1.0], [9.0, 0.5], [0.0, 4.0]])
    assert idx.tolist() == [0, 1, 2] and d == pytest.approx([np.sqrt(2), np.sqrt(1.25), 1.0])
    i, dist = m.nearest([6.0, 3.0])  # (2,) -> scalars; distances 6.71, 5.0, 6.32
    assert i.shape == () and int(i) == 1 and float(dist) == pytest.approx(5.0)
    assert m.ids[m.nearest(np.zeros((2, 4, 2)))[0]].shape == (2, 4)
    assert m.index_of([11, 7, 99]).tolist() == [2, 0, -1]


def test_nearest_agrees_with_brute_force():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-50, 50, (200, 2))
    q = rng.uniform(-60, 60, (500, 2))
    idx, d = LandmarkMap(pts).nearest(q)
    full = np.linalg.norm(q[:, None] - pts[None], axis=-1)
    assert np.array_equal(idx, full.argmin(axis=1)) and np.allclose(d, full.min(axis=1))


def test_csv_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    a = rng.normal(size=(4, 2, 2))
    cov = a @ np.swapaxes(a, 1, 2)
    m = LandmarkMap(rng.normal(size=(4, 2)) * 1e3, ids=[5, 1, 9, 2], cov=cov)
    p = m.save_csv(tmp_path / "lm.csv")
    assert p.read_text().splitlines()[0] == "id,x,y,cxx,cxy,cyy"
    back = LandmarkMap.load_csv(p)
    assert np.array_equal(back.positions, m.positions) and np.array_equal(back.ids, m.ids)
    assert np.array_equal(back.cov, m.cov)  # full precision
    n = LandmarkMap([[1.5, -2.0]])
    n.save_csv(tmp_path / "n.csv")
    assert (tmp_path / "n.csv").read_text().splitlines()[1] == "0,1.5,-2.0,,,"
    back = LandmarkMap.load_csv(tmp_path / "n.csv")
    assert back.cov is None and back.positions.tolist() == [[1.5, -2.0]]
    LandmarkMap(np.zeros((0, 2))).save_csv(tmp_path / "e.csv")
    assert len(LandmarkMap.load_csv(tmp_path / "e.csv")) == 0


@pytest.mark.parametrize(
    "text, line, match",
    [
        ("id,x,y\n1,2,3\n", 1, "header"),
        ("", 1, "header"),
        ("id,x,y,cxx,cxy,cyy\n1,2,3\n", 2, "6 comma-separated fields, found 3"),
        ("id,x,y,cxx,cxy,cyy\na,2,3,,,\n", 2, "integer id"),
        ("id,x,y,cxx,cxy,cyy\n1,2,nan,,,\n", 2, "field 'y': expected a finite number, found 'nan'"),
        ("id,x,y,cxx,cxy,cyy\n1,2,3,,,\n1,4,5,,,\n", 3, "distinct ids.*first on line 2"),
        ("id,x,y,cxx,cxy,cyy\n1,2,3,1,,1\n", 2, "all three covariance fields"),
        ("id,x,y,cxx,cxy,cyy\n1,2,3,1,0,1\n2,2,3,,,\n", 3, "on every line or on none"),
    ],
)
def test_csv_errors(tmp_path, text, line, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(MapFormatError, match=match) as e:
        LandmarkMap.load_csv(p)
    assert e.value.line == line and str(e.value).startswith(f"{p}:{line}:")
    with pytest.raises(MapFormatError, match="no such file"):
        LandmarkMap.load_csv(tmp_path / "none.csv")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(positions=np.zeros((3, 3))), "positions"),
        (dict(positions=[[0.0, np.nan]]), "positions"),
        (dict(ids=[1, 2]), "ids"),
        (dict(ids=[1, 1, 2]), "distinct"),
        (dict(ids=[1.5, 2, 3]), "integers"),
        (dict(cov=np.zeros((3, 2, 3))), "cov"),
        (dict(cov=np.array([[[1.0, 0.5], [0.0, 1.0]]] * 3)), "symmetric"),
    ],
)
def test_constructor_checks(kwargs, match):
    args = dict(positions=np.zeros((3, 2)))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        LandmarkMap(**args)
    with pytest.raises(ValueError, match="no landmarks"):
        LandmarkMap(np.zeros((0, 2))).nearest([0.0, 0.0])
