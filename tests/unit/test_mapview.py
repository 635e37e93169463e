from __future__ import annotations

import numpy as np

from protocol.grid import OccupancyGrid
from robot_agent.mapview import TrinaryView


def _g(values: list[list[int]], ox: float = 0.0) -> OccupancyGrid:
    return OccupancyGrid(np.array(values, dtype=np.int8), 0.05, ox, 0.0)


def test_classes_and_hysteresis() -> None:
    v = TrinaryView(margin=15)
    out = v.update(_g([[-1, 10, 30, 70, 90]]))
    assert out.data.tolist() == [[-1, 0, -1, 100, 100]]
    # small drifts around the thresholds do not flip published cells
    out = v.update(_g([[-1, 55, 40, 40, 60]]))
    assert out.data.tolist() == [[-1, 0, -1, 100, 100]]
    # crossing 50 by the margin does
    out = v.update(_g([[-1, 66, 20, 34, 90]]))
    assert out.data.tolist() == [[-1, 100, 0, 0, 100]]


def test_growth_keeps_the_history_in_place() -> None:
    v = TrinaryView(margin=15)
    v.update(_g([[90, 10]]))
    grown = v.update(_g([[-1, 40, 60]], ox=-0.05))  # one new column on the left
    assert grown.data.tolist() == [[-1, 100, 0]]


def test_margin_zero_is_plain_trinary() -> None:
    v = TrinaryView(margin=0)
    v.update(_g([[90]]))
    assert v.update(_g([[49]])).data.tolist() == [[-1]]
