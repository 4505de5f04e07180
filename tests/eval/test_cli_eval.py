"""``pfslam eval`` through ``pfslam.cli.main.main``: JSON keys and values, tables, errors, plots.

Kept in tests/eval (the command is part of the evaluation layer).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfslam.cli.main import main
from pfslam.geometry import between, compose

RELATION_KEYS = [
    "n",
    "unmatched",
    "trans_mean",
    "trans_std",
    "trans_max",
    "trans_sq_mean",
    "rot_mean_deg",
    "rot_std_deg",
    "rot_max_deg",
    "rot_sq_mean",
]


def _write_tum(path, t, poses):
    with open(path, "w") as f:
        for ti, (x, y, th) in zip(t, poses):
            f.write(f"{ti:.6f} {x:.9f} {y:.9f} 0 0 0 {np.sin(th / 2):.12f} {np.cos(th / 2):.12f}\n")


def _write_relations(path, t1, t2, d):
    with open(path, "w") as f:
        for a, b, (dx, dy, dth) in zip(t1, t2, d):
            f.write(f"{a:.6f} {b:.6f} {dx:.9f} {dy:.9f} 0 0 0 {dth:.9f}\n")


@pytest.fixture
def synthetic(tmp_path):
    rng = np.random.default_rng(8)
    n = 80
    x = np.zeros((n, 3))
    for k in range(1, n):
        x[k] = compose(x[k - 1], [rng.uniform(0.1, 0.4), 0.0, rng.normal(0, 0.2)])
    t = 1000.0 + 0.25 * np.arange(n)
    i = np.arange(n - 5)
    traj = tmp_path / "traj.tum"
    _write_tum(traj, t, x)
    rel = tmp_path / "rel.txt"
    t2 = t[i + 5].copy()
    t2[:3] += 0.01  # 3 relations whose second end matches no pose
    _write_relations(rel, t[i], t2, between(x[i], x[i + 5]))
    shifted = tmp_path / "shifted.tum"
    _write_tum(shifted, t, x + np.array([0.3, 0.4, 0.0]))
    return {"traj": traj, "rel": rel, "shifted": shifted, "n": n, "r": len(i)}


def _json(capsys, argv):
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 0, err
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1, out  # one JSON object, nothing else on stdout
    return json.loads(lines[0])


def test_relations_json(synthetic, capsys):
    d = _json(capsys, ["eval", "relations", str(synthetic["traj"]), str(synthetic["rel"]), "--json"])
    assert list(d) == RELATION_KEYS
    assert d["n"] == synthetic["r"] - 3 and d["unmatched"] == 3
    assert d["trans_max"] < 1e-6 and d["rot_max_deg"] < 1e-5
    # a tolerance above the 10 ms offset matches all of them
    d = _json(
        capsys,
        ["eval", "relations", str(synthetic["traj"]), str(synthetic["rel"]), "--json", "--tol", "0.02"],
    )
    assert d["unmatched"] == 0


def test_relations_table_plot_and_summary(synthetic, capsys, tmp_path):
    png = tmp_path / "rel.png"
    out = tmp_path / "run"
    rc = main(
        [
            "eval",
            "relations",
            str(synthetic["shifted"]),
            str(synthetic["rel"]),
            "--plot",
            str(png),
            "--out",
            str(out),
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0
    assert "trans_mean" in text and "rot_sq_mean" in text and "deg²" in text
    assert png.read_bytes()[:4] == b"\x89PNG"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["results"]["n"] == synthetic["r"] - 3


def test_ate_json_align_and_no_align(synthetic, capsys):
    args = ["eval", "ate", str(synthetic["shifted"]), str(synthetic["traj"]), "--json"]
    d = _json(capsys, args + ["--no-align"])
    assert list(d) == ["n", "ate_rmse", "ate_mean", "ate_max"]
    assert d["n"] == synthetic["n"]
    assert d["ate_rmse"] == pytest.approx(0.5, abs=1e-6)
    assert d["ate_max"] == pytest.approx(0.5, abs=1e-6)
    assert _json(capsys, args)["ate_rmse"] < 1e-6  # the alignment removes the offset


def test_bad_inputs_are_reported_without_traceback(synthetic, tmp_path, capsys):
    missing = tmp_path / "nope.tum"
    assert main(["eval", "relations", str(missing), str(synthetic["rel"]), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pfslam: error:") and "nope.tum" in err and "Traceback" not in err

    bad = tmp_path / "bad.tum"
    bad.write_text("1.0 2.0 3.0 0 0 0 0 1\n2.0 x 3.0 0 0 0 0 1\n")
    assert main(["eval", "ate", str(bad), str(synthetic["traj"])]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pfslam: error:") and "bad.tum" in err

    assert main(["eval", "relations", str(synthetic["traj"]), "no-such-dataset", "--json"]) == 2
    assert "no-such-dataset" in capsys.readouterr().err

    # a trajectory that shares no timestamp with the relations
    far = tmp_path / "far.tum"
    _write_tum(far, [1.0, 2.0], np.zeros((2, 3)))
    assert main(["eval", "relations", str(far), str(synthetic["rel"])]) == 2
    assert "every scan" in capsys.readouterr().err

    assert main(["eval", "relations", str(synthetic["traj"]), str(synthetic["rel"]), "--tol", "-1"]) == 2
    assert "--tol" in capsys.readouterr().err


@pytest.mark.dataset
def test_relations_by_dataset_name(dataset_path, data_root, capsys):
    ref = dataset_path("laser/semi-real/intel.reference.tum.gz")
    d = _json(capsys, ["eval", "relations", str(ref), "semi/intel", "--json", "--data", str(data_root)])
    assert list(d) == RELATION_KEYS
    assert d["unmatched"] == 0 and d["n"] == 10045
    assert d["trans_mean"] < 1e-4
