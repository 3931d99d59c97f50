"""Header stamps read and shifted in serialised (CDR) messages, without deserialising them.

A message whose first field is a std_msgs/Header carries its stamp right after the 4-byte
CDR encapsulation header: int32 sec, then uint32 nanosec, in the byte order the
encapsulation names (second byte 1: little endian, 0: big endian).
"""
from __future__ import annotations

import struct

_STAMP_OFFSET = 4
_NS = 1_000_000_000


def starts_with_header(msg_class) -> bool:
    """Whether instances of the generated message class begin with a std_msgs/Header."""
    fields = list(msg_class.get_fields_and_field_types().values())
    return bool(fields) and fields[0] == "std_msgs/Header"


def _layout(raw) -> str:
    if len(raw) < _STAMP_OFFSET + 8:
        raise ValueError(f"message of {len(raw)} bytes is too short for a header stamp")
    return "<iI" if raw[1] == 1 else ">iI"


def header_stamp_ns(raw) -> int:
    """Return the header stamp of a serialised message, in nanoseconds."""
    sec, nanosec = struct.unpack_from(_layout(raw), raw, _STAMP_OFFSET)
    return sec * _NS + nanosec


def shift_header_stamp(raw, offset_ns: int) -> bytes:
    """Return a copy of the serialised message with its header stamp moved by ``offset_ns``."""
    sec, nanosec = divmod(header_stamp_ns(raw) + offset_ns, _NS)
    stamp = struct.pack(_layout(raw), sec, nanosec)
    view = memoryview(raw)
    # One copy of the payload (an image is megabytes), straight into the immutable result.
    return b"".join((view[:_STAMP_OFFSET], stamp, view[_STAMP_OFFSET + len(stamp):]))
