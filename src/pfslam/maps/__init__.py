"""pfslam.maps."""
