"""``fleetmap view``: the fleet live in a browser (map, robots, status) and steering.

- :mod:`fleetmap.view.frames`: what the page receives (map tiles, poses, status), as bytes.
- :mod:`fleetmap.view.feed`: the zenoh side, one client session following the fleet.
- :mod:`fleetmap.view.web`: the web side, one page over HTTP and a WebSocket per browser.
- :mod:`fleetmap.view.command`: the CLI that wires the two.
"""
