"""Zenoh sessions for teleop: the safe default config, deployment files, and opening.

The default is what nothing outside the machine can reach: multicast scouting off, gossip off,
endpoints on ``tcp/127.0.0.1``. A deployment names a JSON5 zenoh config file (TLS, mTLS,
user/password, access control; see ``docs/deploy/``) which replaces the defaults; the safety
keys (multicast scouting, gossip) are still forced off unless the file says otherwise on
purpose under ``scouting``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from tiltd.errors import ConfigError, TeleopError
from tiltd.names import DEFAULT_ENDPOINT


class LinkError(TeleopError):
    """A zenoh session could not be opened (nobody reachable in client mode, bad credentials)."""


def safe_config(mode: str = "peer", listen: Sequence[str] = (DEFAULT_ENDPOINT,),
                connect: Sequence[str] = (), *, user: str | None = None,
                password: str | None = None, lease_ms: int | None = None,
                extra: dict[str, Any] | None = None) -> zenoh.Config:
    """A zenoh config with multicast scouting and gossip off and the given endpoints.

    Args:
        mode: "peer", "client" or "router".
        listen: endpoints to listen on, such as ``tcp/127.0.0.1:7447``.
        connect: endpoints to connect to.
        user: user name for user/password authentication (``transport/auth/usrpwd``).
        password: its password.
        lease_ms: transport lease; shorter detects a frozen peer sooner.
        extra: more ``key -> JSON-able value`` inserts (e.g. ``access_control``).
    """
    if mode not in ("peer", "client", "router"):
        raise ConfigError("zenoh", "mode", f"expected peer, client or router, got {mode!r}")
    cfg = zenoh.Config()
    inserts: dict[str, Any] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "listen/endpoints": list(listen),
        "connect/endpoints": list(connect),
    }
    if user is not None:
        inserts["transport/auth/usrpwd/user"] = user
        inserts["transport/auth/usrpwd/password"] = password or ""
    if lease_ms is not None:
        inserts["transport/link/tx/lease"] = int(lease_ms)
    inserts.update(extra or {})
    for k, v in inserts.items():
        try:
            cfg.insert_json5(k, json.dumps(v))
        except zenoh.ZError as exc:
            raise ConfigError("zenoh", k, f"rejected by zenoh: {exc}") from None
    return cfg


def config_from_file(path: str | Path) -> zenoh.Config:
    """Load a JSON5 zenoh deployment config. Raises ``ConfigError`` naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "zenoh.config_file", "file not found")
    try:
        cfg = zenoh.Config.from_file(str(p))
    except zenoh.ZError as exc:
        raise ConfigError(str(p), "(file)", f"not a valid zenoh config: {exc}") from None
    for k in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        if json.loads(cfg.get_json(k) or "null") is None:
            cfg.insert_json5(k, "false")
    return cfg


def config_from_section(section: Any) -> zenoh.Config:
    """A config from the daemon's ``ZenohSection`` (fields mode, listen, connect, config_file)."""
    config_file = getattr(section, "config_file", "") or ""
    if config_file:
        return config_from_file(config_file)
    return safe_config(getattr(section, "mode", "peer"),
                       tuple(getattr(section, "listen", (DEFAULT_ENDPOINT,))),
                       tuple(getattr(section, "connect", ())))


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    """Open a session; a failure (client mode with nobody reachable, refused auth) raises."""
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise LinkError(f"cannot open zenoh session: {exc}") from None
