"""The time frames take on one classic CAN bus, for the paced simulator's replies.

:class:`CanWire` keeps when the bus is next free: a frame ready at ``t`` starts at
``max(t, free)`` and ends ``bits / bitrate`` later, its bits from
:func:`tiltd.motor.bus.can_frame_bits` (the data length, standard or extended id, the worst
case of bit stuffing, the interframe space). The host's command frames enter the model when
they left the host (their send time travels with them); each reply when its motor's firmware
has it ready (the command's end on the wire plus the profile's ``reply_latency_s``). On a
1 Mbit/s bus an 8-byte command takes 135 us and a 6-byte reply 115 us: two motors' exchange
ends about 500 us after the host sent the first command.
"""

from __future__ import annotations

from tiltd.motor.bus import can_frame_bits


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
        return round(can_frame_bits(n_bytes, extended) * self._ns_per_bit)

    def transmit(self, ready_ns: int, n_bytes: int, extended: bool = False) -> int:
        """A frame ready at ``ready_ns`` goes out when the bus is free; returns its end."""
        start = max(self.free_ns, ready_ns)
        self.free_ns = start + self.frame_ns(n_bytes, extended)
        return self.free_ns
