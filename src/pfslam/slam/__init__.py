"""pfslam.slam."""
