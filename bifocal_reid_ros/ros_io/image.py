"""sensor_msgs/Image <-> numpy without cv_bridge.

Receiving is zero-copy (a numpy view on the message buffer) unless the data must be
byte-swapped; publishing copies the array once into an ``array.array`` because assigning
an ndarray to ``msg.data`` makes rclpy iterate element by element (~100x slower).
"""
import array
import sys

import numpy as np
from sensor_msgs.msg import Image

# encoding -> (numpy dtype, channels), as in sensor_msgs/image_encodings.hpp
ENCODINGS = {
    "mono8": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "rgba8": (np.uint8, 4),
    "bgra8": (np.uint8, 4),
    "8UC1": (np.uint8, 1),
    "8UC3": (np.uint8, 3),
    "16UC1": (np.uint16, 1),
    "32FC1": (np.float32, 1),
}
_HOST_BIG_ENDIAN = sys.byteorder == "big"


class ImageConversionError(ValueError):
    """An Image message (or array) that cannot be converted; the message names the field."""


def _layout(encoding):
    try:
        return ENCODINGS[encoding]
    except KeyError:
        raise ImageConversionError(
            f"Image.encoding '{encoding}' is not supported (supported: {', '.join(ENCODINGS)})"
        ) from None


def image_to_array(msg: Image) -> np.ndarray:
    """Return an (H, W) or (H, W, C) view of ``msg.data`` in native byte order."""
    dtype, channels = _layout(msg.encoding)
    itemsize = np.dtype(dtype).itemsize
    row_bytes = msg.width * channels * itemsize
    if msg.height == 0 or msg.width == 0:
        raise ImageConversionError(f"Image is empty: width={msg.width}, height={msg.height}")
    if msg.step < row_bytes:
        raise ImageConversionError(
            f"Image.step {msg.step} is smaller than width*channels*bytes = "
            f"{msg.width}*{channels}*{itemsize} = {row_bytes} for encoding '{msg.encoding}'"
        )
    size = len(msg.data)
    if size < msg.step * msg.height:
        raise ImageConversionError(
            f"Image.data has {size} bytes, expected step*height = {msg.step}*{msg.height} = "
            f"{msg.step * msg.height}"
        )
    raw = np.frombuffer(msg.data, dtype=np.uint8, count=msg.step * msg.height)
    # Slicing off row padding keeps a strided view; viewing the contiguous last axis as a
    # wider dtype is allowed on such views, so nothing is copied.
    wire = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    pixels = raw.reshape(msg.height, msg.step)[:, :row_bytes].view(wire)
    if wire != np.dtype(dtype):
        pixels = pixels.astype(np.dtype(dtype))
    shape = (msg.height, msg.width) if channels == 1 else (msg.height, msg.width, channels)
    return pixels.reshape(shape)


def array_to_image(pixels: np.ndarray, encoding: str, header=None) -> Image:
    """Build an Image (dense rows, host byte order) from an array matching ``encoding``."""
    dtype, channels = _layout(encoding)
    if pixels.dtype != dtype:
        raise ImageConversionError(
            f"array dtype {pixels.dtype} does not match encoding '{encoding}' ({np.dtype(dtype)})"
        )
    got_channels = 1 if pixels.ndim == 2 else (pixels.shape[2] if pixels.ndim == 3 else -1)
    if got_channels != channels or pixels.size == 0:
        raise ImageConversionError(
            f"array shape {pixels.shape} does not fit encoding '{encoding}' ({channels} channel(s))"
        )
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(pixels.shape[0]), int(pixels.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = int(_HOST_BIG_ENDIAN)
    msg.step = msg.width * channels * pixels.dtype.itemsize
    buffer = array.array("B")
    buffer.frombytes(np.ascontiguousarray(pixels).data.cast("B"))
    msg.data = buffer
    return msg
