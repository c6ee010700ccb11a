"""The MAVLink FTP micro-service, answered as PX4 answers a vehicle with no files, so a ground
station finishes its start-up sequence at once instead of timing out.

PX4's mavlink_ftp.cpp answers every request; a NAK (here FileNotFound for @PARAM/param.pck and
friends) makes MAVProxy and QGroundControl fall back to the PARAM_REQUEST_LIST stream at once.
The mission protocol is mission.py.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["FTP_ERR_FILE_NOT_FOUND", "FTP_ERR_INVALID_SESSION", "FTP_ERR_UNKNOWN_COMMAND", "FTP_NAK",
           "ftp_reply"]

M = mavlink2
Message = mavlink2.MAVLink_message

# mavlink_ftp.h: Opcode and ErrorCode.
FTP_ACK, FTP_NAK = 128, 129
_TERMINATE_SESSION, _RESET_SESSIONS = 1, 2
_NEEDS_FILE = {3, 4, 6, 8, 9, 10, 11, 12, 13, 14}  # list, open, create, remove, mkdir, rmdir, ..., crc32
_NEEDS_SESSION = {5, 7, 15}  # read, write, burst read
FTP_ERR_INVALID_SESSION = 4
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10
_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
_PAYLOAD_LEN = 251


def ftp_reply(msg: Message) -> Message:
    """ACK for session resets, NAK for everything else (there are no files)."""
    payload = bytes(msg.payload)
    seq, session, opcode = _HEADER.unpack_from(payload.ljust(_HEADER.size, b"\0"))[:3]
    if opcode in (_TERMINATE_SESSION, _RESET_SESSIONS):
        reply_opcode, data = FTP_ACK, b""
    elif opcode in _NEEDS_FILE:
        reply_opcode, data = FTP_NAK, bytes([FTP_ERR_FILE_NOT_FOUND])
    elif opcode in _NEEDS_SESSION:
        reply_opcode, data = FTP_NAK, bytes([FTP_ERR_INVALID_SESSION])
    else:
        reply_opcode, data = FTP_NAK, bytes([FTP_ERR_UNKNOWN_COMMAND])
    header = _HEADER.pack((seq + 1) & 0xFFFF, session, reply_opcode, len(data), opcode, 0, 0, 0)
    body = (header + data).ljust(_PAYLOAD_LEN, b"\0")
    return M.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(), list(body))
