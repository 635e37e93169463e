from __future__ import annotations

import numpy as np

from merge_server.render import crop_known, render_paths
from protocol.grid import OccupancyGrid


def test_crop_keeps_world_coordinates() -> None:
    d = np.full((100, 80), -1, np.int8)
    d[40:50, 30:35] = 0
    g = OccupancyGrid(d, 0.1, -4.0, -5.0)
    c = crop_known(g, margin_cells=2)
    assert c.data.shape == (14, 9)
    x, y = g.cell_to_world(30, 40)
    col, row = c.world_to_cell(x, y)
    assert (int(col), int(row)) == (2, 2)
    assert crop_known(OccupancyGrid.unknown(5, 5, 0.1)).data.shape == (5, 5)


def test_paths_are_drawn_in_colour() -> None:
    d = np.zeros((60, 60), np.int8)
    g = OccupancyGrid(d, 0.1)
    img = render_paths(g, {"r1": np.array([[0.5, 0.5], [5.0, 5.0]])}, scale=2)
    assert img.ndim == 3 and img.shape[2] == 3
    colourful = np.abs(img[:, :, 0].astype(int) - img[:, :, 2].astype(int)) > 100
    assert colourful.sum() > 50
