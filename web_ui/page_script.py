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

The watchdog covers the case the page's own process is gone or hung. Two signs, either
of which puts a grey bar over the page:

- the websocket is closed: viser keeps the last GUI on the page and wraps it in a gate
  that blocks the pointer and dims it (``DisconnectedGate``, viser 1.1), an ancestor of the
  banner. A mutation observer puts the bar up in the same task as the gate's render
  (0.52 s after a kill -9 of the page's process, measured in the page), and takes it down
  in the render that lifts it. The script's 0.25 s timer alone was late on a busy page
  (1.7 s after the gate), and watching the banner alone was worse: a browser behind on its
  messages kept applying the dead process's queued banners, and the bar came 7 s late or
  not before the new process was back;
- the banner has not changed for ``PAGE_DEAD_S`` while the socket is open (a hung
  process): it changes at least every 0.1 s while the page is alive (it carries the
  state's time, or the data's age when stale). This sign counts only once the banner has
  changed at all: a banner that never did is not a live one (a saved or test copy).

The bar lets the pointer through (``pointer-events: none``): it reads, it never stands
between the operator and a control, the E-STOP button above all.
"""

from __future__ import annotations

import json

import viser
from viser import _messages

PAGE_DEAD_S = 1.5
"""No banner change for this long with the socket open (a hung process): the grey bar. The
script looks every 0.25 s and the banner changes every 0.1 s while alive."""

DISCONNECTED_GATE = 'div[style*="pointer-events: none"]'
"""viser's gate around the GUI while its websocket is closed, as a CSS selector: the
banner's ancestor matching it means the connection is lost."""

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
  let live = false;  // The banner has changed once: it is a live one (not a static copy).
  const check = () => {
    const b = document.getElementById("sher-banner");
    const sig = b ? b.outerHTML : null;
    const now = performance.now();
    if (sig !== seen) { live = live || seen !== null; seen = sig; last = now; }
    let bar = document.getElementById("sher-page-dead");
    const closed = b !== null && b.closest(GATE) !== null;
    const dead = closed || (live && (now - last) / 1000 > DEAD_S);
    if (dead && !bar) {
      bar = document.createElement("div");
      bar.id = "sher-page-dead";
      bar.style.cssText = "position:fixed;top:0;left:0;right:0;z-index:100000;" +
        "background:rgba(90,90,90,0.93);color:white;font:700 18px sans-serif;" +
        "padding:10px 16px;text-align:center;pointer-events:none";
      document.body.appendChild(bar);
    }
    if (dead) {
      bar.dataset.cause = closed ? "closed" : "stale";
      const text = (closed ? "PAGE DISCONNECTED — the connection to the page's " +
        "process is lost" : "PAGE DISCONNECTED — no update for " +
        ((now - last) / 1000).toFixed(0) + " s") +
        ": what is shown is not live; the page comes back by itself when its process does";
      if (bar.textContent !== text) bar.textContent = text;
    } else if (bar) {
      bar.remove();
    }
  };
  setInterval(check, 250);
  // viser gates the GUI in the render that follows its socket's close: the bar comes in the
  // same task (a busy page runs its timers late: 1.7 s after the gate, measured), and goes
  // in the render that lifts the gate.
  new MutationObserver(() => {
    const b = document.getElementById("sher-banner");
    const gated = b !== null && b.closest(GATE) !== null;
    const bar = document.getElementById("sher-page-dead");
    // Only a change of the gate: the bar's own writes end here (no loop of mutations).
    if (gated !== (bar !== null && bar.dataset.cause === "closed")) check();
  }).observe(document.body, {subtree: true, childList: true, attributes: true,
                             attributeFilter: ["style"]});
})();
""".replace("DEAD_S", str(PAGE_DEAD_S)).replace("GATE", json.dumps(DISCONNECTED_GATE))


def install(client: viser.ClientHandle) -> None:
    """Run the script in one browser (it guards itself against running twice)."""
    # viser's own way to run a script in a browser (how it loads Plotly); no public wrapper.
    client.gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=SCRIPT))
