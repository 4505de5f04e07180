"""The dataset registry: canonical names of the real-robot datasets, where they live, what they hold.

Every name of the data root's ``README.md`` (table "Canonical names") is known here, with its path
relative to the data root, its kind (``laser``, ``landmarks``, ``posegraph``), its file format, a
description, the origin given in that README (for users without the data folder; no other URLs are
made up here) and the record counts that README states (tests check the readers against them).

The data root (``docs/design.md``, section Data root) is, in this order: the explicit ``--data``
argument, ``$PFSLAM_DATA``, ``../shared/datasets`` relative to the working directory, and
``../shared/datasets`` relative to the repository that holds this file.  The data are read in place,
never copied.

Wherever a path is accepted a canonical name is too: :func:`resolve` returns an existing path as is,
looks a name up otherwise, and raises :class:`DatasetNotFound` (a ``FileNotFoundError``) saying where
it looked and where the data can be downloaded.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from pfslam.datasets.errors import DatasetNotFound

__all__ = [
    "Dataset",
    "DatasetNotFound",
    "SEMI_REAL_SITES",
    "candidate_roots",
    "data_root",
    "dataset_paths",
    "entry_for_path",
    "get",
    "known_datasets",
    "resolve",
]

KINDS = ("laser", "landmarks", "posegraph")


@dataclass(frozen=True)
class Dataset:
    """One registry entry.

    Attributes
    ----------
    name : str
        Canonical name (``"killian"``, ``"semi/intel"``, ``"graph/m3500"``, ...).
    path : str
        Main file or folder, relative to the data root (POSIX separators).
    kind : str
        ``"laser"``, ``"landmarks"`` or ``"posegraph"``.
    format : str
        Reader format: ``carmen``, ``dpslam``, ``mines``, ``mrclam``, ``victoria``, ``dlr``, ``g2o``,
        ``toro``, ``isam``.
    description : str
    origin : str
        Where the data come from / can be downloaded (as the README's origin column says).
    counts : dict of str to int
        Record counts stated by the README (e.g. ``{"scans": 3873, "relations": 4677}``).
    files : dict of str to str
        Further files, relative to the data root (``"relations"``, ``"reference"``, ``"groundtruth"``).
    max_range : float or None
        Max range (m) the laser reader must use when the log itself does not say it right (the
        "no return" code of the log), else None.
    aliases : tuple of str
        Other accepted names.
    """

    name: str
    path: str
    kind: str
    format: str
    description: str
    origin: str
    counts: dict[str, int] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    max_range: float | None = None
    aliases: tuple[str, ...] = ()


# ------------------------------------------------------------------------------------ the table

_RADISH = "derived from the corrected logs (Radish, radish.sourceforge.net; Stachniss's corrected logs)"
_CORRECTED = "Radish, radish.sourceforge.net; Stachniss's corrected logs"
_MRCLAM = "UTIAS MRCLAM, asrl.utias.utoronto.ca/datasets/mrclam"
_SESYNC = "SE-Sync example graphs (Rosen et al., IJRR 2019; Carlone & Censi, T-RO 2014)"
_ISAM = "iSAM example data (Kaess et al.)"
_OTHER = "public pose-graph benchmark collections (see posegraphs/ in the data README)"

SEMI_REAL_SITES: MappingProxyType[str, tuple[str, str, int, float | None]] = MappingProxyType(
    {
        "intel": ("intel", "Intel Research Lab, Seattle (D. Hähnel), 180 beams", 910, None),
        "aces": ("aces", "ACES building, UT Austin (P. Beeson), 180 beams; 50 m = no return", 440, 50.0),
        "fr079": (
            "freiburg-079",
            "University of Freiburg, building 079 (C. Stachniss), 360 beams",
            4791,
            None,
        ),
        "fr101": ("freiburg-101", "University of Freiburg, building 101, 360 beams", 292, None),
        "fr-campus": (
            "freiburg-campus",
            "Freiburg campus (outdoor), 360 beams; keyframe k stamped k s",
            2008,
            None,
        ),
        "inf-corridor": (
            "infinite-corridor",
            "MIT Infinite Corridor, 180 beams; keyframe k stamped k s; 51 m readings = no return",
            1941,
            50.0,
        ),
    }
)
"""Semi-real sites: short name -> (file stem, description, keyframes, max range override).

ACES: the README gives 50 m as its "no return" value.  Infinite Corridor: the log (FLASER, no PARAM)
holds the same spike of 51.05-51.16 m readings as Killian, whose ROBOTLASER1 lines declare 50 m; the
same 50 m is used, so those readings are max-range readings and not obstacles 51 m away."""


def _build() -> dict[str, Dataset]:
    e: list[Dataset] = [
        Dataset(
            "killian",
            "laser/mit-killian/killian.clf.gz",
            "laser",
            "carmen",
            "MIT Killian Court (M. Bosse): 180-beam SICK ROBOTLASER1 scans, poses = incremental odometry "
            "chained from the source pose graph; Kümmerle et al. relations",
            "derived from the MIT Killian Court data and the Kümmerle et al. 2009 relations "
            "(ais.informatik.uni-freiburg.de/slamevaluation)",
            counts={"scans": 3873, "relations": 4677, "relations_matched": 658},
            files={"relations": "laser/mit-killian/mit-killian.relations"},
        )
    ]
    for short, (stem, desc, n, mr) in SEMI_REAL_SITES.items():
        aliases = () if short == stem else (f"semi/{stem}",)
        e.append(
            Dataset(
                f"semi/{short}",
                f"laser/semi-real/{stem}.clf.gz",
                "laser",
                "carmen",
                f"semi-real raw-odometry CARMEN log: {desc}; reference = corrected keyframe poses",
                _RADISH,
                counts={"scans": n, "reference_poses": n},
                files={
                    "reference": f"laser/semi-real/{stem}.reference.tum.gz",
                    "relations": f"laser/semi-real/{stem}.relations.gz",
                },
                max_range=mr,
                aliases=aliases,
            )
        )
    for short, (stem, desc, n, mr) in SEMI_REAL_SITES.items():
        e.append(
            Dataset(
                f"corrected/{stem}",
                f"laser/corrected/{stem}-corrected.log.gz",
                "laser",
                "carmen",
                f"GMapping-corrected keyframe CARMEN log (maps with known poses, not odometry input): {desc}",
                _CORRECTED,
                counts={"scans": n},
                max_range=mr,
                aliases=() if short == stem else (f"corrected/{short}",),
            )
        )
    e += [
        Dataset(
            "duke-loop5",
            "laser/duke-loop5/loop5.log.gz",
            "laser",
            "dpslam",
            "DP-SLAM Duke loop: 'Odometry x y theta' + 'Laser 181 r1..r181' pairs, no timestamps",
            "DP-SLAM release (Eliazar & Parr)",
            counts={"scans": 551, "odometry": 551},
        ),
        Dataset(
            "mines1",
            "laser/mines/exp1.dat.gz",
            "laser",
            "mines",
            "Mines ParisTech log 1: wheel encoder counts + 682-beam URG-04LX scans (mm)",
            "CoreSLAM/BreezySLAM examples",
            counts={"scans": 756},
        ),
        Dataset(
            "mines2",
            "laser/mines/exp2.dat.gz",
            "laser",
            "mines",
            "Mines ParisTech log 2: wheel encoder counts + 682-beam URG-04LX scans (mm)",
            "CoreSLAM/BreezySLAM examples",
            counts={"scans": 641},
        ),
        Dataset(
            "mrclam6",
            "landmarks/mrclam/raw/MRCLAM_Dataset6",
            "landmarks",
            "mrclam",
            "UTIAS MRCLAM dataset 6 as released: 5 robots, 15 landmarks, odometry, barcode range-bearing "
            "measurements, Vicon ground truth",
            _MRCLAM,
            counts={"robots": 5, "landmarks": 15},
        ),
        Dataset(
            "mrclam1-50hz",
            "landmarks/mrclam/synced-50hz/MRCLAM_Dataset1",
            "landmarks",
            "mrclam",
            "MRCLAM dataset 1 resampled to one 50 Hz clock from 0 s (robot files without header)",
            f"derived (resampled) from MRCLAM ({_MRCLAM})",
        ),
        Dataset(
            "mrclam2-50hz",
            "landmarks/mrclam/synced-50hz/MRCLAM_Dataset2",
            "landmarks",
            "mrclam",
            "MRCLAM dataset 2 resampled to one 50 Hz clock from 0 s (robot files without header)",
            f"derived (resampled) from MRCLAM ({_MRCLAM})",
        ),
        Dataset(
            "victoria-park",
            "landmarks/victoria-park",
            "landmarks",
            "victoria",
            "Victoria Park, Sydney: car dead reckoning (DRS), SICK laser among trees (361 beams), GPS",
            "ACFR, University of Sydney (Guivant & Nebot)",
            counts={"scans": 7230},
            files={"ascii": "landmarks/victoria-park/ascii-original/victoria_park_ascii.zip"},
        ),
        Dataset(
            "dlr",
            "landmarks/dlr/map.circles.gz",
            "landmarks",
            "dlr",
            "DLR Spatial Cognition dataset: STEP odometry and LANDMARK_C circle observations",
            "DLR Spatial Cognition (U. Frese), via OpenSLAM SLoM",
        ),
    ]
    graphs = [
        # name, path, format, description, origin, counts, files
        ("intel", "se-sync/intel.g2o.gz", "g2o", "Intel lab (vertex values already optimized)", _SESYNC),
        ("mit", "se-sync/MIT.g2o.gz", "g2o", "MIT Killian Court graph", _SESYNC),
        (
            "ais2klinik",
            "se-sync/ais2klinik.g2o.gz",
            "g2o",
            "Freiburg hospital (most vertices optimized)",
            _SESYNC,
        ),
        ("city10000", "se-sync/city10000.g2o.gz", "g2o", "simulated city, 10000 poses", _SESYNC),
        ("manhattan", "se-sync/manhattan.g2o.gz", "g2o", "Manhattan world, edges only", _SESYNC),
        ("kitti_00", "se-sync/kitti_00.g2o.gz", "g2o", "KITTI sequence 00, edges only", _SESYNC),
        ("kitti_02", "se-sync/kitti_02.g2o.gz", "g2o", "KITTI sequence 02, edges only", _SESYNC),
        ("kitti_05", "se-sync/kitti_05.g2o.gz", "g2o", "KITTI sequence 05, edges only", _SESYNC),
        ("intel-carlone", "other/intel-carlone.g2o", "g2o", "Intel lab graph (Carlone)", _OTHER),
        ("m3500", "other/M3500.toro", "toro", "Manhattan 3500 (TORO format)", _OTHER),
        ("m3500b", "other/M3500b.g2o", "g2o", "Manhattan 3500, variant b (g2o)", _OTHER),
        ("killian-small", "other/killian-small.toro", "toro", "Killian Court, small graph (TORO)", _OTHER),
        ("w10000", "other/w10000.graph.gz", "toro", "simulated world, 10000 poses (VERTEX2/EDGE2)", _OTHER),
        (
            "killian-input",
            "other/killian-input.g2o.gz",
            "g2o",
            "Killian graph with vertices set to the odometry chain",
            _OTHER,
        ),
    ]
    for name, rel, fmt, desc, origin in graphs:
        e.append(
            Dataset(f"graph/{name}", f"posegraphs/{rel}", "posegraph", fmt, f"pose graph: {desc}", origin)
        )
    isam = [
        ("manhattan-olson3500", "manhattanOlson3500", {"poses": 3500, "constraints": 5598}, True),
        ("city10000", "city10000", {}, True),
        ("city-trees10000", "cityTrees10000", {}, True),
        ("victoria-park", "victoriaPark", {"poses": 6969, "landmarks": 151}, False),
    ]
    for name, stem, counts, gt in isam:
        e.append(
            Dataset(
                f"graph/isam/{name}",
                f"posegraphs/isam/{stem}.txt.gz",
                "posegraph",
                "isam",
                f"iSAM text format ({stem}; covariance entries are square-root information)",
                _ISAM,
                counts=counts,
                files={"groundtruth": f"posegraphs/isam/groundtruth/{stem}_groundtruth.txt.gz"} if gt else {},
            )
        )
    table: dict[str, Dataset] = {}
    for d in e:
        assert d.kind in KINDS and d.name not in table, d.name
        table[d.name] = d
    return table


def _table() -> dict[str, Dataset]:
    # built on each call (cheap, ~50 entries) so there is no module-level mutable state
    return _build()


def known_datasets(kind: str | None = None) -> list[Dataset]:
    """Every registry entry (in README order), optionally only those of one ``kind``."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
    return [d for d in _table().values() if kind is None or d.kind == kind]


def get(name: str) -> Dataset:
    """The entry of a canonical name or alias.

    Raises
    ------
    KeyError
        Unknown name (the message lists the close matches).
    """
    table = _table()
    if name in table:
        return table[name]
    for d in table.values():
        if name in d.aliases:
            return d
    import difflib

    close = difflib.get_close_matches(name, list(table), n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise KeyError(f"unknown dataset name {name!r}{hint}")


# ------------------------------------------------------------------------------------ data root


def _repo_root() -> Path | None:
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "pyproject.toml").is_file() and (parent / "src" / "pfslam").is_dir():
            return parent
    return None


def candidate_roots(explicit: str | Path | None = None) -> list[tuple[Path, str]]:
    """Where the data root is looked for, in order: ``[(path, how it was chosen), ...]``."""
    out: list[tuple[Path, str]] = []
    if explicit is not None:
        out.append((Path(explicit), "--data"))
    env = os.environ.get("PFSLAM_DATA")
    if env:
        out.append((Path(env), "$PFSLAM_DATA"))
    out.append((Path.cwd() / ".." / "shared" / "datasets", "../shared/datasets from the working directory"))
    repo = _repo_root()
    if repo is not None:
        out.append((repo.parent / "shared" / "datasets", "../shared/datasets from the repository"))
    return out


def data_root(explicit: str | Path | None = None) -> Path | None:
    """The data root.

    Parameters
    ----------
    explicit : str or Path, optional
        A root given by the user (``--data``): returned as is, whether it exists or not (so a wrong
        ``--data`` is reported, not silently replaced).

    Returns
    -------
    Path or None
        ``explicit``, else ``$PFSLAM_DATA`` (as is), else the first existing of
        ``./../shared/datasets`` and ``<repository>/../shared/datasets``; None if none exists.
    """
    if explicit is not None:
        return Path(explicit)
    env = os.environ.get("PFSLAM_DATA")
    if env:
        return Path(env)
    for p, _ in candidate_roots(None):
        if p.is_dir():
            return p.resolve()
    return None


def _not_found(d: Dataset, rel: str, data: str | Path | None) -> DatasetNotFound:
    root = data_root(data)
    if root is None:
        tried = "; ".join(f"{p} ({how})" for p, how in candidate_roots(data))
        where = f"no data root found (looked in: {tried})"
    else:
        where = f"looked for {root / rel}"
    return DatasetNotFound(
        f"dataset {d.name!r} not found: {where}. Download it from: {d.origin}; "
        "then point --data or $PFSLAM_DATA at the data root"
    )


def dataset_paths(name: str, data: str | Path | None = None, *, check: bool = True) -> dict[str, Path]:
    """All files of a dataset: ``{"main": ..., "relations": ..., "reference": ..., ...}``.

    Parameters
    ----------
    name : str
        Canonical name or alias.
    data : str or Path, optional
        Data root (see :func:`data_root`).
    check : bool
        Raise :class:`DatasetNotFound` if the main file or any further file is missing.

    Raises
    ------
    KeyError
        Unknown name.
    DatasetNotFound
        Missing data (with ``check``).
    """
    d = get(name)
    root = data_root(data)
    rels = {"main": d.path, **d.files}
    if root is None:
        if check:
            raise _not_found(d, d.path, data)
        root = Path(".")
    out = {k: root / rel for k, rel in rels.items()}
    if check:
        for k, p in out.items():
            if not p.exists():
                raise _not_found(d, rels[k], data)
    return out


def resolve(name_or_path: str | Path, data: str | Path | None = None, *, file: str = "main") -> Path:
    """A path for a dataset name or a path.

    Parameters
    ----------
    name_or_path : str or Path
        An existing path (returned as is) or a canonical name / alias.
    data : str or Path, optional
        Data root (see :func:`data_root`).
    file : str
        Which file of the dataset: ``"main"`` (the log / folder), or one of its further files
        (``"relations"``, ``"reference"``, ``"groundtruth"``, ...).

    Returns
    -------
    Path

    Raises
    ------
    DatasetNotFound
        A known name whose data are missing (the message says where it looked and where to download
        the data), or something that is neither an existing path nor a known name.
    """
    p = Path(name_or_path)
    if file == "main" and p.exists():
        return p
    try:
        d = get(str(name_or_path))
    except KeyError as exc:
        if p.exists():
            raise DatasetNotFound(
                f"{name_or_path}: a file, not a dataset name; it has no {file!r} file"
            ) from None
        raise DatasetNotFound(
            f"{name_or_path}: no such file, and not a known dataset name ({exc.args[0]}); "
            "run 'pfslam datasets' for the list"
        ) from None
    rels = {"main": d.path, **d.files}
    if file not in rels:
        raise DatasetNotFound(f"dataset {d.name!r} has no {file!r} file (it has: {', '.join(rels)})")
    root = data_root(data)
    if root is None:
        raise _not_found(d, rels[file], data)
    out = root / rels[file]
    if not out.exists():
        raise _not_found(d, rels[file], data)
    return out


def entry_for_path(path: str | Path) -> Dataset | None:
    """The registry entry whose main file ``path`` is (matched on the path's ending), else None."""
    s = Path(path).as_posix()
    for d in _table().values():
        if s == d.path or s.endswith("/" + d.path):
            return d
    return None
