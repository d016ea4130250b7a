"""Render the demo's Rerun dashboard to a PNG without a display (for the README).

    shm demo --rrd demo.rrd && python docs/render_dashboard.py demo.rrd docs/monitor-demo.png

Needs a Vulkan driver (Debian: ``apt-get install mesa-vulkan-drivers``). A headless viewer on
127.0.0.1 opens the file; the screenshot is taken once it has loaded (``--screenshot-to`` alone
can fire before a recording of many chunks has loaded).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path


def main(rrd: str, png: str, size: str = "1600x1000", settle: float = 6.0) -> int:
    from rerun.experimental import ViewerClient

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    viewer = subprocess.Popen(["rerun", "--headless", "--renderer", "vulkan", "--window-size",
                               size, "--bind", "127.0.0.1", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        deadline = time.monotonic() + 30
        while True:
            try:
                client = ViewerClient.connect(url)
                client.open(str(Path(rrd).resolve()))
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        time.sleep(settle)
        client.save_screenshot(str(Path(png).resolve()))
    finally:
        viewer.terminate()
        viewer.wait(10)
    print(f"wrote {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(*sys.argv[1:3]))
