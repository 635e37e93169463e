"""Synthetic data with known ground truth, shared by the tests and the benchmarks (neither
imports the other): ``slam_world`` (line-segment worlds, exact ray casting, lidar scans
along a drive), ``merge_views`` (pairs of overlapping robot maps cut from one real map
with a known transform) and ``merge_truth`` (what such a pair's overlap offers, from the
source map alone). Not installed: run from the repository root, as tests are."""
