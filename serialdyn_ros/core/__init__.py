"""Derive the dynamics of two serially connected arms (core, ROS-free)."""
