"""A screenshot of a Rerun recording in Rerun's web viewer, taken by headless Chromium with
software WebGL (SwiftShader) over the DevTools protocol: the README's images of recordings.

    .venv/bin/python scripts/screenshot_recording.py <recording.rrd> <out.png> [--size 1600x900] [--wait 45]

Needs Debian's ``chromium`` (``apt-get install chromium``). The viewer is served from this
environment's ``rerun --serve-web`` on free local ports; ``--wait`` seconds of real time let the
viewer load its wasm bundle, stream the recording and draw the scene before the capture.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

import websocket  # websocket-client, pinned in environment.txt


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, seconds: float = 60) -> str:
    end = time.time() + seconds
    while time.time() < end:
        try:
            return urllib.request.urlopen(url, timeout=2).read().decode()
        except OSError:
            time.sleep(0.5)
    raise SystemExit(f"{url} did not answer within {seconds} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--size", default="1600x900")
    ap.add_argument("--wait", type=float, default=45.0)
    args = ap.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("chromium not found: apt-get install chromium")
    width, height = (int(v) for v in args.size.split("x"))
    web, grpc, debug = free_port(), free_port(), free_port()
    rerun = Path(sys.executable).with_name("rerun")
    server = subprocess.Popen([str(rerun), "--serve-web", "--web-viewer-port", str(web), "--port", str(grpc), str(args.rrd.resolve())],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"},
                              start_new_session=True)  # its own process group: the rerun wrapper starts the viewer binary as a child
    profile = tempfile.mkdtemp(prefix="rvla-chromium-")
    browser = None
    try:
        wait_http(f"http://127.0.0.1:{web}/")
        viewer = f"http://127.0.0.1:{web}/?url=" + urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        browser = subprocess.Popen([chromium, "--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                                    "--hide-scrollbars", f"--window-size={width},{height}", f"--remote-debugging-port={debug}", f"--user-data-dir={profile}", viewer],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        pages = [p for p in json.loads(wait_http(f"http://127.0.0.1:{debug}/json")) if p.get("type") == "page"]
        ws = websocket.create_connection(pages[0]["webSocketDebuggerUrl"], timeout=120)
        time.sleep(args.wait)
        ws.send(json.dumps({"id": 1, "method": "Page.captureScreenshot", "params": {"format": "png"}}))
        while True:
            reply = json.loads(ws.recv())
            if reply.get("id") == 1:
                break
        args.out.write_bytes(base64.b64decode(reply["result"]["data"]))
        print(args.out)
    finally:
        for proc in (browser, server):
            if proc is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)  # the whole group, children included
                proc.wait(timeout=30)
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    main()
