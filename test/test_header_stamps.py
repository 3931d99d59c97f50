"""Header stamps read and moved in serialised messages (real rclpy CDR), as the bag player restamps loops."""
import struct

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image

from bifocal_reid_ros.bags.header_stamps import header_stamp_ns, shift_header_stamp, starts_with_header


def image(sec, nanosec):
    msg = Image(height=2, width=3, encoding="mono8", step=3, data=bytes(range(6)))
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = sec, nanosec, "cam"
    return msg


def test_shift_moves_only_the_stamp_and_carries_into_seconds():
    raw = serialize_message(image(5, 999_999_999))
    assert header_stamp_ns(raw) == 5_999_999_999
    moved = deserialize_message(shift_header_stamp(raw, 2), Image)
    assert (moved.header.stamp.sec, moved.header.stamp.nanosec) == (6, 1)
    assert moved.header.frame_id == "cam" and bytes(moved.data) == bytes(range(6)) and moved.width == 3
    back = deserialize_message(shift_header_stamp(raw, -1_000_000_000), Image)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (4, 999_999_999)


def test_big_endian_encapsulation_and_short_messages():
    raw = b"\x00\x00\x00\x00" + struct.pack(">iI", 7, 3) + b"rest"
    assert header_stamp_ns(raw) == 7_000_000_003
    assert header_stamp_ns(shift_header_stamp(raw, 10)) == 7_000_000_013
    assert shift_header_stamp(raw, 10)[12:] == b"rest"
    with pytest.raises(ValueError, match="too short"):
        header_stamp_ns(b"\x00\x01\x00\x00\x01")


def test_which_types_start_with_a_header():
    assert starts_with_header(Image)
    assert not starts_with_header(Clock)  # its first field is a builtin_interfaces/Time
