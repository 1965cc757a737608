"""Coupled dynamics of a small arm riding on a large arm, with ROS 2 nodes around it."""

__version__ = '0.1.0'
