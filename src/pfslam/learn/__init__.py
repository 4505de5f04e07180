"""pfslam.learn."""
