"""Shared test fixtures."""

from __future__ import annotations

import socket

import pytest


def kernel_has_af_can() -> bool:
    """True where the kernel supports SocketCAN (AF_CAN); false on this CI machine."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)  # type: ignore[attr-defined]
    except (AttributeError, OSError):
        return False
    s.close()
    return True


needs_af_can = pytest.mark.skipif(not kernel_has_af_can(), reason="kernel has no AF_CAN")


def free_tcp_port() -> int:
    """A free TCP port on 127.0.0.1 for a zenoh endpoint."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
