"""pfslam.eval."""
