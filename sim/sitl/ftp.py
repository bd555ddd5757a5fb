"""MAVLink FTP (FILE_TRANSFER_PROTOCOL), the part a ground station touches at connection.

Ground stations try to fetch the parameter file (``@PARAM/param.pck``) or component
metadata over FTP first and wait seconds for an answer before falling back to the
parameter protocol. This vehicle has no file system, so it answers at once, with
PX4's payload layout and error codes (``mavlink_ftp.h``):

- ResetSessions, TerminateSession: ACK (there is nothing to close);
- OpenFileRO, ListDirectory, CreateFile, ... on any path: NAK FailErrno, errno ENOENT
  (what PX4 answers for a missing file);
- an unknown opcode: NAK UnknownCommand.

The reply's sequence number is the request's + 1 and ``req_opcode`` echoes the
request, so clients match it; the same request again gets the same answer.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst, pad, offset
PAYLOAD_LEN = 251

OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_LIST_DIRECTORY = 3
OP_OPEN_FILE_RO = 4
OP_READ_FILE = 5
OP_CREATE_FILE = 6
OP_WRITE_FILE = 7
OP_REMOVE_FILE = 8
OP_CREATE_DIRECTORY = 9
OP_REMOVE_DIRECTORY = 10
OP_OPEN_FILE_WO = 11
OP_TRUNCATE_FILE = 12
OP_RENAME = 13
OP_CALC_FILE_CRC32 = 14
OP_BURST_READ_FILE = 15
RSP_ACK = 128
RSP_NAK = 129

ERR_FAIL_ERRNO = 2
ERR_INVALID_SESSION = 4
ERR_UNKNOWN_COMMAND = 7
ENOENT = 2

_FILE_OPS = {
    OP_LIST_DIRECTORY,
    OP_OPEN_FILE_RO,
    OP_CREATE_FILE,
    OP_REMOVE_FILE,
    OP_CREATE_DIRECTORY,
    OP_REMOVE_DIRECTORY,
    OP_OPEN_FILE_WO,
    OP_TRUNCATE_FILE,
    OP_RENAME,
    OP_CALC_FILE_CRC32,
}
_SESSION_OPS = {OP_READ_FILE, OP_WRITE_FILE, OP_BURST_READ_FILE}


def ftp_reply(request: bytes) -> bytes | None:
    """The reply payload for one request payload (None if it is too short to answer)."""
    if len(request) < HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, offset = HEADER.unpack_from(request)
    if opcode in (RSP_ACK, RSP_NAK):
        return None  # a reply, not a request
    if opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
        head = HEADER.pack((seq + 1) & 0xFFFF, session, RSP_ACK, 0, opcode, 0, 0, 0)
        data = b""
    else:
        if opcode in _FILE_OPS:
            data = bytes([ERR_FAIL_ERRNO, ENOENT])
        elif opcode in _SESSION_OPS:
            data = bytes([ERR_INVALID_SESSION])
        else:
            data = bytes([ERR_UNKNOWN_COMMAND])
        head = HEADER.pack((seq + 1) & 0xFFFF, session, RSP_NAK, len(data), opcode, 0, 0, offset)
    return (head + data).ljust(PAYLOAD_LEN, b"\x00")


def ftp_message(msg) -> mavlink.MAVLink_file_transfer_protocol_message | None:
    """FILE_TRANSFER_PROTOCOL reply to ``msg`` addressed to its sender, or None."""
    reply = ftp_reply(bytes(msg.payload))
    if reply is None:
        return None
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)
    )
