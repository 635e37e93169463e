"""``fleetmap view``: what a browser sees and what the view costs.

    .venv/bin/python benchmarks/view.py [--updates 30] [--duration 60] [--rounds 2]
                                        [--screenshot docs/view.png] [--skip-demo]

1. Tile latency and pan frame time, in headless Chromium (Debian's, /usr/bin/chromium)
   against an in-process stand-in fleet on loopback publishing a 2000 x 2000-cell global map
   (the bundled small_house world scaled up). Latency: the page's own clock from the global
   map message's stamp (set by its publisher) to the end of the frame that drew it, for
   ``--updates`` single-tile changes 0.3 s apart (median, p95). Frame time: the page pans the
   map by 7 px per animation frame for 300 frames at two zooms (whole map fitted; 2 px per
   cell); reported are the p95 of the draw call's time (map blit + robots) and of the
   interval between animation frames (what the eye sees; headless Chromium paces at 60 Hz),
   next to the same page's interval while it draws nothing (the machine's baseline).
2. A whole ``fleetmap demo`` (2 robots, ``--duration`` s, --keep-going) runs ``--rounds``
   times with no scripted WebSocket client and as often with 10, alternating (A B A B):
   bytes per second received by each client (one browser's worth) and the merge server's
   robot -> global map latency (its report's median) with 10 clients over none, as a ratio
   of the medians over rounds, and the view process's CPU share (the cost that could reach
   the merge server, /proc over 3/4 of the run). The clients talk to the view, never to
   the merge server.
Targets (issue 20): latency < 0.5 s median; frame time p95 < 16 ms; < 20 KB/s per browser;
merge latency with 10 clients within 10 % of none. Timing is noisy on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fleetmap.devtools.loopback import free_port
from fleetmap.devtools.procstat import proc_usage
from fleetmap.devtools.progress import Progress
from fleetmap.devtools.synthetic.view_fleet import KEYS, StandInFleet
from fleetmap.view.command import start_view
from protocol.grid import OccupancyGrid
from protocol.mapfile import read_map
from protocol.session import ZenohSettings, close_quietly, open_session
from robot_agent.sim.worlds import bundled_world

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
PAN_JS = """async ([frames, pan]) => {
    const fm = window.fleetmap, gaps = [];
    fm.stats.drawMs.length = 0;
    let last = null;
    await new Promise((done) => {
        let n = 0;
        const step = (t) => {
            if (last !== null) gaps.push(t - last);
            last = t;
            if (pan) { fm.view.left += (n % 100 < 50 ? 7 : -7); fm.requestDraw(); }
            if (++n < frames) requestAnimationFrame(step); else done();
        };
        requestAnimationFrame(step);
    });
    return {draw: fm.stats.drawMs.slice(), gaps};
}"""


def p95(values: list[float]) -> float:
    return float(np.percentile(values, 95)) if values else float("nan")


def big_map(side: int = 2000) -> OccupancyGrid:
    truth = read_map(bundled_world())
    img = cv2.resize(truth.data.view(np.uint8), (side, side), interpolation=cv2.INTER_NEAREST)
    return OccupancyGrid(img.view(np.int8).copy(), 0.05, -50.0, -50.0)


def browser_numbers(updates: int) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    ep = f"tcp/127.0.0.1:{free_port()}"
    local = ZenohSettings(multicast_scouting=False, shared_memory=False)
    sessions = [open_session(replace(local, mode="router", listen=(ep,)))]
    sessions += [open_session(replace(local, mode="client", connect=(ep,))) for _ in range(2)]
    fleet = StandInFleet(sessions[1])
    grid = big_map()
    fleet.poses["r1"] = (0.0, 0.0, 0.3)
    fleet.publish_global(grid)
    fleet.start()
    view = start_view(sessions[2], KEYS, "127.0.0.1", 0, token="benchmark-token-000000")
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {}
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            ctx = b.new_context(viewport={"width": 1280, "height": 800}, bypass_csp=True)
            page = ctx.new_page()
            page.goto(view.url)
            page.wait_for_function(
                f"(fleetmap.state.layers.global || {{}}).seq === {fleet.enc.seq}", timeout=30_000
            )
            with Progress(updates, "tile latency") as bar:
                for _ in range(updates):
                    data = grid.data.copy()
                    r, c = rng.integers(0, 2000 - 32, 2)
                    data[r : r + 8, c : c + 8] = 100 if data[r, c] != 100 else 0
                    grid = OccupancyGrid(data, grid.resolution, grid.origin_x, grid.origin_y)
                    fleet.publish_global(grid)
                    page.wait_for_function(
                        f"fleetmap.state.layers.global.seq === {fleet.enc.seq}", timeout=10_000
                    )
                    time.sleep(0.3)
                    bar.update(1)
            lat = page.evaluate("fleetmap.stats.latencies")
            arr = page.evaluate("fleetmap.stats.arrivals")
            for key, values in (("tile_latency_s", lat), ("tile_arrival_s", arr)):
                out[key] = {
                    "median": statistics.median(values),
                    "p95": p95(values),
                    "n": len(values),
                }
            for name, setup in (
                ("fitted", "document.getElementById('fit').click()"),
                ("2px_per_cell", "fleetmap.setView(2, -1000, -1000)"),
            ):
                page.evaluate(setup)
                page.evaluate(PAN_JS, [30, True])  # warm-up
                idle = page.evaluate(PAN_JS, [300, False])  # baseline: same page, no drawing
                res = page.evaluate(PAN_JS, [300, True])
                out[f"pan_{name}"] = {
                    "draw_ms_p95": p95(res["draw"]),
                    "draw_ms_median": statistics.median(res["draw"]),
                    "frame_interval_ms_p95": p95(res["gaps"]),
                    "frame_interval_ms_p95_idle_baseline": p95(idle["gaps"]),
                    "frames": len(res["draw"]),
                }
            b.close()
    finally:
        view.close()
        fleet.close()
        for s in reversed(sessions):
            close_quietly(s)
    return out


class Client(threading.Thread):
    """A scripted browser: a view-only WebSocket that counts the bytes it receives."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.bytes = 0
        self.t0 = self.t1 = 0.0

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        try:
            with connect(self.url, max_size=None) as ws:
                ws.send(json.dumps({"t": "hello"}))
                self.t0 = time.monotonic()
                for msg in ws:
                    self.bytes += len(msg)
                    self.t1 = time.monotonic()
        except (ConnectionClosed, OSError):
            pass


def shoot(url: str, path: Path) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = b.new_context(viewport={"width": 1100, "height": 640}).new_page()
        page.goto(url)
        page.wait_for_selector(".robot", timeout=20_000)
        time.sleep(3.0)
        png = page.screenshot()
        b.close()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])


def _view_pid(out: Path) -> int | None:
    """The pid of the demo's ``fleetmap view`` (its command line names the round's token)."""
    token = str(out.resolve() / "config" / "view-token")
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                args = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"view" in args and token.encode() in args:
                return int(d.name)
    return None


def demo_round(clients: int, duration: float, out: Path, screenshot: Path | None) -> dict[str, Any]:
    cmd = [
        sys.executable,
        "-m",
        "fleetmap.cli",
        "demo",
        "--duration",
        str(duration),
        "--out",
        str(out),
        "--keep-going",
        "--view-listen",
        "127.0.0.1:0",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    url = ""
    for line in proc.stdout:
        m = re.search(r"(http://\S+/)\s+\(view only\)", line)
        if m:
            url = m.group(1)
            break
    if not url:
        proc.wait()
        raise SystemExit("the demo printed no view address")
    ws_url = url.replace("http://", "ws://") + "ws"
    threads = [Client(ws_url) for _ in range(clients)]
    for t in threads:
        t.start()
    view_pid = _view_pid(out)
    t0, cpu0 = time.monotonic(), proc_usage(view_pid) if view_pid else None
    time.sleep(0.75 * duration)
    t1, cpu1 = time.monotonic(), proc_usage(view_pid) if view_pid else None
    if screenshot is not None:
        shoot(url, screenshot)
    proc.stdout.read()
    proc.wait()
    for t in threads:
        t.join(10.0)
    report = json.loads((out / "report.json").read_text())
    rates = [t.bytes / (t.t1 - t.t0) for t in threads if t.t1 > t.t0]
    view_cpu = round(100.0 * (cpu1.cpu_s - cpu0.cpu_s) / (t1 - t0), 1) if cpu0 and cpu1 else None
    return {
        "clients": clients,
        "view_cpu_pct_of_one_core": view_cpu,
        "merge_latency_ms_median": report["latency_ms_median"],
        "bytes_per_s_per_client": statistics.median(rates) if rates else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=30)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--screenshot", type=Path, help="also write a screenshot of the demo here")
    ap.add_argument("--skip-demo", action="store_true")
    ap.add_argument("--skip-browser", action="store_true", help="only the demo rounds")
    args = ap.parse_args(argv)
    result: dict[str, Any] = {}
    if not args.skip_browser:
        result["browser"] = browser_numbers(args.updates)
        print(json.dumps(result["browser"], indent=1), flush=True)
    if not args.skip_demo:
        rounds = []
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(args.rounds):
                for n in (0, 10):
                    shot = args.screenshot if (i == 0 and n == 0) else None
                    r = demo_round(n, args.duration, Path(tmp) / f"r{i}-{n}", shot)
                    print(json.dumps(r), flush=True)
                    rounds.append(r)
        none = [r["merge_latency_ms_median"] for r in rounds if r["clients"] == 0]
        ten = [r["merge_latency_ms_median"] for r in rounds if r["clients"] == 10]
        rates = [r["bytes_per_s_per_client"] for r in rounds if r["bytes_per_s_per_client"]]
        cpu = {
            n: [r["view_cpu_pct_of_one_core"] for r in rounds if r["clients"] == n] for n in (0, 10)
        }
        result["demo"] = {
            "rounds": rounds,
            "merge_latency_ratio_10_over_0": statistics.median(ten) / statistics.median(none),
            "bytes_per_s_per_browser_median": statistics.median(rates),
            "merge_latency_ms": {"none": none, "ten": ten},
            "view_cpu_pct": cpu,
        }
    print("\n--- summary ---")
    if "browser" in result:
        _print_browser(result["browser"])
    if "demo" in result:
        d = result["demo"]
        print(f"bytes/s to one browser over the demo: {d['bytes_per_s_per_browser_median']:.0f}")
        print(
            f"merge latency, 10 clients / none: {d['merge_latency_ratio_10_over_0']:.3f} "
            f"(medians per round: none {d['merge_latency_ms']['none']}, "
            f"ten {d['merge_latency_ms']['ten']} ms)"
        )
        print(f"the view's CPU, % of one core: {d['view_cpu_pct']}")
    return 0


def _print_browser(b: dict[str, Any]) -> None:
    print(
        f"tile change on screen: median {b['tile_latency_s']['median'] * 1000:.0f} ms, "
        f"p95 {b['tile_latency_s']['p95'] * 1000:.0f} ms (n={b['tile_latency_s']['n']}); "
        f"frame arrived in the page after {b['tile_arrival_s']['median'] * 1000:.0f} ms (median)"
    )
    for k in ("pan_fitted", "pan_2px_per_cell"):
        print(
            f"{k}: draw p95 {b[k]['draw_ms_p95']:.2f} ms (median {b[k]['draw_ms_median']:.2f}), "
            f"frame interval p95 {b[k]['frame_interval_ms_p95']:.1f} ms "
            f"(idle page, same run: {b[k]['frame_interval_ms_p95_idle_baseline']:.1f} ms)"
        )


if __name__ == "__main__":
    raise SystemExit(main())
