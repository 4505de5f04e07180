"""pfslam.datasets: readers and writers of robot data files, and the dataset registry.

* :mod:`~pfslam.datasets.carmen` -- CARMEN laser logs (streaming reader, writer)
* :mod:`~pfslam.datasets.laserlogs` -- any laser log by name or path (CARMEN, DP-SLAM, Mines)
* :mod:`~pfslam.datasets.tum` -- TUM trajectories;  :mod:`~pfslam.datasets.relations` -- Kümmerle relations
* :mod:`~pfslam.datasets.registry` -- canonical dataset names, the data root, ``resolve``
* :mod:`~pfslam.datasets.g2o` -- g2o / TORO / iSAM pose graphs
* :mod:`~pfslam.datasets.mrclam` -- UTIAS MRCLAM
* :mod:`~pfslam.datasets.victoria` -- Victoria Park ASCII release;  :mod:`~pfslam.datasets.dlr` -- DLR circles
* :mod:`~pfslam.datasets.errors` -- ``DataFormatError`` (file, line, expected, found), ``DatasetNotFound``

The names below are imported lazily (on first use), so ``import pfslam.datasets`` is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    # errors
    "DataFormatError": "errors",
    "DataFormatWarning": "errors",
    "DatasetNotFound": "errors",
    # CARMEN
    "CarmenLog": "carmen",
    "ReadStats": "carmen",
    "iter_carmen": "carmen",
    "read_carmen": "carmen",
    "write_carmen": "carmen",
    # TUM, relations
    "read_tum": "tum",
    "write_tum": "tum",
    "Relations": "relations",
    "read_relations": "relations",
    "write_relations": "relations",
    # other laser logs
    "open_laser_log": "laserlogs",
    "iter_dpslam": "laserlogs",
    "iter_mines": "laserlogs",
    "semi_real": "laserlogs",
    # registry
    "Dataset": "registry",
    "data_root": "registry",
    "resolve": "registry",
    "dataset_paths": "registry",
    "known_datasets": "registry",
    # --- landmark and pose-graph readers (g2o, mrclam, victoria, dlr): their owner adds them here ---
    "PoseGraph": "g2o",
    "read_g2o": "g2o",
    "write_g2o": "g2o",
    "MRCLAM": "mrclam",
    "MRCLAMRobot": "mrclam",
    "MRCLAMMeasurements": "mrclam",
    "read_mrclam": "mrclam",
    "split_measurements": "mrclam",
    "VictoriaPark": "victoria",
    "VictoriaLaser": "victoria",
    "VictoriaVehicle": "victoria",
    "iter_victoria_laser": "victoria",
    "read_victoria_park": "victoria",
    "read_victoria_laser": "victoria",
    "read_victoria_drs": "victoria",
    "read_victoria_gps": "victoria",
    "read_victoria_events": "victoria",
    "read_victoria_graph": "victoria",
    "DLRLog": "dlr",
    "read_dlr": "dlr",
    # --- end of landmark and pose-graph readers ---
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'pfslam.datasets' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"pfslam.datasets.{mod}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
