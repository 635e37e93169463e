from __future__ import annotations

import numpy as np
import pytest

from robot_agent.nav.coverage import CoverageMap
from robot_agent.nav.follower import PathFollower
from robot_agent.sim.raycast import RayCaster
from tests.unit.sim.worlds import room, two_rooms


def test_what_the_sensor_sees_stops_at_walls_and_range() -> None:
    world = two_rooms()
    cov = CoverageMap(world, RayCaster(world), sensor_range=3.0)
    assert cov.fraction == 0.0
    before = cov.visible_unseen(1.0, 3.5)
    cov.observe(1.0, 3.5)  # in the left room; the door is more than 3 m away
    seen = cov.seen & world.free
    xs = (np.nonzero(seen)[1] + 0.5) * world.resolution
    ys = (np.nonzero(seen)[0] + 0.5) * world.resolution
    assert np.hypot(xs - 1.0, ys - 3.5).max() <= 3.0 + 0.05  # within range
    assert xs.max() < 4.0  # the wall hides the right room
    # the estimate (fewer beams) saw part of what the full observation marks; afterwards
    # nothing is left to see from there
    area = cov.fraction * world.free_area
    assert 0.4 * area < before <= area
    assert cov.visible_unseen(1.0, 3.5) < 0.05 * before
    # from the doorway the other room opens up
    assert cov.visible_unseen(4.05, 2.0) > 2.0


def test_a_robot_at_the_centre_of_a_room_sees_all_of_it() -> None:
    world = room(block=False)
    cov = CoverageMap(world, RayCaster(world), sensor_range=12.0, beams=720)
    cov.observe(3.0, 2.0)
    assert cov.fraction > 0.99


def test_extending_a_path_keeps_going_without_a_stop() -> None:
    f = PathFollower()
    f.set_path(np.array([[0.0, 0.0], [2.0, 0.0]]))
    pose = (1.5, 0.0, 0.0)
    f.command(pose, 0.05)
    before = f.remaining
    f.extend(np.array([[2.0, 0.0], [2.0, 3.0]]))  # starts at the old end: not duplicated
    assert len(f.path) == 3 and f.remaining == pytest.approx(before + 3.0)
    assert not f.done
    with pytest.raises(ValueError, match="finite"):
        f.extend(np.array([[np.inf, 0.0]]))
