"""pfslam.datasets."""
