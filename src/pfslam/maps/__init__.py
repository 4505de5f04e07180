"""Maps: occupancy grids (log-odds, ray tracing, ray casting, distance fields) and landmark maps.

``OccupancyGrid`` (Probabilistic Robotics, ch. 9), exact ray casting ``cast_rays`` (sec. 6.3),
ROS map_server files ``load_map`` / ``save_map``, pictures ``save_png`` and ``LandmarkMap``.
"""

from .io import MapFormatError, load_map, save_map, save_png
from .landmarks import LandmarkMap
from .occupancy import OccupancyGrid
from .raycast import cast_rays, free_rectangle_index, free_square_index

__all__ = [
    "LandmarkMap",
    "MapFormatError",
    "OccupancyGrid",
    "cast_rays",
    "free_rectangle_index",
    "free_square_index",
    "load_map",
    "save_map",
    "save_png",
]
