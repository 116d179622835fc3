"""#32 item 4: the README's goal after each eye motion, as a user types it (``sherctl``).

For each motion the page offers, against a fresh real ``python -m server``: ``reset``,
``goal 0 0 -3 --wait``, ``eye-motion M``, ``goal 0 2 -6 --wait``. Prints one JSON line per
motion: the last command's exit code and stderr, and the worst tip-force estimate error
seen meanwhile (estimate and truth of both forces at that moment).

Up to 7628b6e oscillation, saccade and scripted halted on ``tip_force``: the estimator read
the sclera's force as the tip's while the port was below FBG set I (e.g. tip 29.6 mN
estimated, 0 true; sclera 1.1 estimated, 33.2 true). Since, the estimator is given the port
(docs/force_model.md, "The port below set I") and a moving eye switches the registered
policy to tracked (``--policy registered`` is the default here, as the server's;
``eye-motion`` is sent without ``--keep-policy``, as the page sends it).

    .venv/bin/python bench/goal_after_eye_motion.py [MOTION ...] [--policy P] [--keep-policy]

Prints also the peaks of the estimated and true forces over the whole sequence.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from server.protocol.commands import EYE_MOTIONS, RCM_POLICIES
from server.pytest_plugin import SherServer, start_server


def _ctl(server: SherServer, *args: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "server.client", "--connect", server.endpoint, *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=180)


def run(motion: str, policy: str, keep_policy: bool) -> dict[str, Any]:
    args = ["--set", "loop.rate_hz=500", "--set", f'rcm.policy="{policy}"']
    server = start_server(Path(tempfile.mkdtemp()), args=args)
    worst: dict[str, Any] = {"err_mN": 0.0}
    peak = {"sclera_mN": 0.0, "true_sclera_mN": 0.0, "tip_mN": 0.0, "true_tip_mN": 0.0}
    stop = threading.Event()

    def watch() -> None:
        with server.client() as c:
            while not stop.is_set():
                s = c.state
                f = s.forces
                for k in peak:
                    if (v := getattr(f, k)) is not None and v > peak[k]:
                        peak[k] = v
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
        eye = ("eye-motion", motion, *(["--keep-policy"] if keep_policy else []))
        for args in (("reset",), ("goal", "0", "0", "-3", "--wait"), eye):
            _ctl(server, *args)
        done = _ctl(server, "goal", "0", "2", "-6", "--wait")
    finally:
        time.sleep(0.3)
        stop.set()
        watcher.join()
        server.stop()
    return {
        "motion": motion,
        "policy": policy,
        "keep_policy": keep_policy,
        "exit": done.returncode,
        "peak_mN": {k: round(v, 1) for k, v in peak.items()},
        "stderr": done.stderr.strip(),
        "worst_tip_estimate": worst,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("motions", nargs="*", default=[m for m in EYE_MOTIONS if m != "still"])
    p.add_argument("--policy", choices=RCM_POLICIES, default="registered")
    p.add_argument("--keep-policy", action="store_true", help="sherctl eye-motion --keep-policy")
    args = p.parse_args()
    failed = 0
    for motion in args.motions:
        result = run(motion, args.policy, args.keep_policy)
        failed += result["exit"] != 0
        print(json.dumps(result), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
