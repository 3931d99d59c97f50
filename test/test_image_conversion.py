"""sensor_msgs/Image <-> numpy for every supported encoding, through real serialisation."""
import array

import cv2
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image

from bifocal_reid_ros.ros_io.image import (ENCODINGS, ImageConversionError, ReusableImage, array_to_image,
                                           convert_encoding, decoded, image_to_array)

RNG = np.random.default_rng(7)


def _random_pixels(encoding, height=5, width=7):
    dtype, channels = ENCODINGS[encoding]
    shape = (height, width) if channels == 1 else (height, width, channels)
    if np.dtype(dtype).kind == "f":
        return RNG.normal(size=shape).astype(dtype)
    return RNG.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True).astype(dtype)


@pytest.mark.parametrize("encoding", sorted(ENCODINGS))
def test_round_trip_through_serialisation(encoding):
    pixels = _random_pixels(encoding)
    wire = serialize_message(array_to_image(pixels, encoding))
    received = deserialize_message(wire, Image)
    assert received.encoding == encoding
    back = image_to_array(received)
    assert back.dtype == pixels.dtype and back.shape == pixels.shape
    np.testing.assert_array_equal(back, pixels)


def test_receive_is_zero_copy():
    msg = deserialize_message(serialize_message(array_to_image(_random_pixels("rgb8"), "rgb8")), Image)
    view = image_to_array(msg)
    assert not view.flags.owndata
    msg.data[0] = (int(msg.data[0]) + 1) % 256  # the view sees the message's own buffer
    assert view[0, 0, 0] == msg.data[0]


def _padded_message(pixels, encoding, pad, big_endian):
    """An Image with ``pad`` bytes after every row, written independently of the converter."""
    dtype = pixels.dtype.newbyteorder(">" if big_endian else "<")
    rows = pixels.astype(dtype).reshape(pixels.shape[0], -1).view(np.uint8)
    padded = np.concatenate([rows, np.full((rows.shape[0], pad), 0xAB, np.uint8)], axis=1)
    msg = Image(height=pixels.shape[0], width=pixels.shape[1], encoding=encoding,
                is_bigendian=int(big_endian), step=padded.shape[1])
    msg.data = array.array("B", padded.tobytes())
    return msg


@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "mono16", "16UC1", "32FC1", "rgba8"])
@pytest.mark.parametrize("big_endian", [False, True])
def test_step_padding_and_byte_order(encoding, big_endian):
    pixels = _random_pixels(encoding, 4, 6)
    msg = _padded_message(pixels, encoding, pad=10, big_endian=big_endian)
    back = image_to_array(msg)
    np.testing.assert_array_equal(back, pixels)
    assert back.dtype.isnative


def test_published_message_is_dense_and_host_order():
    pixels = _random_pixels("mono16", 3, 4)
    msg = array_to_image(pixels, "mono16")
    assert msg.step == 4 * 2 and len(msg.data) == 3 * 4 * 2
    assert msg.is_bigendian == int(np.little_endian is False)
    non_contiguous = _random_pixels("rgb8", 6, 8)[:, ::2]
    np.testing.assert_array_equal(image_to_array(array_to_image(non_contiguous, "rgb8")), non_contiguous)


@pytest.mark.parametrize("mutate, field", [
    (lambda m: setattr(m, "encoding", "nv12"), "encoding"),
    (lambda m: setattr(m, "step", 5), "step"),
    (lambda m: setattr(m, "height", 9), "data"),
    (lambda m: setattr(m, "width", 0), "empty"),
])
def test_bad_messages_name_the_field(mutate, field):
    msg = array_to_image(_random_pixels("rgb8", 4, 6), "rgb8")
    mutate(msg)
    with pytest.raises(ImageConversionError, match=field):
        image_to_array(msg)


def test_bad_arrays_are_rejected():
    with pytest.raises(ImageConversionError, match="dtype"):
        array_to_image(np.zeros((2, 2), np.float64), "32FC1")
    with pytest.raises(ImageConversionError, match="channel"):
        array_to_image(np.zeros((2, 2, 3), np.uint8), "mono8")
    with pytest.raises(ImageConversionError, match="not supported"):
        array_to_image(np.zeros((2, 2), np.uint8), "jpeg")


def test_reusable_image_publishes_what_was_written():
    out = ReusableImage("mono16")
    for value in (7, 300):
        view = out.pixels(3, 4)
        view[:] = value
        back = image_to_array(deserialize_message(serialize_message(out.message(Image().header)), Image))
        np.testing.assert_array_equal(back, np.full((3, 4), value, np.uint16))
    assert out.pixels(5, 2).shape == (5, 2)


def test_convert_encoding():
    rgb = _random_pixels("rgb8")
    np.testing.assert_array_equal(convert_encoding(rgb, "rgb8", "bgr8"), rgb[..., ::-1])
    grey = convert_encoding(rgb, "rgb8", "mono8")
    expected = np.round(rgb @ np.array([0.299, 0.587, 0.114]))
    assert np.abs(grey.astype(float) - expected).max() <= 1
    assert convert_encoding(grey, "mono8", "mono8") is grey
    with pytest.raises(ImageConversionError, match="32FC1"):
        convert_encoding(_random_pixels("32FC1"), "32FC1", "mono8")


# Where each colour sits in the 2x2 cell of a Bayer pattern, read from the encoding's name
# (sensor_msgs: first row, then second row).
_CELL = {"r": 0, "g": 1, "b": 2}


@pytest.mark.parametrize("encoding", ["bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8"])
def test_bayer_debayers_to_the_mosaiced_colour(encoding):
    colour = np.array([200, 120, 40], np.uint8)
    letters = encoding[len("bayer_"):-1]
    mosaic = np.zeros((8, 10), np.uint8)
    for i, letter in enumerate(letters):
        mosaic[i // 2::2, i % 2::2] = colour[_CELL[letter]]
    rgb, out = decoded(mosaic, encoding)
    assert out == "rgb8" and rgb.shape == (8, 10, 3)
    np.testing.assert_allclose(rgb[2:-2, 2:-2].reshape(-1, 3), np.tile(colour, (24, 1)), atol=1)
    assert abs(int(convert_encoding(mosaic, encoding, "mono8")[4, 4]) - 0.299 * 200 - 0.587 * 120 - 0.114 * 40) <= 2


@pytest.mark.parametrize("encoding", ["bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8"])
def test_rgb_mosaics_as_a_camera_of_that_pattern_takes_it(encoding):
    # Each 2x2 cell holds the colour the pattern's letter names, at the letter's place.
    rgb = np.zeros((6, 8, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 200, 120, 40
    mosaic = convert_encoding(rgb, "rgb8", encoding)
    assert mosaic.shape == (6, 8) and mosaic.dtype == np.uint8
    for i, letter in enumerate(encoding[len("bayer_"):-1]):
        assert np.all(mosaic[i // 2::2, i % 2::2] == rgb[0, 0, _CELL[letter]]), (encoding, i, letter)
    # A smooth image comes back through the camera's decoding within a grey level or two.
    smooth = cv2.resize(_random_pixels("rgb8")[:4, :4], (40, 32), interpolation=cv2.INTER_CUBIC)
    back, _ = decoded(convert_encoding(smooth, "rgb8", encoding), encoding)
    assert np.abs(back[4:-4, 4:-4].astype(int) - smooth[4:-4, 4:-4]).mean() < 3


@pytest.mark.parametrize("encoding, order", [("yuv422", "UYVY"), ("uyvy", "UYVY"),
                                             ("yuv422_yuy2", "YUYV"), ("yuyv", "YUYV")])
def test_yuv422_decodes_in_its_byte_order(encoding, order):
    # BT.601 studio swing for an orange: Y 145, U 54, V 200 -> RGB about (249, 135, 31).
    planes = {"Y": 145, "U": 54, "V": 200}
    packed = np.array([planes[c] for c in order], np.uint8)  # two pixels per 4 bytes
    pixels = np.tile(packed, (4, 3)).reshape(4, 6, 2)
    rgb, out = decoded(pixels, encoding)
    assert out == "rgb8" and rgb.shape == (4, 6, 3)
    y, u, v = 145 - 16, 54 - 128, 200 - 128
    expected = [1.164 * y + 1.596 * v, 1.164 * y - 0.392 * u - 0.813 * v, 1.164 * y + 2.017 * u]
    np.testing.assert_allclose(rgb[1, 2], np.clip(expected, 0, 255), atol=3)


def test_decoded_keeps_processable_encodings():
    grey = _random_pixels("mono8")
    assert decoded(grey, "mono8") == (grey, "mono8")
