"""pfslam.viz."""
