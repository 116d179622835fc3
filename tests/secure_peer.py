"""One peer of the secure-mode tests, run inside a network namespace:
``python -m tests.secure_peer ACTION ENDPOINT DIR``; prints one JSON object per line.

* ``operator``: mode omni, then waits until the bridge's clutch click engages; bus stats.
* ``observer``: reads a state, tries a command, then (as an attacker with a valid observer
  certificate) declares a bridge token and puts 300 poses.
* ``nocert``: tries to connect over TLS without a certificate, with a certificate of
  another CA, and over plain TCP.
* ``stats``: the state and bus stats, as an operator.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import zenoh

from server.client import SherClient
from server.client.errors import ServerTimeout
from server.protocol import Keys, encode_pose, new_session
from server.protocol.certs import apply_tls, create

KEYS = Keys()


def emit(**kw: object) -> None:
    print(json.dumps(kw), flush=True)


def operator(endpoint: str, secure: str) -> None:
    with SherClient(endpoint, secure=secure, timeout=20.0) as c:
        c.mode("omni")
        emit(ready=True)
        s = c.wait_until(lambda s: s.engaged, 60.0)
        emit(engaged=True, session=s.input.session, foreign=s.input.foreign)


def stats(endpoint: str, secure: str) -> None:
    with SherClient(endpoint, secure=secure, timeout=20.0) as c:
        s = c.state
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("scouting/multicast/enabled", "false")
    apply_tls(zc, secure, "operator", connect=[endpoint])
    with zenoh.open(zc) as z:
        replies = list(z.get(KEYS.bus_stats, timeout=5.0))
        ok = replies[0].ok if replies else None
        bus = None if ok is None else json.loads(ok.payload.to_bytes())
        emit(
            engaged=s.engaged,
            session=s.input.session,
            foreign=s.input.foreign,
            safety=s.safety.state,
            poses_received=None if bus is None else bus["poses_received"],
            liveliness_events=None if bus is None else bus["liveliness_events"],
        )


def observer(endpoint: str, secure: str) -> None:
    with SherClient(endpoint, secure=secure, cert="observer", timeout=5.0) as c:
        emit(state=True, t=c.state.t)
        try:
            c.mode("hold")
            emit(command="accepted")
        except ServerTimeout as e:
            emit(command="refused", detail=str(e)[:200])
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("scouting/multicast/enabled", "false")
    apply_tls(zc, secure, "observer", connect=[endpoint])
    s = zenoh.open(zc)
    sid = new_session()
    token = s.liveliness().declare_token(KEYS.bridge_token(sid))
    pub = s.declare_publisher(KEYS.pose)
    for k in range(300):
        clutch = 50 <= k < 100
        p = encode_pose(
            seq=k,
            t_ns=time.monotonic_ns(),
            p_m=(0, 0, 0),
            q_wxyz=(1, 0, 0, 0),
            clutch=clutch,
            grip=False,
            session=sid,
        )
        pub.put(p)
        if k == 200:
            pub.put(
                encode_pose(
                    seq=2**62,
                    t_ns=1,
                    p_m=(0, 0, 0),
                    q_wxyz=(1, 0, 0, 0),
                    clutch=False,
                    grip=False,
                    session=sid,
                )
            )
        time.sleep(0.001)
    time.sleep(0.5)
    token.undeclare()
    s.close()
    emit(attacked=True, session=sid)


def _try_open(zc: zenoh.Config) -> str:
    zc.insert_json5("connect/timeout_ms", '{"peer": 3000, "client": 3000}')
    zc.insert_json5("connect/exit_on_failure", '{"peer": true, "client": true}')
    try:
        s = zenoh.open(zc)
    except zenoh.ZError as e:
        return f"refused: {str(e)[:80]}"
    s.close()
    return "connected"


def nocert(endpoint: str, secure: str) -> None:
    tls = endpoint.replace("tcp/", "tls/")
    base = {"mode": '"peer"', "scouting/multicast/enabled": "false"}

    def config() -> zenoh.Config:
        zc = zenoh.Config()
        for k, v in base.items():
            zc.insert_json5(k, v)
        return zc

    zc = config()  # TLS, trusting the CA, but no certificate of its own.
    zc.insert_json5("connect/endpoints", json.dumps([tls]))
    zc.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(f"{secure}/ca.pem"))
    without = _try_open(zc)
    other = Path(secure).parent / "other-ca"
    if not other.exists():
        create(other)
    zc = config()  # A certificate, but of another CA.
    apply_tls(zc, str(other), "operator", connect=[tls])
    zc.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(f"{secure}/ca.pem"))
    foreign_ca = _try_open(zc)
    zc = config()  # Plain TCP to the TLS port.
    zc.insert_json5("connect/endpoints", json.dumps([endpoint.replace("tls/", "tcp/")]))
    tcp = _try_open(zc)
    emit(tls_without_cert=without, other_ca=foreign_ca, plain_tcp=tcp)


if __name__ == "__main__":
    action, endpoint, directory = sys.argv[1:4]
    {"operator": operator, "observer": observer, "nocert": nocert, "stats": stats}[action](
        endpoint, directory
    )
