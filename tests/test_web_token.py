"""The page off loopback: a per-run token in the printed URL; without it a browser is
view-only (the real page process, in headless Chromium, against a live loop).

The page binds every interface (``--host 0.0.0.0``, which is not loopback, so it needs the
token) on a free port; the browsers reach it at 127.0.0.1.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.app.bus import ZenohBus
from server.config import UiConfig, ZenohConfig
from server.loop import RealtimeDriver
from server.safety import SafetyState
from tests.test_web_ui import PAGE_TIMEOUT_MS, VIEWPORT, free_port, make_loop, wait_for
from web_ui.process import UiProcess
from web_ui.session import Session
from web_ui.token import TOKEN_PATH, needs_token, page_url

pytestmark = pytest.mark.process


def test_which_hosts_need_a_token() -> None:
    assert not needs_token("127.0.0.1") and not needs_token("::1")
    assert not needs_token("localhost") and not needs_token("127.0.0.2")
    assert needs_token("0.0.0.0") and needs_token("10.0.0.5") and needs_token("lab-pc")
    url = page_url("10.0.0.5", 8080, "abc")
    assert url == f"http://10.0.0.5:8080/?websocket=ws://10.0.0.5:8080{TOKEN_PATH}abc"


def test_session_without_the_token_is_view_only() -> None:
    sent: list[str] = []

    class Commands:
        def call(self, name: str, args: Any = None) -> Any:
            sent.append(name)
            from server.app.command_service import Ticket

            return Ticket({"ok": True})

    s = Session(Commands(), token_required=True)
    s.join(1, token_ok=False)
    assert s.operator is None and not s.take(1)["ok"]
    assert not s.submit(1, "estop").result(0)["ok"] and sent == []
    s.join(2, token_ok=True)
    assert s.operator == 2 and s.submit(2, "goal", {"p_eye_mm": [0, 0, -5]}).result(0)["ok"]


@pytest.fixture(scope="module")
def page_off_loopback(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, str]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    loop = make_loop()
    bus = ZenohBus(loop, ZenohConfig(listen=(endpoint,))).start()
    driver = RealtimeDriver(loop).start()
    log = tmp_path_factory.mktemp("token") / "ui.out"
    with log.open("wb") as out:
        ui = UiProcess(
            UiConfig(host="0.0.0.0", port=free_port()), connect=endpoint, stdout=out.fileno()
        )
    try:
        line = wait_for(
            lambda: next((x for x in log.read_text().splitlines() if "web UI" in x), None),
            90.0,
            "the page's URL line",
        )
        yield loop, line
    finally:
        ui.close()
        driver.stop()
        bus.close()


def _open(browser: Any, url: str) -> Any:
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.set_default_timeout(PAGE_TIMEOUT_MS)
    page.goto(url)
    page.locator("#sher-banner").wait_for()
    page.get_by_role("button", name="Send goal").wait_for()
    return page


def test_without_the_token_the_page_is_view_only(
    browser: Any, page_off_loopback: tuple[Any, str]
) -> None:
    loop, line = page_off_loopback
    match = re.search(r"(http://\S+?):(\d+)/\?websocket=ws://\S+?:\d+(/sher-token/\S+)", line)
    assert match, f"no token URL in {line!r}"
    port, path = match.group(2), match.group(3)
    plain = f"http://127.0.0.1:{port}"
    stranger = _open(browser, plain)
    stranger.get_by_text("View only", exact=False).first.wait_for()
    for name in ("Send goal", "Take control", "Reset"):
        assert stranger.get_by_role("button", name=name).is_disabled(), name
    wrong = _open(browser, f"{plain}/?websocket=ws://127.0.0.1:{port}/sher-token/guess")
    wrong.get_by_text("View only", exact=False).first.wait_for()
    # Each open page costs Chromium's one software-WebGL (SwiftShader) thread a frame at 60 Hz:
    # with three open, the third page's first frame took 30-45 s on this 2-core machine.
    wrong.context.close()
    # The stranger's E-STOP (any button, forced) and goal do nothing.
    before = loop.snapshot.requested_p_eye.copy()
    stranger.get_by_role("button", name=re.compile("E-STOP")).click()
    stranger.get_by_role("button", name="Send goal").click(force=True)
    time.sleep(1.0)
    assert loop.snapshot.safety.state != SafetyState.ESTOP
    assert (loop.snapshot.requested_p_eye == before).all()
    stranger.context.close()
    # With the printed token, the browser gets control.
    owner = _open(browser, f"{plain}/?websocket=ws://127.0.0.1:{port}{path}")
    owner.get_by_text("Operator", exact=False).first.wait_for()
    assert not owner.get_by_role("button", name="Send goal").is_disabled()
    owner.get_by_role("button", name=re.compile("E-STOP")).click()
    wait_for(lambda: loop.snapshot.safety.state == SafetyState.ESTOP, 10.0, "the owner's E-STOP")
    owner.get_by_role("button", name="Reset").click()
    wait_for(lambda: loop.snapshot.safety.state < SafetyState.HALT, 10.0, "reset")
    owner.context.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    from web_ui.browser import CHROMIUM, CHROMIUM_ARGS

    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: apt-get install -y chromium (.ci/run does)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()
