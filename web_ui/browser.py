"""Debian's Chromium, headless, as the browser tests and the UI benchmark launch it.

Never a downloaded browser: Playwright is given this executable. SwiftShader renders WebGL
without a GPU (the page shows a "software WebGL" notice).
"""

from __future__ import annotations

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
]
