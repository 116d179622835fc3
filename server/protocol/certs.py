"""Secure mode: a CA and certificates for every role, and the Zenoh TLS and ACL config.

``python -m server.protocol.certs DIR [--host ADDRESS ...] [--operator NAME ...]
[--observer NAME ...]`` creates, with the ``cryptography`` package:

==================  ===========================  =====================================
file                certificate common name      who presents it
==================  ===========================  =====================================
``ca.pem``          ``sher-ca``                  the CA every side trusts (``ca.key``
                                                 signs; keep it off the robot's hosts)
``server.pem``      ``sher-server``              the server; its subject alternative
                                                 names: the ``--host`` addresses and
                                                 loopback's
``bridge.pem``      ``sher-bridge``              the haptics bridge
``operator.pem``    ``sher-operator``            operators: the client library,
                                                 ``sherctl``, the page's process
``observer.pem``    ``sher-observer``            read-only peers
==================  ===========================  =====================================

``--operator NAME`` and ``--observer NAME`` add ``operator-NAME.pem`` (``sher-operator-NAME``)
and ``observer-NAME.pem``; the server's ACL is built from the certificates it finds in DIR.
Every ``.key`` file is written with mode 0600 and never overwritten.

With ``--secure DIR`` every Zenoh endpoint is mutual TLS (``tls/HOST:PORT``; ``tcp/`` is
rewritten to ``tls/`` and no other link protocol is accepted): each side presents its own
certificate and accepts only peers whose certificate ``ca.pem`` signed. The server adds an
access-control list with default deny (``server_acl``):

* only ``sher-bridge`` may put ``<prefix>/omni/pose`` and declare ``<prefix>/omni/alive/**``,
  and receives ``<prefix>/omni/force``;
* only operator certificates may query ``<prefix>/cmd/**``, ``<prefix>/bus/stats`` and
  ``<prefix>/info``;
* every authenticated peer may subscribe to ``<prefix>/state`` and the server's token.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    import zenoh

Role = Literal["server", "bridge", "operator", "observer"]
CN_PREFIX = "sher-"
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")
VALID_DAYS = 365


class SecureError(ValueError):
    """A secure-mode directory that is missing or incomplete, or an endpoint it forbids."""


@dataclass(frozen=True)
class Identity:
    """One certificate of a secure-mode directory."""

    name: str
    """The file stem: ``server``, ``bridge``, ``operator``, ``operator-alice``..."""
    cert: Path
    key: Path

    @property
    def common_name(self) -> str:
        return CN_PREFIX + self.name


def _files(directory: str | Path, name: str) -> Identity:
    d = Path(directory)
    return Identity(name, d / f"{name}.pem", d / f"{name}.key")


def identity(directory: str | Path, name: str) -> Identity:
    """The certificate ``name`` (``bridge``, ``operator``, ``operator-alice``) in ``directory``.

    Raises:
        SecureError: If its certificate, its key or the CA is missing.
    """
    ident = _files(directory, name)
    for path in (Path(directory) / "ca.pem", ident.cert, ident.key):
        if not path.is_file():
            raise SecureError(
                f"secure mode: {path} is missing (create the directory with "
                f"`python -m server.protocol.certs {directory}`)"
            )
    return ident


def common_names(directory: str | Path, role: Literal["operator", "observer"]) -> list[str]:
    """Common names of the ``role`` certificates in ``directory`` (``operator*.pem``)."""
    stems = sorted(p.stem for p in Path(directory).glob(f"{role}*.pem"))
    return [CN_PREFIX + s for s in stems if s == role or s.startswith(f"{role}-")]


def tls_endpoint(endpoint: str) -> str:
    """``endpoint`` as a TLS endpoint (``tcp/`` becomes ``tls/``).

    Raises:
        SecureError: For any other protocol (secure mode speaks TLS only).
    """
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls"):
        raise SecureError(f"secure mode uses tls/HOST:PORT endpoints only, got {endpoint!r}")
    return f"tls/{rest}"


def apply_tls(
    zc: zenoh.Config,
    directory: str | Path,
    name: str,
    *,
    listen: tuple[str, ...] | list[str] = (),
    connect: tuple[str, ...] | list[str] = (),
) -> zenoh.Config:
    """Make ``zc`` a mutual-TLS peer presenting certificate ``name`` of ``directory``.

    Its listen and connect endpoints become ``tls/`` ones and no other link protocol is
    allowed. Raises:
        SecureError: If a file is missing or an endpoint is not TCP/TLS.
    """
    ident = identity(directory, name)
    ca = str(Path(directory) / "ca.pem")
    zc.insert_json5("transport/link/protocols", '["tls"]')
    zc.insert_json5("listen/endpoints", json.dumps([tls_endpoint(e) for e in listen]))
    zc.insert_json5("connect/endpoints", json.dumps([tls_endpoint(e) for e in connect]))
    tls = {
        "root_ca_certificate": ca,
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "listen_certificate": str(ident.cert),
        "listen_private_key": str(ident.key),
        "connect_certificate": str(ident.cert),
        "connect_private_key": str(ident.key),
    }
    for key, value in tls.items():
        zc.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return zc


def server_acl(directory: str | Path, prefix: str = "sher") -> dict[str, Any]:
    """The server's ``access_control`` block: default deny, the rules of the module doc."""
    p = prefix
    bridge = [CN_PREFIX + "bridge"]
    operators = common_names(directory, "operator")
    everyone = bridge + operators + common_names(directory, "observer")

    def rule(rid: str, flow: str, messages: list[str], keys: list[str]) -> dict[str, Any]:
        return {
            "id": rid,
            "permission": "allow",
            "flows": [flow],
            "messages": messages,
            "key_exprs": keys,
        }

    rules = [
        rule("pose_in", "ingress", ["put"], [f"{p}/omni/pose"]),
        rule("pose_sub", "egress", ["declare_subscriber"], [f"{p}/omni/pose"]),
        rule("bridge_token", "ingress", ["liveliness_token"], [f"{p}/omni/alive/**"]),
        rule(
            "bridge_token_sub", "egress", ["declare_liveliness_subscriber"], [f"{p}/omni/alive/**"]
        ),
        rule("force_sub", "ingress", ["declare_subscriber"], [f"{p}/omni/force"]),
        rule("force_out", "egress", ["put"], [f"{p}/omni/force"]),
        rule("cmd_in", "ingress", ["query"], [f"{p}/cmd/**", f"{p}/bus/stats", f"{p}/info"]),
        rule(
            "cmd_out",
            "egress",
            ["reply", "declare_queryable"],
            [f"{p}/cmd/**", f"{p}/bus/stats", f"{p}/info"],
        ),
        rule("state_sub", "ingress", ["declare_subscriber"], [f"{p}/state"]),
        rule("state_out", "egress", ["put"], [f"{p}/state"]),
        rule(
            "server_token_watch",
            "ingress",
            ["declare_liveliness_subscriber", "liveliness_query"],
            [f"{p}/server/alive"],
        ),
        rule("server_token", "egress", ["liveliness_token", "reply"], [f"{p}/server/alive"]),
    ]
    subjects = [
        {"id": "bridge", "cert_common_names": bridge},
        {"id": "everyone", "cert_common_names": everyone},
    ]
    if operators:
        subjects.append({"id": "operators", "cert_common_names": operators})
    policies = [
        {
            "id": "bridge",
            "subjects": ["bridge"],
            "rules": [
                "pose_in",
                "pose_sub",
                "bridge_token",
                "bridge_token_sub",
                "force_sub",
                "force_out",
            ],
        },
        {
            "id": "everyone",
            "subjects": ["everyone"],
            "rules": ["state_sub", "state_out", "server_token_watch", "server_token"],
        },
    ]
    if operators:
        policies.append(
            {"id": "operators", "subjects": ["operators"], "rules": ["cmd_in", "cmd_out"]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# --- creating a directory ------------------------------------------------------------------
def _write_new(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def create(
    directory: str | Path,
    *,
    hosts: tuple[str, ...] | list[str] = DEFAULT_HOSTS,
    operators: tuple[str, ...] | list[str] = (),
    observers: tuple[str, ...] | list[str] = (),
) -> list[Path]:
    """Create a CA and the certificates of the module docstring in ``directory``.

    Args:
        directory: Created if missing; existing files are never overwritten.
        hosts: Names and IP addresses the server is reached at (its certificate's SANs;
            loopback's are always added, for the page's process on the server's host).
        operators: Names of extra operator certificates (``operator-NAME``).
        observers: Names of extra observer certificates (``observer-NAME``).

    Returns:
        The files written.

    Raises:
        SecureError: If a file already exists or a name is not a plain word.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    names = ["server", "bridge", "operator", "observer"]
    for role, extra in (("operator", operators), ("observer", observers)):
        for n in extra:
            if not n.replace("-", "").replace("_", "").isalnum():
                raise SecureError(f"{role} name {n!r}: letters, digits, '-' and '_' only")
            names.append(f"{role}-{n}")
    targets = [d / "ca.pem", d / "ca.key"] + [
        d / f"{n}{s}" for n in names for s in (".pem", ".key")
    ]
    taken = [str(t) for t in targets if t.exists() or t.is_symlink()]
    if taken:
        raise SecureError(f"not overwriting existing files: {', '.join(taken)}")

    now = datetime.datetime.now(datetime.UTC)
    valid = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS))

    def key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )

    def name_of(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name_of(CN_PREFIX + "ca")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(valid[0])
        .not_valid_after(valid[1])
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    written = [d / "ca.pem", d / "ca.key"]
    _write_new(written[0], ca.public_bytes(serialization.Encoding.PEM), 0o644)
    _write_new(written[1], key_pem(ca_key), 0o600)
    sans: list[x509.GeneralName] = []
    for h in dict.fromkeys([*hosts, *DEFAULT_HOSTS]):
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    for n in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cn = CN_PREFIX + n
        # Every peer both accepts and opens links: each certificate serves either way. The
        # server's names its hosts; the others name their role (never checked as a host).
        alt = sans if n == "server" else [x509.DNSName(cn)]
        cert = (
            x509.CertificateBuilder()
            .subject_name(name_of(cn))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(valid[0])
            .not_valid_after(valid[1])
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        pem, pkey = d / f"{n}.pem", d / f"{n}.key"
        _write_new(pem, cert.public_bytes(serialization.Encoding.PEM), 0o644)
        _write_new(pkey, key_pem(key), 0o600)
        written += [pem, pkey]
    return written


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m server.protocol.certs",
        description="Create a CA and the certificates of secure mode (--secure DIR).",
    )
    p.add_argument("directory", help="where to write them (created; nothing is overwritten)")
    p.add_argument(
        "--host",
        action="append",
        metavar="ADDRESS",
        help=f"a name or IP of the server, repeatable ({', '.join(DEFAULT_HOSTS)} always)",
    )
    p.add_argument("--operator", action="append", default=[], metavar="NAME")
    p.add_argument("--observer", action="append", default=[], metavar="NAME")
    args = p.parse_args(argv)
    try:
        written = create(
            args.directory,
            hosts=tuple(args.host or DEFAULT_HOSTS),
            operators=args.operator,
            observers=args.observer,
        )
    except (SecureError, OSError) as e:
        print(f"server.protocol.certs: {e}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


__all__ = [
    "Identity",
    "SecureError",
    "apply_tls",
    "common_names",
    "create",
    "identity",
    "server_acl",
    "tls_endpoint",
]

if __name__ == "__main__":
    sys.exit(main())
