"""pfslam.sim."""
