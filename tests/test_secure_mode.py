"""Secure mode between two hosts: the server in one network namespace, the bridge and the
clients in another, joined by a veth pair (addresses that exist only inside them).

Mutual TLS on every endpoint and the server's access-control list (default deny): the
authorised bridge and operator work; a peer without a certificate (or with one of another
CA, or over plain TCP) cannot connect; an observer certificate reads the state, but its
commands get no reply and its poses and bridge token never reach the server.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.protocol.certs import create
from tests.conftest import cannot_test_here
from tests.netns import NetnsPair, stop, unavailable
from tests.test_server_zenoh import free_port

pytestmark = pytest.mark.process

WHY_NOT = unavailable()
PY = sys.executable


def lines(text: str) -> list[dict[str, Any]]:
    return [json.loads(x) for x in text.splitlines() if x.startswith("{")]


class Rig:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.net = NetnsPair("t").up()
        self.port = free_port()
        self.endpoint = f"tls/{self.net.addr_a}:{self.port}"
        self.certs = tmp / "certs"
        create(self.certs, hosts=(self.net.addr_a,))
        self.server = self.net.popen(
            self.net.a,
            [
                PY,
                "-m",
                "server",
                "--no-ui",
                "--secure",
                str(self.certs),
                "--zenoh-listen",
                self.endpoint,
            ],
            tmp / "server.log",
        )
        self.procs = [self.server]

    def peer(self, action: str, timeout_s: float = 90.0) -> list[dict[str, Any]]:
        argv = [PY, "-m", "tests.secure_peer", action, self.endpoint, str(self.certs)]
        done = self.net.run(self.net.b, argv, timeout_s)
        assert done.returncode == 0, f"{action}: {done.stdout}\n{done.stderr[-2000:]}"
        return lines(done.stdout)

    def wait_up(self) -> None:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            assert self.server.poll() is None, (self.tmp / "server.log").read_text()[-2000:]
            done = self.net.run(
                self.net.b,
                [
                    PY,
                    "-m",
                    "server.client",
                    "--secure",
                    str(self.certs),
                    *("--connect", self.endpoint),
                    *("--timeout", "5", "state"),
                ],
                30.0,
            )
            if done.returncode == 0:
                return
            time.sleep(0.5)
        raise AssertionError("secure server did not come up: " + done.stderr[-1000:])

    def close(self) -> None:
        for p in reversed(self.procs):
            stop(p)
        self.net.down()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    if WHY_NOT is not None:
        cannot_test_here("secure mode (two network namespaces)", WHY_NOT)
    r = Rig(tmp_path_factory.mktemp("secure"))
    try:
        r.wait_up()
        yield r
    finally:
        r.close()


def test_a_peer_without_a_valid_certificate_cannot_connect(rig: Rig) -> None:
    (result,) = rig.peer("nocert")
    print(f"\nno certificate: {result}")
    assert result["tls_without_cert"].startswith("refused")
    assert result["other_ca"].startswith("refused")
    assert result["plain_tcp"].startswith("refused")


def test_an_observer_reads_state_but_cannot_command_nor_put_poses(rig: Rig) -> None:
    before = rig.peer("stats")[0]
    out = rig.peer("observer")
    after = rig.peer("stats")[0]
    print(f"\nobserver: {out}; server before {before}, after {after}")
    assert out[0]["state"] is True
    assert out[1]["command"] == "refused" and "access control" in out[1]["detail"]
    assert out[2]["attacked"] is True
    # Not a single pose nor the token got through the ACL: nothing to lock, nothing foreign.
    assert after["poses_received"] == before["poses_received"] == 0
    assert after["liveliness_events"] == before["liveliness_events"]
    assert after["session"] is None and after["foreign"] == 0
    assert after["safety"] == "NORMAL"


def test_the_authorised_bridge_and_operator_work(rig: Rig) -> None:
    bridge = rig.net.popen(
        rig.net.b,
        [
            *(PY, "-m", "haptics_bridge", "--secure", str(rig.certs), "--connect", rig.endpoint),
            *("--device", "sim", "--motion", "circle", "--wait-server", "10"),
            *("--buttons", "clutch:6-7,clutch:14-15"),
        ],
        rig.tmp / "bridge.log",
    )
    rig.procs.append(bridge)
    out = rig.peer("operator", timeout_s=120.0)
    stats = rig.peer("stats")[0]
    stop(bridge)
    log = (rig.tmp / "bridge.log").read_text()
    status = [json.loads(x.split(" ", 1)[1]) for x in log.splitlines() if x.startswith("stats ")]
    print(f"\noperator: {out}; server: {stats}; bridge: {status[-1] if status else log[-500:]}")
    assert out[0] == {"ready": True}
    assert out[1]["engaged"] is True and out[1]["session"] == status[-1]["session"]
    assert stats["poses_received"] > 1000
    assert status and status[-1]["force_received"] > 0 and status[-1]["server_alive"] is True


def test_certs_directory_keys_and_acl(tmp_path: Path) -> None:
    import stat

    from cryptography import x509

    from server.protocol.certs import SecureError, identity, main, server_acl, tls_endpoint

    d = tmp_path / "c"
    assert main([str(d), "--host", "10.0.0.1", "--operator", "alice", "--observer", "bob"]) == 0
    for name in (
        "ca",
        "server",
        "bridge",
        "operator",
        "operator-alice",
        "observer",
        "observer-bob",
    ):
        assert stat.S_IMODE((d / f"{name}.key").stat().st_mode) == 0o600, name
    cert = x509.load_pem_x509_certificate((d / "server.pem").read_bytes())
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == [
        "10.0.0.1",
        "127.0.0.1",
        "::1",
    ]
    assert main([str(d)]) == 2  # Never overwrites.
    acl = server_acl(d)
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert acl["default_permission"] == "deny"
    assert subjects["bridge"] == ["sher-bridge"]
    assert subjects["operators"] == ["sher-operator", "sher-operator-alice"]
    assert "sher-observer-bob" in subjects["everyone"]
    pose_rules = [
        r for r in acl["rules"] if "sher/omni/pose" in r["key_exprs"] and "put" in r["messages"]
    ]
    users = [p["subjects"] for p in acl["policies"] if pose_rules[0]["id"] in p["rules"]]
    assert users == [["bridge"]]
    assert tls_endpoint("tcp/10.0.0.1:7447") == "tls/10.0.0.1:7447"
    with pytest.raises(SecureError):
        tls_endpoint("udp/10.0.0.1:7447")
    with pytest.raises(SecureError, match="missing"):
        identity(tmp_path / "nothing", "bridge")
