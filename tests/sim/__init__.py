"""Tests of pfslam.sim (a package so that module names do not clash with other test folders)."""
