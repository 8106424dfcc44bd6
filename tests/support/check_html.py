"""Opens an HTML file in headless Chromium over the DevTools protocol and reports, as one JSON line,
whether it rendered: console errors, uncaught exceptions, failed loads (any network request at all:
a self-contained page makes none), the number of <svg> and <table> elements, and a screenshot.

Usage: python check_html.py PAGE.html[#FRAGMENT] SCREENSHOT.png [SCRIPT]
SCRIPT: a JavaScript expression evaluated in the page after it loaded (a promise is awaited); what it
returns is the report's "script" (a page's own behaviour, e.g. its filters, is tested through it).
Exit 0 when the page loaded (the caller judges the counts), 2 when Chromium could not be driven.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request

import websockets

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
# Without these Chromium phones home at start; this machine's network is closed (docs/setup.md).
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--remote-debugging-port=0",
]


def start(profile: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    port_file = os.path.join(profile, "DevToolsActivePort")
    deadline = time.time() + 30
    while time.time() < deadline:
        if os.path.exists(port_file):
            lines = open(port_file).read().split()
            if len(lines) >= 2:
                return proc, f"http://127.0.0.1:{lines[0]}"
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError("Chromium did not open its DevTools port")


async def check(page: str, shot: str, script: str | None) -> dict:
    profile = tempfile.mkdtemp(prefix="fomo-chromium-")
    proc, base = start(profile)
    try:
        targets = json.load(urllib.request.urlopen(f"{base}/json/list"))
        ws_url = next(t["webSocketDebuggerUrl"] for t in targets if t["type"] == "page")
        async with websockets.connect(ws_url, max_size=64 << 20) as ws:
            next_id = 0
            pending: dict[int, asyncio.Future] = {}
            report: dict = {"console_errors": [], "exceptions": [], "requests": [], "failed_loads": []}
            loaded = asyncio.get_running_loop().create_future()

            async def reader() -> None:
                async for raw in ws:
                    msg = json.loads(raw)
                    if "id" in msg and msg["id"] in pending:
                        pending.pop(msg["id"]).set_result(msg)
                        continue
                    method, params = msg.get("method"), msg.get("params", {})
                    if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                        words = (str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
                        report["console_errors"].append(" ".join(words))
                    elif method == "Runtime.exceptionThrown":
                        report["exceptions"].append(params["exceptionDetails"].get("text", ""))
                    elif method == "Log.entryAdded" and params["entry"]["level"] == "error":
                        report["console_errors"].append(params["entry"].get("text", ""))
                    elif method == "Network.requestWillBeSent":
                        url = params["request"]["url"]
                        if not url.startswith(("file://", "data:", "about:")):
                            report["requests"].append(url)
                    elif method == "Network.loadingFailed":
                        report["failed_loads"].append(params.get("errorText", ""))
                    elif method == "Page.loadEventFired" and not loaded.done():
                        loaded.set_result(True)

            async def call(method: str, **params) -> dict:
                nonlocal next_id
                next_id += 1
                fut = asyncio.get_running_loop().create_future()
                pending[next_id] = fut
                await ws.send(json.dumps({"id": next_id, "method": method, "params": params}))
                return await asyncio.wait_for(fut, 30)

            task = asyncio.create_task(reader())
            for domain in ("Page", "Runtime", "Log", "Network"):
                await call(f"{domain}.enable")
            path, _, fragment = page.partition("#")
            await call("Page.navigate", url="file://" + os.path.abspath(path) + ("#" + fragment if fragment else ""))
            await asyncio.wait_for(loaded, 30)
            await asyncio.sleep(0.3)  # late console messages
            counts = await call(
                "Runtime.evaluate",
                expression="JSON.stringify({svg: document.querySelectorAll('svg').length, "
                "table: document.querySelectorAll('table').length, title: document.title})",
                returnByValue=True,
            )
            report.update(json.loads(counts["result"]["result"]["value"]))
            if script is not None:
                done = await call("Runtime.evaluate", expression=script, awaitPromise=True, returnByValue=True)
                result = done["result"]
                if "exceptionDetails" in result:
                    report["exceptions"].append(str(result["exceptionDetails"].get("exception", {}).get("description", "")))
                report["script"] = result["result"].get("value")
            png = await call("Page.captureScreenshot", format="png", captureBeyondViewport=True)
            with open(shot, "wb") as f:
                f.write(base64.b64decode(png["result"]["data"]))
            report["screenshot_bytes"] = os.path.getsize(shot)
            task.cancel()
            return report
    finally:
        proc.kill()
        proc.wait()
        shutil.rmtree(profile, ignore_errors=True)


def main() -> int:
    try:
        report = asyncio.run(check(sys.argv[1], sys.argv[2], sys.argv[3] if len(sys.argv) > 3 else None))
    except Exception as exc:  # report why, never hang the test
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}))
        return 2
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
