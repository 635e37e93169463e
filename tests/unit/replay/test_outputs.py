"""The map ``fleetmap slam`` writes classifies cells as the robot publishes them."""

from __future__ import annotations

import numpy as np

from fleetmap.devtools.synthetic.slam_world import OFFICE_TOUR, drive, office
from protocol.grid import FREE_MAX, OCCUPIED_MIN, OccupancyGrid
from robot_agent.mapview import TrinaryView
from robot_agent.replay.outputs import cropped_grid, replayed_grid
from robot_agent.slam.config import SlamConfig
from robot_agent.slam.hector import HectorSlam


def test_replayed_and_published_maps_classify_cells_the_same_way() -> None:
    slam = HectorSlam(SlamConfig())
    for scan, _ in drive(office(), OFFICE_TOUR[:2], max_scans=40):
        slam.update(scan)
    data, res, origin = slam.occupancy()
    # cells between the thresholds exist: a sign-of-log-odds map would call them known
    undecided = (data > FREE_MAX) & (data < OCCUPIED_MIN)
    assert np.count_nonzero(undecided) > 10
    # the first published frame (no history yet: no hysteresis) is the plain classification
    published = TrinaryView(margin=15).update(OccupancyGrid(data, res, *origin))
    replayed = replayed_grid(slam)
    expected = cropped_grid(published.data, res, origin)
    np.testing.assert_array_equal(replayed.data, expected.data)
    assert (replayed.origin_x, replayed.origin_y) == (expected.origin_x, expected.origin_y)
    assert set(np.unique(replayed.data).tolist()) == {-1, 0, 100}
