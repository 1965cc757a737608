"""Benchmarks of serialdyn_ros (run from the source tree; see docs/BENCHMARKS.md)."""
