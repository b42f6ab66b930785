"""The CAN codec: pure frame encode/decode for every profile family (bytes in, records out).

``codec_for(profile)`` picks the family's codec. No asyncio, no python-can here.
"""

from __future__ import annotations

from tiltd.motor.codec.layout import MotorCodec, pack, unpack
from tiltd.motor.codec.mit import MitCodec
from tiltd.motor.codec.nc import NcCodec
from tiltd.motor.codec.types import FirmwareCommand, Frame, MotorCommand, MotorReply
from tiltd.motor.profiles import FirmwareProfile

__all__ = ["FirmwareCommand", "Frame", "MitCodec", "MotorCodec", "MotorCommand", "MotorReply",
           "NcCodec", "codec_for", "pack", "unpack"]


def codec_for(profile: FirmwareProfile) -> MotorCodec:
    """The codec for a profile's family."""
    return MitCodec(profile) if profile.family == "mit" else NcCodec(profile)
