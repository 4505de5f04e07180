"""pfslam.cli."""
