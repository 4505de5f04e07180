"""Dataset registry: the README's canonical names and counts, data-root order, resolve(), and the
``pfslam datasets`` command."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from pfslam.cli.main import main
from pfslam.datasets import registry
from pfslam.datasets.errors import DatasetNotFound

SITES = ["intel", "aces", "fr079", "fr101", "fr-campus", "inf-corridor"]
STEMS = ["intel", "aces", "freiburg-079", "freiburg-101", "freiburg-campus", "infinite-corridor"]

# the counts the README states (laser table, relations, MRCLAM, Victoria Park)
README_COUNTS = {
    "killian": {"scans": 3873, "relations": 4677, "relations_matched": 658},
    "semi/intel": {"scans": 910},
    "semi/aces": {"scans": 440},
    "semi/fr079": {"scans": 4791},
    "semi/fr101": {"scans": 292},
    "semi/fr-campus": {"scans": 2008},
    "semi/inf-corridor": {"scans": 1941},
    "duke-loop5": {"scans": 551, "odometry": 551},
    "mines1": {"scans": 756},
    "mines2": {"scans": 641},
    "mrclam6": {"robots": 5, "landmarks": 15},
    "victoria-park": {"scans": 7230},
}


def test_names_and_counts():
    names = {d.name for d in registry.known_datasets()}
    expected = {"killian", "duke-loop5", "mines1", "mines2", "mrclam6", "mrclam1-50hz", "mrclam2-50hz"}
    expected |= {"victoria-park", "dlr"} | {f"semi/{s}" for s in SITES} | {f"corrected/{s}" for s in STEMS}
    assert expected <= names
    assert any(n.startswith("graph/") for n in names)
    for name, counts in README_COUNTS.items():
        got = registry.get(name).counts
        assert {k: got[k] for k in counts} == counts, name
    for s, stem in zip(SITES, STEMS):
        assert registry.get(f"corrected/{stem}").counts["scans"] == registry.get(f"semi/{s}").counts["scans"]
    assert {d.kind for d in registry.known_datasets()} == {"laser", "landmarks", "posegraph"}
    assert all(d.kind == "posegraph" for d in registry.known_datasets() if d.name.startswith("graph/"))


def test_aliases_and_lookup():
    assert registry.get("corrected/fr079").name == "corrected/freiburg-079"
    assert registry.get("semi/freiburg-079").name == "semi/fr079"
    with pytest.raises(KeyError, match="did you mean"):
        registry.get("semi/intell")
    with pytest.raises(ValueError):
        registry.known_datasets("nonsense")


def test_readme_table_matches_the_registry(dataset_path):
    """Every row of the README's canonical-name table is known, with its path and the URLs of its
    origin column; every data file under posegraphs/ belongs to a graph/ entry."""
    readme = dataset_path("README.md").read_text()
    table = readme.split("## Canonical names", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in table.splitlines() if r.startswith("| `")]
    assert len(rows) >= 10
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        names = re.findall(r"`([^`]+)`", cells[0])
        urls = re.findall(r"[a-z0-9.-]+\.(?:org|net|ca|de|edu)(?:/[\w./-]*)?", cells[2])
        for name in names:
            if "<" in name:
                prefix = name.split("<")[0]
                assert any(d.name.startswith(prefix) for d in registry.known_datasets()), name
                continue
            d = registry.get(name)
            for url in urls:
                assert url in d.origin, (name, url)
            first_path = re.findall(r"`([^`]+)`", cells[1])[0]
            stem = first_path.split("{")[0].split("*")[0].rstrip("/")
            assert d.path.startswith(stem.replace("**", "")), (name, d.path, stem)
    root = dataset_path("posegraphs").parent
    registered = set()
    for d in registry.known_datasets("posegraph"):
        registered.add(d.path)
        registered.update(d.files.values())
    data_files = [
        p.relative_to(root).as_posix()
        for p in (root / "posegraphs").rglob("*")
        if p.is_file() and p.name not in ("README", "hog-man-format.txt")
    ]
    assert data_files and set(data_files) <= registered


def test_every_registered_file_exists(dataset_path):
    for d in registry.known_datasets():
        dataset_path(d.path)
        for rel in d.files.values():
            dataset_path(rel)


def test_data_root_order(tmp_path, monkeypatch):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "work" / "repo"
    (tmp_path / "work" / "shared" / "datasets").mkdir(parents=True)
    c.mkdir(parents=True)
    monkeypatch.chdir(c)
    monkeypatch.setattr(registry, "_repo_root", lambda: None)
    monkeypatch.delenv("PFSLAM_DATA", raising=False)
    # ../shared/datasets from the working directory
    assert registry.data_root() == (tmp_path / "work" / "shared" / "datasets").resolve()
    monkeypatch.setenv("PFSLAM_DATA", str(b))
    assert registry.data_root() == b  # the environment wins over the working directory, even if missing
    assert registry.data_root(a) == a  # an explicit --data wins over everything
    monkeypatch.delenv("PFSLAM_DATA")
    monkeypatch.chdir(tmp_path)
    assert registry.data_root() is None
    # the repository fallback: <repo>/../shared/datasets
    monkeypatch.setattr(registry, "_repo_root", lambda: c)
    assert registry.data_root() == (tmp_path / "work" / "shared" / "datasets").resolve()
    hows = [how for _, how in registry.candidate_roots(a)]
    assert hows[0] == "--data" and hows[-1] == "../shared/datasets from the repository"


def test_resolve(tmp_path, monkeypatch):
    root = tmp_path / "data"
    (root / "laser" / "mit-killian").mkdir(parents=True)
    log = root / "laser" / "mit-killian" / "killian.clf.gz"
    log.write_bytes(b"")
    assert registry.resolve(log) == log  # an existing path is used as is
    assert registry.resolve("killian", data=root) == log
    monkeypatch.setenv("PFSLAM_DATA", str(root))
    assert registry.resolve("killian") == log
    with pytest.raises(DatasetNotFound) as ei:
        registry.resolve("killian", file="relations")
    msg = str(ei.value)
    assert str(root / "laser" / "mit-killian" / "mit-killian.relations") in msg
    assert "ais.informatik.uni-freiburg.de/slamevaluation" in msg
    with pytest.raises(DatasetNotFound, match="has no 'reference' file"):
        registry.resolve("killian", file="reference")
    with pytest.raises(DatasetNotFound, match="not a known dataset name"):
        registry.resolve("nope/nothing")
    with pytest.raises(DatasetNotFound, match="asrl.utias.utoronto.ca/datasets/mrclam"):
        registry.resolve("mrclam6")
    assert issubclass(DatasetNotFound, FileNotFoundError)


def test_resolve_without_any_root(tmp_path, monkeypatch):
    monkeypatch.delenv("PFSLAM_DATA", raising=False)
    monkeypatch.setattr(registry, "_repo_root", lambda: None)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(DatasetNotFound) as ei:
        registry.resolve("duke-loop5")
    assert "no data root found" in str(ei.value) and "from the working directory" in str(ei.value)
    assert "DP-SLAM release (Eliazar & Parr)" in str(ei.value)


def test_dataset_paths_and_entry_for_path(dataset_path):
    dataset_path("laser/semi-real/intel.clf.gz")
    p = registry.dataset_paths("semi/intel")
    assert set(p) == {"main", "reference", "relations"} and all(x.exists() for x in p.values())
    assert registry.entry_for_path(p["main"]).name == "semi/intel"
    assert registry.entry_for_path(Path("elsewhere/intel.clf.gz")) is None


def test_cli_lists_found_and_missing(tmp_path, capsys, dataset_path):
    root = dataset_path("README.md").parent
    assert main(["datasets", "--json", "--data", str(root)]) == 0
    info = json.loads(capsys.readouterr().out)
    rows = {r["name"]: r for r in info["datasets"]}
    assert set(rows) == {d.name for d in registry.known_datasets()}
    assert all(r["found"] for r in rows.values())
    assert rows["killian"]["files"]["relations"]["found"]
    assert main(["datasets", "--data", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"0 of {len(rows)} datasets found" in out
    line = next(x for x in out.splitlines() if x.strip().startswith("mrclam6 "))
    assert "missing" in line and "download: UTIAS MRCLAM, asrl.utias.utoronto.ca/datasets/mrclam" in line
