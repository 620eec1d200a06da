"""A headless Chromium driven over the DevTools protocol: a page's screenshot after it has had
time to load (rerun's web viewer compiles its wasm and draws with WebGL on SwiftShader)."""

from __future__ import annotations

import asyncio
import base64
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(url: str, wait: float, size=(1280, 800)) -> bytes:
    """PNG bytes of ``url`` after ``wait`` seconds, in a fresh headless Chromium."""
    import websockets

    port = free_port()
    profile = tempfile.mkdtemp(prefix="dexman-chromium-")
    proc = subprocess.Popen(
        [chromium(), "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", f"--user-data-dir={profile}",
         f"--window-size={size[0]},{size[1]}", f"--remote-debugging-port={port}",
         "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        tabs = None
        for _ in range(100):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json") as r:
                    tabs = json.load(r)
                break
            except OSError:
                time.sleep(0.2)
        if tabs is None:
            raise RuntimeError("chromium's DevTools endpoint did not come up")
        ws_url = next(t["webSocketDebuggerUrl"] for t in tabs if t["type"] == "page")

        async def run() -> bytes:
            async with websockets.connect(ws_url, max_size=2**28) as ws:
                ids = iter(range(1, 1_000_000))

                async def call(method, **params):
                    i = next(ids)
                    await ws.send(json.dumps({"id": i, "method": method, "params": params}))
                    while True:
                        msg = json.loads(await ws.recv())
                        if msg.get("id") == i:
                            return msg

                await call("Page.enable")
                await call("Page.navigate", url=url)
                end = time.monotonic() + wait
                while time.monotonic() < end:  # drain events while the page loads
                    try:
                        await asyncio.wait_for(ws.recv(), 1.0)
                    except TimeoutError:
                        pass
                shot = await call("Page.captureScreenshot", format="png")
                return base64.b64decode(shot["result"]["data"])

        return asyncio.run(run())
    finally:
        proc.kill()
        proc.wait()
        shutil.rmtree(profile, ignore_errors=True)
