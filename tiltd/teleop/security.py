"""Access control, authentication and TLS settings for a tiltd zenoh deployment.

``acl_for_robot`` builds the zenoh ``access_control`` block for one robot's key space with
three roles: the daemon (everything under ``tiltd/<robot>/``), operators (send commands and
heartbeats, declare their liveliness token, read telemetry, events and queryables; never
publish telemetry or events, never serve queryables) and watchers (read only, plus the
emergency stop: both roles may query the separate ``estop`` key, only operators ``cmd``). Subjects are
matched by user name (``transport/auth/usrpwd``) or by certificate common name (mTLS).
``tls_inserts`` gives the ``transport/link/tls`` keys for TLS or mutual TLS, and
``make_pki`` writes a throw-away CA and leaf certificates (tests and first deployments; needs
the ``cryptography`` package). The files in ``docs/deploy/`` are written from these.
Access control acts at the node that holds it: put it on the daemon's session (operators in
client mode) or on the router of a cell, and keep gossip off.
"""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tiltd import names

_READ_LEAVES = (names.KEY_TELEMETRY, names.KEY_EVENTS)
_QUERY_LEAVES = (names.KEY_STATUS, names.KEY_CONFIG, names.KEY_PLAN)


def _rule(rule_id: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": list(keys)}


def acl_for_robot(robot: str, *, daemons: Sequence[str] = (), operators: Sequence[str] = (),
                  watchers: Sequence[str] = (), by: str = "usernames") -> dict[str, Any]:
    """The ``access_control`` block (default deny) for one robot.

    Args:
        robot: the robot name (key space ``tiltd/<robot>/``).
        daemons: identities of the daemon role (user names or certificate CNs).
        operators: identities of the operators.
        watchers: identities of the watchers (read only, plus the e-stop).
        by: ``"usernames"`` or ``"cert_common_names"``.
    """
    if by not in ("usernames", "cert_common_names"):
        raise ValueError(f"by must be usernames or cert_common_names, not {by!r}")

    def k(*leaves: str) -> list[str]:
        return [names.key(robot, leaf) for leaf in leaves]
    clients = names.key(robot, names.KEY_CLIENT_ALIVE) + "/*"
    p = f"{robot}-"
    rules = [
        # The daemon may do anything in its own key space (needed when the ACL is on a router).
        {"id": p + "daemon", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["put", "delete", "declare_subscriber", "query", "reply",
                      "declare_queryable", "liveliness_token", "liveliness_query",
                      "declare_liveliness_subscriber"],
         "key_exprs": [names.key(robot, "**")]},
        # What every reader gets: telemetry and events, queryables, the daemon's token.
        _rule(p + "read-in", "ingress", ["declare_subscriber"], k(*_READ_LEAVES)),
        _rule(p + "read-query-in", "ingress", ["query"], k(*_QUERY_LEAVES)),
        _rule(p + "read-alive-in", "ingress", ["liveliness_query",
                                               "declare_liveliness_subscriber"],
              k(names.KEY_ALIVE)),
        _rule(p + "read-out", "egress", ["put"], k(*_READ_LEAVES)),
        _rule(p + "read-reply-out", "egress", ["reply", "declare_queryable"],
              k(*_QUERY_LEAVES)),
        _rule(p + "read-alive-out", "egress", ["liveliness_token"], k(names.KEY_ALIVE)),
        # Every authorised client (operators and watchers): the e-stop key.
        _rule(p + "estop-in", "ingress", ["query"], k(names.KEY_ESTOP)),
        _rule(p + "estop-out", "egress", ["reply", "declare_queryable"], k(names.KEY_ESTOP)),
        # Operators only: commands, heartbeats, their liveliness token.
        _rule(p + "op-in", "ingress", ["query"], k(names.KEY_CMD)),
        _rule(p + "op-heartbeat-in", "ingress", ["put"], k(names.KEY_HEARTBEAT)),
        _rule(p + "op-token-in", "ingress", ["liveliness_token"], [clients]),
        _rule(p + "op-out", "egress", ["reply", "declare_queryable"], k(names.KEY_CMD)),
        _rule(p + "op-heartbeat-out", "egress", ["declare_subscriber"], k(names.KEY_HEARTBEAT)),
    ]
    reader_rules = [r["id"] for r in rules if "-read-" in r["id"] or "-estop-" in r["id"]]
    operator_rules = reader_rules + [r["id"] for r in rules if "-op-" in r["id"]]
    subjects, policies = [], []
    for role, ids, role_rules in (("daemon", daemons, [p + "daemon"]),
                                  ("operators", operators, operator_rules),
                                  ("watchers", watchers, reader_rules)):
        if ids:
            subjects.append({"id": p + role, by: list(ids)})
            policies.append({"id": p + role, "rules": role_rules, "subjects": [p + role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def merge_acls(*acls: dict[str, Any]) -> dict[str, Any]:
    """One ``access_control`` block for several robots (a cell's router)."""
    out: dict[str, Any] = {"enabled": True, "default_permission": "deny", "rules": [],
                           "subjects": [], "policies": []}
    for acl in acls:
        for part in ("rules", "subjects", "policies"):
            out[part].extend(acl[part])
    return out


def tls_inserts(root_ca: str | Path, *, cert: str | Path | None = None,
                key: str | Path | None = None, mtls: bool = False,
                listening: bool = False) -> dict[str, Any]:
    """``transport/link/tls/*`` inserts for ``safe_config(extra=...)``.

    A listener presents ``cert``/``key`` as its server identity; a connector presents them as
    its client identity when ``mtls`` is on. Both sides must set ``mtls`` for mutual TLS.
    """
    t = "transport/link/tls/"
    out: dict[str, Any] = {t + "root_ca_certificate": str(root_ca)}
    side = "listen" if listening else "connect"
    if cert is not None and key is not None:
        out[t + f"{side}_certificate"] = str(cert)
        out[t + f"{side}_private_key"] = str(key)
    if mtls:
        out[t + "enable_mtls"] = True
    return out


def make_pki(directory: str | Path, common_names: Sequence[str],
             hostnames: Sequence[str] = ("localhost",), ips: Sequence[str] = ("127.0.0.1",),
             days: int = 30) -> dict[str, tuple[Path, Path]]:
    """Write ``ca.pem`` and one ``<cn>.pem`` / ``<cn>.key`` per common name into ``directory``.

    Returns ``{cn: (cert_path, key_path)}`` plus ``"ca": (ca_cert, ca_key)``. Each leaf is
    valid for the given host names and IPs (server use) and for client authentication.
    """
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)

    def write(name: str, cert: x509.Certificate, key: ec.EllipticCurvePrivateKey
              ) -> tuple[Path, Path]:
        cp, kp = d / f"{name}.pem", d / f"{name}.key"
        cp.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        kp.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                         serialization.PrivateFormat.PKCS8,
                                         serialization.NoEncryption()))
        kp.chmod(0o600)
        return cp, kp

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "tiltd test CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(days=days))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    out = {"ca": write("ca", ca, ca_key)}
    sans: list[x509.GeneralName] = [x509.DNSName(h) for h in hostnames]
    sans += [x509.IPAddress(ipaddress.ip_address(ip)) for ip in ips]
    for cn in common_names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=days))
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        out[cn] = write(cn, cert, key)
    return out
