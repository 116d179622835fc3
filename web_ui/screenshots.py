"""The console's screenshots at a laptop's and a desktop's size, taken from a live stack.

Starts ``python -m server`` (no page of its own), the page's process as a Zenoh client of
it, and Debian's headless Chromium at each size (1280×720 and 1600×1000 by default). Then,
for each size:

1. ``engaged``: omni mode, a real simulated Omni bridge (``--motion circle``; its automatic
   clutch engages), the input chip ENGAGED;
2. ``tip``: the same, through the Tip close-up camera;
3. ``lost``: kill -9 of the bridge, the chip OMNI LOST and the banner WARN (input_lost);
4. ``alarms``: the banner's "+N more" or the "Alarms and events" fold opened, with the
   lost Omni's alarm and the events that led to it.

Each shot is checked before it is written: the state it shows must be on the page (the
chip's and the banner's ``data-`` attributes), else the script stops and says which.

Run: ``python -m web_ui.screenshots [--out artifacts/screens]``. The files are
``<size>_<shot>.png``.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from server.client import SherClient
from server.config import UiConfig
from server.pytest_plugin import free_port, start_server
from web_ui.browser import CHROMIUM, CHROMIUM_ARGS
from web_ui.process import UiProcess

SIZES = ((1280, 720), (1600, 1000))
"""A laptop's and a desktop's viewport, px."""


class ShotError(RuntimeError):
    """The page did not reach the state a shot is of."""


def _open(browser: Any, url: str, size: tuple[int, int]) -> Any:
    page = browser.new_context(viewport={"width": size[0], "height": size[1]}).new_page()
    page.set_default_timeout(60_000)
    page.goto(url)
    page.locator("#sher-banner").wait_for()
    # Enabled once this page holds control.
    page.get_by_role("button", name="Send goal", disabled=False).wait_for(timeout=30_000)
    notice = page.locator("#webgl-software-rendering .mantine-Notification-closeButton")
    if notice.count():  # The software-WebGL notice would cover the scene.
        notice.dispatch_event("click")
    return page


def _bridge(endpoint: str) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", "haptics_bridge", "--connect", endpoint, "--device", "sim"]
    argv += ["--motion", "circle", "--duration", "600", "--wait-server", "10"]
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _shoot(page: Any, out: Path, name: str) -> Path:
    time.sleep(0.8)  # A few frames after the state arrived: the scene and the plots drawn.
    path = out / name
    page.screenshot(path=str(path))
    print(f"{path}: {page.locator('#sher-banner').inner_text().splitlines()[0]}")
    return path


def take(out: Path, sizes: tuple[tuple[int, int], ...] = SIZES) -> list[Path]:
    """Every shot at every size, into ``out``; returns the files written."""
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    with tempfile.TemporaryDirectory() as tmp:
        server = start_server(Path(tmp))
        ui = UiProcess(UiConfig(port=free_port()), connect=server.endpoint)
        try:
            ui.wait_ready()
            with sync_playwright() as pw, server.client() as sher:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                for size in sizes:
                    written += _take_one(browser, ui.url, sher, server.endpoint, size, out)
                browser.close()
        finally:
            ui.close()
            server.stop()
    return written


def _take_one(
    browser: Any, url: str, sher: SherClient, endpoint: str, size: tuple[int, int], out: Path
) -> list[Path]:
    tag = f"{size[0]}x{size[1]}"
    sher.reset()
    sher.mode("omni")
    page = _open(browser, url, size)
    bridge = _bridge(endpoint)
    shots: list[Path] = []
    try:
        page.locator('#sher-input-chip[data-input="ENGAGED"]').wait_for(timeout=60_000)
        time.sleep(2.0)  # The circle under way: a trail and moving plots.
        shots.append(_shoot(page, out, f"{tag}_engaged.png"))
        page.get_by_role("button", name="Tip", exact=True).click()
        shots.append(_shoot(page, out, f"{tag}_tip.png"))
        page.get_by_role("button", name="Eye", exact=True).click()
        bridge.send_signal(signal.SIGKILL)
        bridge.wait(timeout=10)
        page.locator('#sher-input-chip[data-input="LOST"]').wait_for(timeout=10_000)
        page.locator('#sher-banner[data-state="WARN"]').wait_for(timeout=10_000)
        shots.append(_shoot(page, out, f"{tag}_lost.png"))
        alarms = page.locator("#sher-alarms")
        more = page.locator("#sher-more")
        if more.count():
            more.click()  # The page's script opens the fold and scrolls to the list.
        elif not alarms.is_visible():  # A click on the fold's title toggles it: only if shut.
            page.get_by_text("Alarms and events", exact=True).first.click()
        alarms.wait_for(state="visible", timeout=10_000)
        alarms.scroll_into_view_if_needed()
        if "Omni" not in alarms.inner_text():
            raise ShotError("the alarm list does not show the lost Omni")
        shots.append(_shoot(page, out, f"{tag}_alarms.png"))
    finally:
        if bridge.poll() is None:
            bridge.kill()
            bridge.wait(timeout=10)
        page.context.close()
        sher.mode("hold")
    return shots


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m web_ui.screenshots", description=__doc__)
    p.add_argument("--out", type=Path, default=Path("artifacts/screens"))
    args = p.parse_args(argv)
    from playwright.sync_api import TimeoutError as PageTimeout

    try:
        take(args.out)
    except (ShotError, PageTimeout) as e:
        print(f"screenshots: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
