"""Synthetic data with known ground truth, shared by the tests and the benchmarks (neither
imports the other): ``slam_world`` (line-segment worlds, exact ray casting, lidar scans
along a drive), ``merge_views`` (pairs of overlapping robot maps cut from one real map
with a known transform), ``merge_truth`` (what such a pair's overlap offers, from the
source map alone) and ``view_fleet`` (a stand-in merge server and robots on real zenoh
sessions, for ``fleetmap view``). Not installed: run from the repository root, as tests are."""
