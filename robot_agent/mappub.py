"""The map publisher thread: encodes the robot's map as deltas and sends them with
congestion control BLOCK (a slow link blocks this thread, never the SLAM loop); it also
answers the full-map queryable, so the snapshot and the delta stream share one encoder and
one sequence."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from protocol.daemon import Mailbox
from protocol.grid import OccupancyGrid
from protocol.gridcodec import MapStreamEncoder
from robot_agent.transport import AgentTransport

__all__ = ["MapPublisher"]

log = logging.getLogger(__name__)


class MapPublisher:
    def __init__(
        self,
        transport: AgentTransport,
        encoder: MapStreamEncoder,
        wall: Callable[[], float] = time.time,
        poll_s: float = 0.02,
    ) -> None:
        self.transport = transport
        self.encoder = encoder
        self.wall = wall
        self.poll_s = poll_s
        self._grids: Mailbox[OccupancyGrid] = Mailbox()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="map-publisher", daemon=True)
        self._seq = encoder.seq  # a resumed stream goes on from its saved seq
        self.published = 0
        self.errors = 0

    @property
    def seq(self) -> int:
        return self._seq

    @property
    def dropped(self) -> int:
        return self._grids.dropped

    def start(self) -> None:
        self._thread.start()

    def submit(self, grid: OccupancyGrid) -> None:
        """Hand over the newest map (an unsent older one is replaced)."""
        self._grids.put(grid)

    def stop(self, timeout: float = 1.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def _run(self) -> None:
        while not self._stop.is_set():
            grid = self._grids.get(timeout=self.poll_s)
            try:
                if grid is not None:
                    msg = self.encoder.update(grid, self.wall())
                    self._seq = self.encoder.seq
                    if msg is not None:
                        self.transport.publish_map(msg)
                        self.published += 1
                for q in self.transport.pending_map_queries():
                    snap = self.encoder.snapshot(self.wall()) if self.encoder.last else None
                    self.transport.answer_map_query(q, snap)
            except Exception:  # encoding bugs must not silence the map forever
                self.errors += 1
                log.exception("map publishing failed; will retry with the next map")
