"""pfslam.models."""
