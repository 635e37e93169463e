"""Every driver a lidar test started is closed after it, even when the test failed."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.unit.hw import harness


@pytest.fixture(autouse=True)
def _close_lidars() -> Iterator[None]:
    yield
    while harness.OPEN:
        run = harness.OPEN.pop()
        run.lidar.close()
        run.emu.close()
