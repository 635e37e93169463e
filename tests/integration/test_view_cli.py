"""``fleetmap view`` as a user starts it: a process that connects to the fleet's router,
prints the view-only and the steering address, serves the page, and exits cleanly on
SIGTERM; bad arguments are named."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

import zenoh

from fleetmap.devtools.loopback import free_port


def test_the_view_prints_its_addresses_serves_the_page_and_stops_on_sigterm(
    router: zenoh.Session, router_endpoint: str, tmp_path: Path
) -> None:
    token = tmp_path / "token"
    token.write_text("0123456789abcdef-token\n")
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fleetmap.cli",
            "view",
            "--listen",
            f"127.0.0.1:{port}",
            "--connect",
            router_endpoint,
            "--token-file",
            str(token),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        first, second = proc.stdout.readline(), proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/  (view only)" in first
        assert f"http://127.0.0.1:{port}/?token=0123456789abcdef-token  (steering)" in second
        url = re.search(r"http://\S+", first)
        assert url is not None
        with urllib.request.urlopen(url.group(0), timeout=5) as r:
            assert b'<canvas id="map"' in r.read()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        for f in (proc.stdout, proc.stderr):
            if f is not None:
                f.close()


def test_bad_arguments_are_named(tmp_path: Path) -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "fleetmap.cli", "view", *args],
            capture_output=True,
            text=True,
            timeout=30,
        )

    r = run("--listen", "nowhere")
    assert r.returncode == 2 and "--listen 'nowhere'" in r.stderr
    r = run("--token-file", str(tmp_path / "none"))
    assert r.returncode == 2 and "--token-file" in r.stderr
    r = run("--connect", f"tcp/127.0.0.1:{free_port()}", "--listen", "127.0.0.1:0")
    assert r.returncode == 1 and "cannot reach the fleet" in r.stderr
