"""A little JavaScript each browser runs: E-STOP from any focus, a dead-page watchdog, and the
banner's "+N more" opening the alarm list.

viser's hotkeys (``gui.add_command(hotkey=...)``) go through Mantine's ``useHotkeys``,
which ignores key presses whose target is an ``INPUT``, ``TEXTAREA`` or ``SELECT`` (its
default ``tagsToIgnore``; viser 1.1 exposes no option to change it). So with the focus in a
number field, where it is right after typing a goal, Esc would do nothing. viser can run a
script in the browser (``RunJavascriptMessage``, what it uses to load Plotly); this one
listens for Esc in the capture phase and, when the target is an editable field, re-sends it
to the document, where viser's hotkey handler turns it into the E-STOP command. Esc with
the focus anywhere else reaches viser's handler directly, so it is never sent twice. Esc in
a dropdown that is open closes the dropdown and is not forwarded: a second Esc stops.

The watchdog covers the case the page's own process is gone (the websocket closed): the
banner changes at least every 0.1 s while the page is alive (it carries the state's time,
or the data's age when stale), so no change for ``PAGE_DEAD_S`` puts a grey bar over the
page saying so.
"""

from __future__ import annotations

import viser
from viser import _messages

PAGE_DEAD_S = 1.5
"""No banner change for this long: the grey bar. The script looks every 0.25 s and the
banner changes every 0.1 s while alive, so the bar is up within 2 s of the process's end
(at 2.0 it took 2.8 s)."""

ESTOP_KEY = "escape"
"""The E-STOP command's hotkey (viser's name for it)."""

SCRIPT = """
(() => {
  if (window.__sherPage) return;
  window.__sherPage = true;
  window.addEventListener("keydown", (e) => {
    if (e.key !== "Escape" || !e.isTrusted) return;
    const t = e.target;
    const editable = t instanceof HTMLElement &&
      (t.isContentEditable || ["INPUT", "TEXTAREA", "SELECT"].includes(t.tagName));
    if (!editable) return;
    // An open dropdown (Mantine's combobox input says aria-expanded): Esc closes it, as
    // everywhere else; only a second Esc, with nothing open, stops the robot.
    if (t.getAttribute("aria-expanded") === "true") return;
    window.__sherEscForwarded = (window.__sherEscForwarded || 0) + 1;
    document.documentElement.dispatchEvent(
      new KeyboardEvent("keydown", {key: "Escape", code: "Escape", bubbles: true}));
  }, true);
  // The banner's "+N more": open the "Alarms and events" fold (viser folds are opened by
  // a click on their title) and bring the list into view.
  document.addEventListener("click", (e) => {
    if (!(e.target instanceof Element) || !e.target.closest("#sher-more")) return;
    const list = () => document.getElementById("sher-alarms");
    if (!list() || list().offsetParent === null) {
      const title = [...document.querySelectorAll("*")].find((el) =>
        el.childElementCount === 0 && el.textContent.trim() === "Alarms and events");
      if (title) title.click();
    }
    let tries = 0;
    const show = () => {
      const l = list();
      if (l && l.offsetParent !== null) l.scrollIntoView({block: "nearest"});
      else if (++tries < 20) setTimeout(show, 50);
    };
    show();
  }, true);
  let last = performance.now();
  let seen = null;
  setInterval(() => {
    const b = document.getElementById("sher-banner");
    const sig = b ? b.outerHTML : null;
    const now = performance.now();
    if (sig !== seen) { seen = sig; last = now; }
    let bar = document.getElementById("sher-page-dead");
    const dead = (now - last) / 1000 > DEAD_S;
    if (dead && !bar) {
      bar = document.createElement("div");
      bar.id = "sher-page-dead";
      bar.style.cssText = "position:fixed;top:0;left:0;right:0;z-index:100000;" +
        "background:rgba(90,90,90,0.93);color:white;font:700 18px sans-serif;" +
        "padding:10px 16px;text-align:center";
      document.body.appendChild(bar);
    }
    if (dead) {
      bar.textContent = "PAGE DISCONNECTED — no update for " +
        ((now - last) / 1000).toFixed(0) + " s: the page's process is gone; reload when it is back";
    } else if (bar) {
      bar.remove();
    }
  }, 250);
})();
""".replace("DEAD_S", str(PAGE_DEAD_S))


def install(client: viser.ClientHandle) -> None:
    """Run the script in one browser (it guards itself against running twice)."""
    # viser's own way to run a script in a browser (how it loads Plotly); no public wrapper.
    client.gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=SCRIPT))
