"""Does serving the page to remote viewers slow the control loop? And how fast does the page update?

Runs the control loop (``RealtimeDriver``) in this process and the web UI as ``python -m server``
does (its own process, ``web_ui.process``), streams a gizmo-like
goal (a 1.5 mm circle at 20 Hz, as a drag would) so the scene keeps moving, then:

1. For 0, 1 and 3 viewers: viewers are websocket clients in a separate process that speak
   viser's protocol (subprotocol ``viser-v<version>``, zstd + msgpack frames with raw binary
   buffers) and decode every message as a browser would, minus the drawing; real viewers sit
   on other machines, so their decoding must not share this process's interpreter (and runs
   at nice 10, taking only the CPU time the server leaves). The loop's
   tick p99 (median of its once-a-second snapshot stats, each over its last 2000 ticks) and
   deadline misses (the driver's counters) are measured at each count; counts alternate over
   ``--repeat`` rounds and the median round is reported.
2. One real headless Chromium opens the page; every websocket frame it receives is decoded
   and the scene frames it carries (the tip's position updates, one per UI frame that moves
   the robot) are counted per second: ``ui_hz``. The raw viewers report the same count.

The last line printed is
``{"tick_ms_p99": {"0": …, "1": …, "3": …}, "missed_pct": {"0": …, "1": …, "3": …}, "ui_hz": …}``.

    python bench/ui_load.py [--seconds 5] [--repeat 3] [--loop-hz 1000] [--ui-hz 30]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import viser
import zstandard
from viser import _messages

from web_ui.browser import CHROMIUM, CHROMIUM_ARGS

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SCENE_PROBE = ("SetPositionMessage", "/tip")
"""The tip's position: every UI frame that moves the robot carries exactly one (a frame that
reaches a viewer late is coalesced with the next, and counts once)."""


def scene_updates(messages: list[dict[str, Any]]) -> int:
    """How many scene frames a websocket frame delivers."""
    return sum(1 for m in messages if (m["type"], m.get("name")) == SCENE_PROBE)


# --- the viewer side: viser's wire format ------------------------------------------------------
def _resolve(obj: Any, buffers: list[memoryview]) -> Any:
    """Replace binary placeholders with numpy views, as the page's decoder does."""
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            return np.frombuffer(buffers[obj["__binary_index"]], dtype=np.dtype(obj["dtype"]))
        return {k: _resolve(v, buffers) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_resolve(v, buffers) for v in obj]
    return obj


def decode_frame(frame: bytes, zstd: zstandard.ZstdDecompressor) -> list[dict[str, Any]]:
    """One server→client websocket frame → its messages.

    Layout: u64 msgpack size, u64 compressed size, zstd(msgpack), then the binary buffers,
    each 8-byte aligned from the start of the frame.
    """
    inner_size = int.from_bytes(frame[0:8], "little")
    compressed_size = int.from_bytes(frame[8:16], "little")
    inner = zstd.decompress(frame[16 : 16 + compressed_size], max_output_size=inner_size)
    payload = msgspec.msgpack.decode(inner)
    view = memoryview(frame)
    offset = 16 + compressed_size
    buffers = []
    for n in payload["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8
        buffers.append(view[offset : offset + n])
        offset += n
    return [_resolve(m, buffers) for m in payload["messages"]]


def _camera_message() -> bytes:
    """What a page sends first: its camera (the server registers a client on it)."""
    message = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(40.0, 30.0, 20.0),
        fov=1.3,
        near=0.2,
        far=5000.0,
        image_height=720,
        image_width=1280,
        look_at=(0.0, 0.0, -4.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(message.as_serializable_dict())


async def _viewer(url: str, warmup_s: float, seconds: float) -> dict[str, float]:
    from websockets.asyncio.client import connect
    from websockets.typing import Subprotocol

    zstd = zstandard.ZstdDecompressor()
    frames = scene_frames = messages = 0
    size = 0
    async with connect(
        url,
        subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
        max_size=None,
        compression=None,
    ) as ws:
        await ws.send(_camera_message())
        t_start = time.perf_counter() + warmup_s
        t_end = t_start + seconds
        while (now := time.perf_counter()) < t_end:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=t_end - now)
            except TimeoutError:
                break
            assert isinstance(frame, bytes)
            decoded = decode_frame(frame, zstd)
            if time.perf_counter() < t_start:
                continue
            frames += 1
            messages += len(decoded)
            size += len(frame)
            scene_frames += scene_updates(decoded)
    return {
        "frames_hz": frames / seconds,
        "scene_hz": scene_frames / seconds,
        "messages_hz": messages / seconds,
        "kB_s": size / seconds / 1e3,
    }


VIEWER_NICE = 10
"""The viewers stand in for other machines: on this one they take only the CPU time the
server leaves (they still decode every message as fast as it arrives)."""


def run_viewers(url: str, n: int, warmup_s: float, seconds: float) -> None:
    """Child process: n viewers in one event loop; prints one JSON line of their stats."""
    os.nice(VIEWER_NICE)

    async def main() -> list[dict[str, float]]:
        return list(await asyncio.gather(*(_viewer(url, warmup_s, seconds) for _ in range(n))))

    print(json.dumps(asyncio.run(main())), flush=True)


# --- the server side ---------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class GoalStream:
    """Drags the goal around a 1.5 mm circle at 20 Hz (the browser's gizmo message rate).

    At 4.7 mm/s, near the goal shaper's 5 mm/s cap, the tool moves on nearly every tick: a
    slower drag moves the robot in bursts, and UI frames without motion send no scene update.
    """

    def __init__(self, loop: Any, center_mm: np.ndarray):
        self._loop = loop
        self._center = center_mm
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> GoalStream:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.wait(0.05):
            a = 2 * math.pi * 0.5 * (time.monotonic() - t0)
            p = self._center + 1.5 * np.array([math.cos(a), math.sin(a), 0.0])
            self._loop.commands.set_goal(p.tolist())


def measure_loop(loop: Any, driver: Any, seconds: float) -> dict[str, float]:
    """Tick p99 (median of per-second snapshot stats) and misses over ``seconds``."""
    ticks0, misses0, t0 = driver.ticks, driver.misses, time.perf_counter()
    samples = []
    while time.perf_counter() - t0 < seconds:
        time.sleep(1.0)
        samples.append(loop.snapshot.tick_ms_p99)
    ticks, misses = driver.ticks - ticks0, driver.misses - misses0
    return {
        "tick_ms_p99": statistics.median(samples),
        "missed_pct": 100.0 * misses / max(ticks, 1),
        "rate_hz": ticks / (time.perf_counter() - t0),
        "safety": loop.snapshot.safety.state.name,
    }


def _timing(warmup_s: float, seconds: float) -> list[str]:
    return ["--warmup", str(warmup_s), "--seconds", str(seconds)]


def measure_viewers(
    loop: Any, driver: Any, url: str, n: int, warmup_s: float, seconds: float
) -> dict[str, Any]:
    child = None
    if n:
        child = subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--viewers",
                str(n),
                "--url",
                url,
                *_timing(warmup_s, seconds),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
    time.sleep(warmup_s)
    result: dict[str, Any] = measure_loop(loop, driver, seconds)
    if child is not None:
        out, _ = child.communicate(timeout=warmup_s + seconds + 60)
        result["viewers"] = json.loads(out.strip().splitlines()[-1])
    return result


def measure_browser(loop: Any, driver: Any, http_url: str, warmup_s: float, seconds: float):
    """ui_hz: frames with scene updates per second, as received by a real Chromium page."""
    from playwright.sync_api import sync_playwright

    zstd = zstandard.ZstdDecompressor()
    arrivals: list[tuple[float, int]] = []

    def on_frame(payload: str | bytes) -> None:
        if isinstance(payload, bytes):
            decoded = decode_frame(payload, zstd)
            arrivals.append((time.perf_counter(), scene_updates(decoded)))

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.on("websocket", lambda ws: ws.on("framereceived", on_frame))
        page.goto(http_url)
        page.locator("#sher-banner").wait_for(timeout=120_000)
        page.wait_for_timeout(warmup_s * 1e3)
        t0 = time.perf_counter()
        ticks0, misses0 = driver.ticks, driver.misses
        page.wait_for_timeout(seconds * 1e3)  # Playwright delivers frame events meanwhile.
        t1 = time.perf_counter()
        browser.close()
    scene = sum(n for t, n in arrivals if t0 <= t < t1)
    ticks = max(driver.ticks - ticks0, 1)
    return {
        "ui_hz": scene / (t1 - t0),
        "frames_hz": sum(1 for t, _ in arrivals if t0 <= t < t1) / (t1 - t0),
        "tick_ms_p99_with_browser": loop.snapshot.tick_ms_p99,
        "missed_pct_with_browser": 100.0 * (driver.misses - misses0) / ticks,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="measurement window per phase")
    ap.add_argument("--warmup", type=float, default=2.0, help="settling time before each window")
    ap.add_argument("--repeat", type=int, default=3, help="rounds over the viewer counts")
    ap.add_argument("--counts", default="0,1,3", help="viewer counts")
    ap.add_argument("--loop-hz", type=float, help="control rate (default: the configured one)")
    ap.add_argument("--ui-hz", type=float, help="UI update rate (default: the configured one)")
    ap.add_argument("--no-browser", action="store_true", help="skip the Chromium phase")
    ap.add_argument("--viewers", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--url", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.viewers is not None:
        run_viewers(args.url, args.viewers, args.warmup, args.seconds)
        return 0

    from server.config import ServerConfig, UiConfig, merge
    from server.loop import ControlLoop, RealtimeDriver
    from web_ui.process import start_ui_process

    overrides: dict[str, Any] = {}
    if args.loop_hz:
        overrides["loop"] = {"rate_hz": args.loop_hz}
    config = merge(ServerConfig(), overrides)
    ui_config = merge(
        config.ui, {"port": _free_port(), **({"rate_hz": args.ui_hz} if args.ui_hz else {})}
    )
    assert isinstance(ui_config, UiConfig)
    loop = ControlLoop(config)
    driver = RealtimeDriver(loop).start()
    ui = start_ui_process(loop, ui_config)
    ws_url = f"ws://127.0.0.1:{ui.port}"
    home_mm = loop.snapshot.tip_p_eye * 1e3
    goals = GoalStream(loop, home_mm + np.array([0.0, 0.0, -5.0])).start()
    print(
        f"loop {config.loop.rate_hz:g} Hz, UI {ui_config.rate_hz:g} Hz, {os.cpu_count()} CPUs,"
        f" load {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    time.sleep(args.warmup)
    counts = [int(c) for c in args.counts.split(",")]
    rounds: dict[int, list[dict[str, Any]]] = {n: [] for n in counts}
    try:
        for r in range(args.repeat):
            for n in counts:
                result = measure_viewers(loop, driver, ws_url, n, args.warmup, args.seconds)
                rounds[n].append(result)
                viewers = result.get("viewers", [])
                print(
                    f"round {r} viewers {n}: tick p99 {result['tick_ms_p99']:.3f} ms,"
                    f" missed {result['missed_pct']:.1f} %, {result['rate_hz']:.0f} Hz,"
                    f" {result['safety']};"
                    + "".join(
                        f" viewer scene {v['scene_hz']:.1f} Hz ({v['kB_s']:.0f} kB/s)"
                        for v in viewers
                    ),
                    flush=True,
                )
        browser: dict[str, Any] = {"ui_hz": None}
        if not args.no_browser and os.path.exists(CHROMIUM):
            browser = measure_browser(loop, driver, ui.url, args.warmup + 3.0, args.seconds)
            print(
                f"chromium: scene updates {browser['ui_hz']:.1f} Hz"
                f" ({browser['frames_hz']:.1f} frames/s); loop meanwhile: tick p99"
                f" {browser['tick_ms_p99_with_browser']:.2f} ms,"
                f" missed {browser['missed_pct_with_browser']:.1f} %",
                flush=True,
            )
        print(f"UI process: {ui.stats()}", flush=True)
    finally:
        goals.stop()
        ui.close()
        driver.stop()

    def median_round(n: int, key: str) -> float:
        return round(statistics.median(r[key] for r in rounds[n]), 4)

    summary = {
        "tick_ms_p99": {str(n): median_round(n, "tick_ms_p99") for n in counts},
        "missed_pct": {str(n): median_round(n, "missed_pct") for n in counts},
        "ui_hz": None if browser["ui_hz"] is None else round(browser["ui_hz"], 2),
    }
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
