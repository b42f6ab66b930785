"""The time frames take on one classic CAN bus, for the paced simulator's replies.

:class:`CanWire` keeps when the bus is next free: a frame ready at ``t`` starts at
``max(t, free)`` and ends ``frame_bits / bitrate`` later. :func:`frame_bits`: SOF,
arbitration, control, data and CRC (34 + 8n bits with a standard id, 54 + 8n extended), one
stuff bit per 12 of them (the mean over MIT commands and replies with varied data: 6-7 stuff
bits a frame where the worst case, :func:`tiltd.motor.bus.can_frame_bits`, has 20-24), then
13 bits of CRC delimiter, ACK, end of frame and interframe space. The host's command frames
enter the model when they left the host (their send time travels with them); each reply when
its motor's firmware has it ready (the command's end on the wire plus the profile's
``reply_latency_s``). On a 1 Mbit/s bus an 8-byte command takes 119 us and a 6-byte reply
101 us: two motors' exchange ends about 440 us after the host sent the first command (500 us
with worst-case stuffing).
"""

from __future__ import annotations

STUFF_EVERY_BITS = 12     # the stuffing estimate: one stuff bit per this many stuffed bits


def frame_bits(n_bytes: int, extended: bool = False) -> int:
    """Bits one classic CAN data frame of ``n_bytes`` takes on the wire, with the mean
    stuffing of varied data (not the worst case) and the interframe space."""
    stuffed = (54 if extended else 34) + 8 * n_bytes
    return stuffed + stuffed // STUFF_EVERY_BITS + 13


class CanWire:
    """One bus's occupancy: frames in the order they become ready, one at a time."""

    def __init__(self, bitrate: int) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be > 0, got {bitrate}")
        self.bitrate = bitrate
        self.free_ns = 0
        self._ns_per_bit = 1e9 / bitrate

    def frame_ns(self, n_bytes: int, extended: bool = False) -> int:
        """How long one data frame of ``n_bytes`` holds the bus."""
        return round(frame_bits(n_bytes, extended) * self._ns_per_bit)

    def transmit(self, ready_ns: int, n_bytes: int, extended: bool = False) -> int:
        """A frame ready at ``ready_ns`` goes out when the bus is free; returns its end."""
        start = max(self.free_ns, ready_ns)
        self.free_ns = start + self.frame_ns(n_bytes, extended)
        return self.free_ns
