"""Kümmerle relations: parsing known lines, round trip, bad input, and the counts of the README."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfslam.datasets.errors import DataFormatError
from pfslam.datasets.relations import Relations, read_relations, write_relations
from pfslam.datasets.tum import read_tum
from pfslam.geometry.se2 import between


def test_parse_known_lines(tmp_path):
    p = tmp_path / "r.relations"
    p.write_text(
        "# t1 t2 dx dy dz roll pitch yaw\n"
        "1031745836.957000 1031745838.717000 0.444640 0.000510 0.000000 0.000000 0.000000 -0.000800\n"
        "\n"
        "1 2 1 2 9 9 9 4.0\n"
    )
    r = read_relations(p)
    assert len(r) == 2
    np.testing.assert_array_equal(r.t1, [1031745836.957, 1.0])
    np.testing.assert_array_equal(r.t2, [1031745838.717, 2.0])
    # dz, roll, pitch dropped; yaw 4.0 wrapped to 4 - 2 pi
    np.testing.assert_allclose(r.delta, [[0.44464, 0.00051, -0.0008], [1, 2, 4.0 - 2 * math.pi]])


@pytest.mark.parametrize("name", ["r.relations", "r.relations.gz"])
def test_round_trip(tmp_path, name, rng):
    t1 = np.round(rng.uniform(0, 1e4, 50), 6)
    t2 = t1 + 1.0
    d = np.round(np.column_stack([rng.normal(size=(50, 2)), rng.uniform(-3, 3, 50)]), 6)
    write_relations(tmp_path / name, t1, t2, d)
    r = read_relations(tmp_path / name)
    np.testing.assert_allclose(r.t1, t1, atol=1e-6)
    np.testing.assert_allclose(r.t2, t2, atol=1e-6)
    np.testing.assert_allclose(r.delta, d, atol=1e-12)


@pytest.mark.parametrize(
    ("line", "expected", "found"),
    [("1 2 3 4 5 6 7", "8 fields", "7 fields"), ("1 2 3 4 0 0 0 yaw", "a finite number (yaw)", "yaw")],
)
def test_bad_lines(tmp_path, line, expected, found):
    p = tmp_path / "bad.relations"
    p.write_text("1 2 0 0 0 0 0 0\n" + line + "\n")
    with pytest.raises(DataFormatError) as ei:
        read_relations(p)
    assert ei.value.line == 2 and expected in ei.value.expected and ei.value.found == found


def test_shape_checks():
    with pytest.raises(ValueError):
        Relations(np.zeros(2), np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(ValueError):
        write_relations("unused", [1.0], [2.0], [[1.0, 2.0]])


def test_killian_relation_count(dataset_path):
    r = read_relations(dataset_path("laser/mit-killian/mit-killian.relations"))
    assert len(r) == 4677 and r.delta.shape == (4677, 3)


def test_semi_real_relations_agree_with_the_reference(dataset_path):
    """README: each keyframe with the 10 after it (10 n - 55 relations) plus up to 1000 revisits, all
    computed from the reference, which scores below 1e-4 m on them (6 decimals in the files)."""
    r = read_relations(dataset_path("laser/semi-real/intel.relations.gz"))
    t, poses = read_tum(dataset_path("laser/semi-real/intel.reference.tum.gz"))
    n = len(t)
    assert 10 * n - 55 <= len(r) <= 10 * n - 55 + 1000
    i = np.searchsorted(t, r.t1)
    j = np.searchsorted(t, r.t2)
    assert np.all(np.abs(t[i] - r.t1) < 1e-6) and np.all(np.abs(t[j] - r.t2) < 1e-6)
    err = between(poses[i], poses[j]) - r.delta
    err[:, 2] = (err[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.hypot(err[:, 0], err[:, 1])) < 1e-4 and np.max(np.abs(err[:, 2])) < 1e-4
