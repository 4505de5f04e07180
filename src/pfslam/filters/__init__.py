"""pfslam.filters."""
