"""pfslam — probabilistic robot localization and SLAM.

The package is layered; imports flow one way::

    geometry <- maps <- models;  filters (generic);  localization, slam;  learn (optional)
    datasets, sim, eval beside the core;  viz and cli on top.

The core never imports ``viz``, ``cli`` or ``learn``.  See ``docs/design.md``.
"""

__version__ = "0.1.0"
