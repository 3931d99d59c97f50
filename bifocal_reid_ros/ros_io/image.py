"""sensor_msgs/Image <-> numpy without cv_bridge.

Receiving is zero-copy (a numpy view on the message buffer) unless the data must be
byte-swapped; publishing copies the array once into an ``array.array`` because assigning
an ndarray to ``msg.data`` makes rclpy iterate element by element (~100x slower).
"""
import array
import sys

import cv2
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
    # Raw camera encodings: published as the camera delivers them (as ROS camera drivers do)
    # and decoded by the consumers that need colour (``decoded``).
    "bayer_rggb8": (np.uint8, 1),
    "bayer_bggr8": (np.uint8, 1),
    "bayer_gbrg8": (np.uint8, 1),
    "bayer_grbg8": (np.uint8, 1),
    "yuv422": (np.uint8, 2),       # UYVY byte order (sensor_msgs)
    "uyvy": (np.uint8, 2),
    "yuv422_yuy2": (np.uint8, 2),  # YUYV byte order
    "yuyv": (np.uint8, 2),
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


class ReusableImage:
    """An outgoing Image whose pixel buffer is reused frame after frame.

    rclpy copies ``msg.data`` while ``publish()`` runs, so the next frame may be written
    into the same buffer: callers render straight into ``pixels()`` (e.g. ``cv2.remap(...,
    dst=...)``) and publish ``message()``, with no per-frame allocation and no extra copy.
    """

    def __init__(self, encoding: str):
        self.dtype, self.channels = _layout(encoding)
        self.encoding = encoding
        self._msg = Image(encoding=encoding, is_bigendian=int(_HOST_BIG_ENDIAN))
        self._view = None

    def pixels(self, height: int, width: int) -> np.ndarray:
        """Writable (H, W[, C]) view of the buffer, reallocated only when the size changes."""
        if self._view is None or self._view.shape[:2] != (height, width):
            itemsize = np.dtype(self.dtype).itemsize
            self._msg.height, self._msg.width = height, width
            self._msg.step = width * self.channels * itemsize
            self._msg.data = array.array("B", bytes(self._msg.step * height))
            shape = (height, width) if self.channels == 1 else (height, width, self.channels)
            # The view must be taken on the message's own buffer: the setter may copy.
            self._view = np.frombuffer(self._msg.data, dtype=self.dtype).reshape(shape)
        return self._view

    def message(self, header) -> Image:
        """Return the buffer's message with ``header`` set."""
        self._msg.header = header
        return self._msg


# OpenCV names a Bayer pattern by the second row's second and third pixels, so ROS's
# bayer_rggb8 (first row R G) is OpenCV's BayerBG (as cv_bridge maps them).
_BAYER = {"bayer_rggb8": "BG", "bayer_bggr8": "RG", "bayer_gbrg8": "GR", "bayer_grbg8": "GB"}
_YUV = {"yuv422": "UYVY", "uyvy": "UYVY", "yuv422_yuy2": "YUY2", "yuyv": "YUY2"}
RAW_ENCODINGS = (*_BAYER, *_YUV)

# Colour conversions between the 8-bit encodings (source, destination) -> cv2 code.
_CONVERSIONS = {
    ("rgb8", "mono8"): cv2.COLOR_RGB2GRAY, ("bgr8", "mono8"): cv2.COLOR_BGR2GRAY,
    ("rgba8", "mono8"): cv2.COLOR_RGBA2GRAY, ("bgra8", "mono8"): cv2.COLOR_BGRA2GRAY,
    ("rgb8", "bgr8"): cv2.COLOR_RGB2BGR, ("bgr8", "rgb8"): cv2.COLOR_BGR2RGB,
    ("mono8", "rgb8"): cv2.COLOR_GRAY2RGB, ("mono8", "bgr8"): cv2.COLOR_GRAY2BGR,
    ("rgba8", "rgb8"): cv2.COLOR_RGBA2RGB, ("bgra8", "rgb8"): cv2.COLOR_BGRA2RGB,
    ("bgra8", "bgr8"): cv2.COLOR_BGRA2BGR, ("rgba8", "bgr8"): cv2.COLOR_RGBA2BGR,
    **{(ros, target): getattr(cv2, f"COLOR_Bayer{cv}2{code}")
       for ros, cv in _BAYER.items() for target, code in (("rgb8", "RGB"), ("bgr8", "BGR"), ("mono8", "GRAY"))},
    **{(ros, target): getattr(cv2, f"COLOR_YUV2{code}_{cv}")
       for ros, cv in _YUV.items() for target, code in (("rgb8", "RGB"), ("bgr8", "BGR"), ("mono8", "GRAY"))},
}


def _mosaic(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """Return the Bayer frame a colour camera with ``encoding``'s filter pattern takes of ``rgb``."""
    pattern = encoding[len("bayer_"):-1]  # bayer_rggb8 -> "rggb": rows 0 and 1, columns 0 and 1
    out = np.empty(rgb.shape[:2], np.uint8)
    for i, colour in enumerate(pattern):
        out[i // 2::2, i % 2::2] = rgb[i // 2::2, i % 2::2, "rgb".index(colour)]
    return out


def convert_encoding(pixels: np.ndarray, source: str, target: str) -> np.ndarray:
    """``pixels`` of encoding ``source`` as ``target`` (the same array when they agree)."""
    if source == target or {source, target} <= {"mono8", "8UC1"}:
        return pixels
    if source == "rgb8" and target in _BAYER:  # what a camera delivers: simulated frames as raw ones
        return _mosaic(pixels, target)
    try:
        return cv2.cvtColor(pixels, _CONVERSIONS[(source, target)])
    except KeyError:
        raise ImageConversionError(f"Image.encoding '{source}' cannot be converted to '{target}'") from None


def encodings_from(source: str) -> tuple[str, ...]:
    """Return the encodings ``convert_encoding`` makes from ``source`` (``source`` first)."""
    return (source, *(target for s, target in _CONVERSIONS if s == source), *(_BAYER if source == "rgb8" else ()))


COLOUR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", *RAW_ENCODINGS)


def rgb_pixels(msg: Image) -> np.ndarray:
    """(H, W, 3) uint8 RGB pixels of a colour Image (raw camera encodings decoded).

    Raises ImageConversionError for a malformed image or one without colour (grey, depth):
    colour is not guessed.
    """
    pixels = image_to_array(msg)  # an unknown encoding or a bad layout is named as such
    if msg.encoding not in COLOUR_ENCODINGS:
        raise ImageConversionError(f"Image.encoding '{msg.encoding}' has no colour "
                                   f"(colour encodings: {', '.join(COLOUR_ENCODINGS)})")
    return convert_encoding(pixels, msg.encoding, "rgb8")


def decoded(pixels: np.ndarray, encoding: str) -> tuple[np.ndarray, str]:
    """Return pixels a consumer can process.

    Pixels a consumer can process: raw camera encodings (Bayer, YUV 4:2:2) become rgb8,
    everything else is returned as is.
    """
    if encoding in RAW_ENCODINGS:
        return convert_encoding(pixels, encoding, "rgb8"), "rgb8"
    return pixels, encoding
