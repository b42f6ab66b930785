"""Shared-memory rings and counters: order, full ring, another process, ownership."""

from __future__ import annotations

import struct
import subprocess
import sys
from multiprocessing import shared_memory

import pytest

from tiltd.runtime.shm import Counters, ShmError, SpscRing


def test_ring_keeps_order_and_refuses_when_full() -> None:
    ring = SpscRing.create(4, 16)
    try:
        assert ring.pop() is None
        for i in range(4):
            assert ring.push(bytes([i]) * (i + 1))
        assert not ring.push(b"x")            # full: refused, counted
        assert ring.drops == 1 and ring.pending() == 4
        assert [ring.pop() for _ in range(4)] == [b"\x00", b"\x01" * 2, b"\x02" * 3,
                                                  b"\x03" * 4]
        assert ring.pop() is None
        for i in range(10):                  # wraps around the slots
            assert ring.push(struct.pack("<q", i))
            assert ring.pop() == struct.pack("<q", i)
        with pytest.raises(ValueError):
            ring.push(b"y" * 17)
    finally:
        ring.close()


def test_struct_messages_in_place() -> None:
    st = struct.Struct("<Qd8s")
    ring = SpscRing.create(2, st.size)
    try:
        assert ring.push_struct(st, 7, 1.5, b"jog")
        assert ring.pop_struct(st) == (7, 1.5, b"jog\0\0\0\0\0")
        assert ring.pop_struct(st) is None
    finally:
        ring.close()


def test_another_process_produces_and_the_owner_unlinks() -> None:
    ring = SpscRing.create(64, 32)
    words = Counters.create(2)
    code = ("import sys; from tiltd.runtime.shm import SpscRing, Counters\n"
            "r = SpscRing.attach(sys.argv[1]); c = Counters.attach(sys.argv[2], 2)\n"
            "n = sum(r.push(b'm%d' % i) for i in range(100))\n"
            "c[1] = n; c[0] = 12345; r.close(); c.close()\n")
    try:
        out = subprocess.run([sys.executable, "-c", code, ring.name, words.name],
                             capture_output=True, text=True, timeout=60, check=False)
        assert out.returncode == 0, out.stderr
        assert words[0] == 12345
        assert words[1] == 64 and ring.drops == 36   # the ring held 64; no one consumed
        got = [ring.pop() for _ in range(64)]
        assert got == [b"m%d" % i for i in range(64)]
        # the child's exit did not unlink the block: it is still there until the owner closes
        probe = shared_memory.SharedMemory(name=ring.name)
        probe.close()
    finally:
        name = ring.name
        ring.close()
        words.close()
    with pytest.raises(FileNotFoundError):
        shared_memory.SharedMemory(name=name)


def test_attach_refuses_what_is_not_a_ring() -> None:
    other = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(ShmError):
            SpscRing(other, owner=False)
        with pytest.raises(ShmError):
            SpscRing.attach("tiltd-no-such-block")
    finally:
        other.unlink()


def test_byte_ring_keeps_order_wraps_and_refuses_when_full() -> None:
    from tiltd.runtime.shm import ByteRing

    ring = ByteRing.create(256)
    try:
        assert ring.pop() is None
        sizes = [1, 30, 7, 60, 0, 100, 13]
        for round_ in range(20):                       # many wraps of the 256 bytes
            for n in sizes:
                assert ring.push(bytes([round_ % 256]) * n)
                assert ring.pop() == bytes([round_ % 256]) * n
        n = 0
        while ring.push(b"x" * 40):                    # 48 bytes a record: 5 fit, or 4
            n += 1                                     # and the skip to the wrap
        assert n in (4, 5) and ring.drops == 1
        assert [ring.pop() for _ in range(n)] == [b"x" * 40] * n and ring.pop() is None
        st = struct.Struct("<qd")
        off = ring.reserve(st.size)                    # in place: reserve, pack, commit
        st.pack_into(ring.buf, off, 7, 2.5)
        assert ring.pop() is None                      # not published before commit
        ring.commit()
        assert st.unpack(ring.pop()) == (7, 2.5)
        with pytest.raises(ValueError):
            ring.push(b"y" * 300)
    finally:
        ring.close()


def test_byte_ring_across_processes() -> None:
    from tiltd.runtime.shm import ByteRing

    ring = ByteRing.create(1 << 12)
    code = ("import sys; from tiltd.runtime.shm import ByteRing\n"
            "r = ByteRing.attach(sys.argv[1])\n"
            "n = sum(r.push(b'm%d' % i * (i % 50)) for i in range(1, 2000))\n"
            "r.close(); print(n)\n")
    try:
        out = subprocess.run([sys.executable, "-c", code, ring.name], capture_output=True,
                             text=True, timeout=60, check=False)
        assert out.returncode == 0, out.stderr
        n = int(out.stdout)
        got = []
        while (m := ring.pop()) is not None:
            got.append(m)
        assert len(got) == n and n + ring.drops == 1999 and ring.drops > 0
        assert got[:3] == [b"m1", b"m2m2", b"m3m3m3"]
    finally:
        ring.close()
