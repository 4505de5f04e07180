"""pfslam.localization."""
