"""#32 item 4: the README's goal after each eye motion, as a user types it (``sherctl``).

For each motion the page offers, against a fresh real ``python -m server``: ``reset``,
``goal 0 0 -3 --wait``, ``eye-motion M``, ``goal 0 2 -6 --wait``. Prints one JSON line per
motion: the last command's exit code and stderr, and the worst tip-force estimate error
seen meanwhile (estimate and truth of both forces at that moment).

On 26627fc..716e626 (and on 577a492) oscillation, saccade and scripted HALT on
``tip_force``: the estimator reads the sclera's force as the tip's (e.g. tip 29.6 mN
estimated, 0 true; sclera 1.1 estimated, 33.2 true), while the tip is shallow and the eye
starts to move under the registered RCM. Drift passes.

    .venv/bin/python bench/goal_after_eye_motion.py [MOTION ...]
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from server.protocol.commands import EYE_MOTIONS
from server.pytest_plugin import SherServer, start_server


def _ctl(server: SherServer, *args: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "server.client", "--connect", server.endpoint, *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=180)


def run(motion: str) -> dict[str, Any]:
    server = start_server(Path(tempfile.mkdtemp()), args=["--set", "loop.rate_hz=500"])
    worst: dict[str, Any] = {"err_mN": 0.0}
    stop = threading.Event()

    def watch() -> None:
        with server.client() as c:
            while not stop.is_set():
                s = c.state
                f = s.forces
                if f.tip_mN is not None and abs(f.tip_mN - f.true_tip_mN) > worst["err_mN"]:
                    worst.update(
                        err_mN=abs(f.tip_mN - f.true_tip_mN),
                        t=s.t,
                        safety=s.safety.state,
                        tip_mN=f.tip_mN,
                        true_tip_mN=f.true_tip_mN,
                        sclera_mN=f.sclera_mN,
                        true_sclera_mN=f.true_sclera_mN,
                    )
                time.sleep(0.005)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        time.sleep(1.0)
        for args in (("reset",), ("goal", "0", "0", "-3", "--wait"), ("eye-motion", motion)):
            _ctl(server, *args)
        done = _ctl(server, "goal", "0", "2", "-6", "--wait")
    finally:
        time.sleep(0.3)
        stop.set()
        watcher.join()
        server.stop()
    return {
        "motion": motion,
        "exit": done.returncode,
        "stderr": done.stderr.strip(),
        "worst_tip_estimate": worst,
    }


def main() -> int:
    motions = sys.argv[1:] or [m for m in EYE_MOTIONS if m != "still"]
    failed = 0
    for motion in motions:
        result = run(motion)
        failed += result["exit"] != 0
        print(json.dumps(result), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
