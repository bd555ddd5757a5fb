"""Messages (and fields) that the pymavlink release in use does not define yet.

pymavlink 2.4.x's dialects have TIMESYNC without the ``target_system`` /
``target_component`` extension fields that the MAVLink spec and PX4 fill in a reply
(``mavlink_receiver.cpp``: the reply is addressed to the requester), and no
PROTOCOL_VERSION (id 300). Both are packed here from the common.xml definitions;
extension fields do not change CRC_EXTRA, so a receiver with the older definition
reads the same frame and ignores the extension bytes.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class TimesyncReply(mavlink.MAVLink_timesync_message):
    """TIMESYNC with its MAVLink 2 extension fields (target_system, target_component)."""

    fieldnames = ["tc1", "ts1", "target_system", "target_component"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["int64_t", "int64_t", "uint8_t", "uint8_t"]
    native_format = bytearray(b"<qqBB")
    orders = [0, 1, 2, 3]
    lengths = [1, 1, 1, 1]
    array_lengths = [0, 0, 0, 0]
    unpacker = struct.Struct("<qqBB")

    def __init__(self, tc1: int, ts1: int, target_system: int, target_component: int) -> None:
        super().__init__(tc1, ts1)
        self._fieldnames = TimesyncReply.fieldnames
        self.target_system = target_system
        self.target_component = target_component

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.tc1, self.ts1, self.target_system, self.target_component)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class ProtocolVersion(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (300): version, min/max version, spec and library hashes."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = [
        "version",
        "min_version",
        "max_version",
        "spec_version_hash",
        "library_version_hash",
    ]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict = {}
    fieldenums_by_name: dict = {}
    fieldunits_by_name: dict = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(
        self,
        version: int,
        min_version: int,
        max_version: int,
        spec_version_hash=None,
        library_version_hash=None,
    ) -> None:
        super().__init__(ProtocolVersion.id, ProtocolVersion.msgname)
        self._fieldnames = ProtocolVersion.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = list(spec_version_hash or [0] * 8)
        self.library_version_hash = list(library_version_hash or [0] * 8)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            *self.spec_version_hash,
            *self.library_version_hash,
        )
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def protocol_version() -> ProtocolVersion:
    """What PX4 answers (mavlink_main.cpp send_protocol_version): 2.0, min 1.0, max 2.0."""
    return ProtocolVersion(200, 100, 200)
