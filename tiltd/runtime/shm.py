"""Fixed-layout shared memory between the core and its service processes: rings and counters.

Everything is preallocated at start-up in one ``multiprocessing.shared_memory`` block per
channel; nothing on the tick pickles, allocates a block, takes a lock or waits.

:class:`SpscRing` is a single-producer single-consumer ring of fixed-size slots. Its header
holds two 64-bit sequence counters on separate cache lines: ``write_seq`` (only the producer
stores it) and ``read_seq`` (only the consumer stores it). The producer copies a message into
slot ``write_seq % n`` and then publishes it by storing ``write_seq + 1``; the consumer copies
slot ``read_seq % n`` out and then frees it by storing ``read_seq + 1``. A full ring refuses
the message (the producer counts a drop, stored in the header so the consumer sees it too):
the producer never waits for the consumer, the consumer never waits for the producer. Each
counter is written by one side only, with one aligned 8-byte store (a ``memoryview`` cast to
``Q``), after the slot's bytes: on x86-64 (total store order) and on the interpreter, which does
not reorder the two stores, a reader that sees the new counter sees the slot's bytes.

:class:`ByteRing` is the same protocol over a byte stream: records of any length up to the
ring's size, each a 4-byte length and the bytes, 8-byte aligned; a record that would run past
the end leaves a wrap marker and starts again at the beginning. The producer writes a record
in place (:meth:`ByteRing.reserve`, then ``struct.pack_into`` at the offset it returns, then
:meth:`ByteRing.commit`), so a tick's record costs no intermediate bytes object.

:class:`Counters` is a small array of 64-bit words for heartbeats and flags, each word written
by one side only.

The parent creates the blocks (``create``) and unlinks them at close; a child attaches by
name (``attach``) and unregisters the block from its own resource tracker, so that the child's
exit (or death) never unlinks what the parent owns.
"""

from __future__ import annotations

import struct
from multiprocessing import resource_tracker, shared_memory

from tiltd.errors import TiltdError

_CACHE_LINE = 64
_HEADER = 3 * _CACHE_LINE        # write_seq + drops | read_seq | layout (n, slot size, magic)
_MAGIC = 0x7417D5A1
_LEN = struct.Struct("<I")


class ShmError(TiltdError):
    """A shared-memory block is missing, too small or of another layout."""


def _buf(shm: shared_memory.SharedMemory) -> memoryview:
    buf = shm.buf
    if buf is None:
        raise ShmError(f"shared memory {shm.name!r} is closed")
    return buf


def _attach(name: str) -> shared_memory.SharedMemory:
    try:
        shm = shared_memory.SharedMemory(name=name)
    except FileNotFoundError as exc:
        raise ShmError(f"shared memory {name!r} does not exist") from exc
    # the parent owns the block: this process's resource tracker must not unlink it
    resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    return shm


class _Block:
    """A mapped shared-memory block: its views are released, then the mapping is closed, and
    the owner unlinks the block."""

    shm: shared_memory.SharedMemory
    owner: bool
    _closed: bool
    _VIEWS: tuple[str, ...] = ()        # views cast from the block, released first
    _BUF = ""                            # the block's own view, dropped (the mapping's)

    def _release(self) -> None:
        for view in self._VIEWS:
            v = getattr(self, view, None)
            if v is not None:
                v.release()
        if self._BUF:
            setattr(self, self._BUF, None)
        self.shm.close()

    def close(self) -> None:
        """Detach; the owner also unlinks the block."""
        if self._closed:
            return
        self._closed = True
        self._release()
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


class SpscRing(_Block):
    """One producer, one consumer, ``n_slots`` messages of at most ``slot_bytes`` each."""

    _VIEWS, _BUF = ("_w", "_drops", "_r"), "_buf"

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self.shm = shm
        self.owner = owner
        buf = _buf(shm)
        self._w = buf[0:8].cast("Q")                     # write_seq
        self._drops = buf[8:16].cast("Q")                # messages the producer dropped
        self._r = buf[_CACHE_LINE:_CACHE_LINE + 8].cast("Q")   # read_seq
        n, slot, magic = struct.unpack_from("<QQQ", buf, 2 * _CACHE_LINE)
        if magic != _MAGIC or n == 0 or _HEADER + n * (slot + _LEN.size) > shm.size:
            self._release()
            raise ShmError(f"shared memory {shm.name!r} is not a tiltd ring")
        self.n_slots, self.slot_bytes = int(n), int(slot)
        self._stride = self.slot_bytes + _LEN.size
        self._buf: memoryview = buf
        self._closed = False

    @classmethod
    def create(cls, n_slots: int, slot_bytes: int) -> SpscRing:
        if n_slots < 1 or slot_bytes < 1:
            raise ValueError("n_slots and slot_bytes must be >= 1")
        size = _HEADER + n_slots * (slot_bytes + _LEN.size)
        shm = shared_memory.SharedMemory(create=True, size=size)
        buf = _buf(shm)
        buf[:_HEADER] = bytes(_HEADER)
        struct.pack_into("<QQQ", buf, 2 * _CACHE_LINE, n_slots, slot_bytes, _MAGIC)
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> SpscRing:
        return cls(_attach(name), owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    # ---------------------------------------------------------------- producer side

    def push(self, data: bytes | bytearray | memoryview) -> bool:
        """Publish one message; False (and one drop counted) when the ring is full."""
        w = self._w[0]
        if w - self._r[0] >= self.n_slots:
            self._drops[0] += 1
            return False
        size = len(data)
        if size > self.slot_bytes:
            raise ValueError(f"message of {size} bytes; slots hold {self.slot_bytes}")
        off = _HEADER + (w % self.n_slots) * self._stride
        _LEN.pack_into(self._buf, off, size)
        self._buf[off + 4:off + 4 + size] = data
        self._w[0] = w + 1                     # publish after the slot's bytes
        return True

    def push_struct(self, st: struct.Struct, *values: object) -> bool:
        """Publish ``st.pack(*values)`` written in place (no intermediate bytes object)."""
        w = self._w[0]
        if w - self._r[0] >= self.n_slots:
            self._drops[0] += 1
            return False
        if st.size > self.slot_bytes:
            raise ValueError(f"message of {st.size} bytes; slots hold {self.slot_bytes}")
        off = _HEADER + (w % self.n_slots) * self._stride
        _LEN.pack_into(self._buf, off, st.size)
        st.pack_into(self._buf, off + 4, *values)
        self._w[0] = w + 1
        return True

    @property
    def drops(self) -> int:
        return int(self._drops[0])

    # ---------------------------------------------------------------- consumer side

    def pending(self) -> int:
        """Messages published and not yet taken."""
        return int(self._w[0] - self._r[0])

    def pop(self) -> bytes | None:
        """The oldest message, or None when the ring is empty (never waits)."""
        r = self._r[0]
        if r == self._w[0]:
            return None
        off = _HEADER + (r % self.n_slots) * self._stride
        (size,) = _LEN.unpack_from(self._buf, off)
        data = bytes(self._buf[off + 4:off + 4 + min(size, self.slot_bytes)])
        self._r[0] = r + 1                     # free the slot after copying it out
        return data

    def pop_struct(self, st: struct.Struct) -> tuple[object, ...] | None:
        """The oldest message unpacked with ``st`` (it must have been pushed with ``st``)."""
        r = self._r[0]
        if r == self._w[0]:
            return None
        off = _HEADER + (r % self.n_slots) * self._stride
        values = st.unpack_from(self._buf, off + 4)
        self._r[0] = r + 1
        return values

_WRAP = 0xFFFFFFFF
_BMAGIC = 0x7417B71E


class ByteRing(_Block):
    """One producer, one consumer, variable-length records in ``capacity`` bytes."""

    _VIEWS, _BUF = ("_w", "_drops", "_r"), "buf"

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self.shm = shm
        self.owner = owner
        buf = _buf(shm)
        self._w = buf[0:8].cast("Q")                     # write position (bytes, ever growing)
        self._drops = buf[8:16].cast("Q")
        self._r = buf[_CACHE_LINE:_CACHE_LINE + 8].cast("Q")   # read position
        cap, magic = struct.unpack_from("<QQ", buf, 2 * _CACHE_LINE)
        if magic != _BMAGIC or cap == 0 or cap % 8 or _HEADER + cap > shm.size:
            self._release()
            raise ShmError(f"shared memory {shm.name!r} is not a tiltd byte ring")
        self.capacity = int(cap)
        self.buf: memoryview = buf
        self._pending_w = 0
        self._next_r = 0
        self._closed = False

    @classmethod
    def create(cls, capacity: int) -> ByteRing:
        """A ring of ``capacity`` bytes (rounded up to 8), every page written once now (so
        the memory is resident from the start, not faulted in on the tick)."""
        if capacity < 64:
            raise ValueError("capacity must be >= 64 bytes")
        capacity = (capacity + 7) & ~7
        shm = shared_memory.SharedMemory(create=True, size=_HEADER + capacity)
        buf = _buf(shm)
        buf[:] = bytes(len(buf))
        struct.pack_into("<QQ", buf, 2 * _CACHE_LINE, capacity, _BMAGIC)
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> ByteRing:
        return cls(_attach(name), owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    # ---------------------------------------------------------------- producer side

    def reserve(self, size: int) -> int:
        """Room for a record of ``size`` bytes: the offset in :attr:`buf` to write it at, or
        -1 (one drop counted) when the ring is full. Publish it with :meth:`commit`."""
        cap = self.capacity
        total = (4 + size + 7) & ~7
        if total > cap:
            raise ValueError(f"record of {size} bytes; the ring holds {cap}")
        w = self._w[0]
        off = w % cap
        skip = cap - off if off + total > cap else 0
        if w + skip + total - self._r[0] > cap:
            self._drops[0] += 1
            return -1
        if skip:
            _LEN.pack_into(self.buf, _HEADER + off, _WRAP)
            w += skip
            off = 0
        _LEN.pack_into(self.buf, _HEADER + off, size)
        self._pending_w = w + total
        return _HEADER + off + 4

    def commit(self) -> None:
        """Publish the record :meth:`reserve` made room for."""
        self._w[0] = self._pending_w

    def push(self, data: bytes | bytearray | memoryview) -> bool:
        off = self.reserve(len(data))
        if off < 0:
            return False
        self.buf[off:off + len(data)] = data
        self.commit()
        return True

    def push_struct(self, st: struct.Struct, *values: object) -> bool:
        off = self.reserve(st.size)
        if off < 0:
            return False
        st.pack_into(self.buf, off, *values)
        self.commit()
        return True

    @property
    def drops(self) -> int:
        return int(self._drops[0])

    # ---------------------------------------------------------------- consumer side

    def pending_bytes(self) -> int:
        return int(self._w[0] - self._r[0])

    def pop(self) -> bytes | None:
        """The oldest record, or None when the ring is empty (never waits)."""
        r = self._r[0]
        if r == self._w[0]:
            return None
        cap = self.capacity
        off = r % cap
        (size,) = _LEN.unpack_from(self.buf, _HEADER + off)
        if size == _WRAP:
            r += cap - off
            off = 0
            (size,) = _LEN.unpack_from(self.buf, _HEADER)
        start = _HEADER + off + 4
        data = bytes(self.buf[start:start + size])
        self._r[0] = r + ((4 + size + 7) & ~7)       # free it after copying it out
        return data

class Counters(_Block):
    """``n`` shared 64-bit words (heartbeats, flags); each word has one writer."""

    _VIEWS = ("words",)

    def __init__(self, shm: shared_memory.SharedMemory, n: int, owner: bool) -> None:
        if n * 8 > shm.size:
            shm.close()
            raise ShmError(f"shared memory {shm.name!r} holds fewer than {n} words")
        self.shm = shm
        self.owner = owner
        self.n = n
        self.words = _buf(shm)[:n * 8].cast("Q")
        self._closed = False

    @classmethod
    def create(cls, n: int) -> Counters:
        shm = shared_memory.SharedMemory(create=True, size=max(8, n * 8))
        _buf(shm)[:n * 8] = bytes(n * 8)
        return cls(shm, n, owner=True)

    @classmethod
    def attach(cls, name: str, n: int) -> Counters:
        return cls(_attach(name), n, owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    def __getitem__(self, i: int) -> int:
        return int(self.words[i])

    def __setitem__(self, i: int, value: int) -> None:
        self.words[i] = value

