"""Simulated worlds, robots and sensors that write the same logs as a real robot.

``make_office`` / ``make_landmark_world`` build seeded worlds, ``simulate`` drives a robot round
one (true poses, noisy odometry, lidar scans with people, landmark observations) and ``write_log``
writes the run as a CARMEN log, a TUM ground truth and a picture.
"""

from .robot import GridPlanner, follow_path, plan_route, sample_odometry
from .scenario import SimResult, simulate, write_log
from .sensors import Lidar, People, RangeBearingSensor, cast_segments
from .world import World, load_world, make_landmark_world, make_office

__all__ = [
    "GridPlanner",
    "Lidar",
    "People",
    "RangeBearingSensor",
    "SimResult",
    "World",
    "cast_segments",
    "follow_path",
    "load_world",
    "make_landmark_world",
    "make_office",
    "plan_route",
    "sample_odometry",
    "simulate",
    "write_log",
]
