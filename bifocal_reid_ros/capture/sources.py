"""Frame sources: a V4L2/USB device, a video file, or an image folder/glob.

Every source returns RGB uint8 frames. Start-up problems (missing file, device that does
not open, empty folder) raise ``SourceError``; a frame that cannot be read mid-stream
raises ``FrameReadError`` so the caller can apply its stop/retry policy; the end of a
non-looping stream raises ``EndOfStream``.
"""
import glob
import os
import re
from dataclasses import dataclass

import cv2
import numpy as np

SOURCE_TYPES = ("auto", "device", "video", "images")
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")


class SourceError(ValueError):
    """A source that cannot be opened; names the source."""


class FrameReadError(RuntimeError):
    """One frame could not be read; the stream may continue."""


class EndOfStream(Exception):
    """A non-looping source has no more frames."""


def _to_rgb(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
    if frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class DeviceSettings:
    """What a UVC / V4L2 device is asked for; 0 or "" leaves the device's own choice."""

    width: int = 0
    height: int = 0
    frame_rate: float = 0.0
    fourcc: str = ""

    def requested(self) -> str:
        """Return the requested size, rate and fourcc as text, for messages."""
        parts = [f"{self.width}x{self.height}" if self.width and self.height else "",
                 f"{self.frame_rate:g} Hz" if self.frame_rate else "", self.fourcc]
        return ", ".join(p for p in parts if p)


class CaptureSource:
    """cv2.VideoCapture on a device index/path or a video file.

    ``settings`` are requested from the device (OpenCV's V4L2 backend); a device may deliver
    something else (a video file delivers what it holds), so the caller compares the frames
    with what it needs and names ``requested`` in its message.
    """

    def __init__(self, spec: str, kind: str, loop: bool, settings: DeviceSettings | None = None):
        self.spec, self.kind, self.loop = spec, kind, loop
        if kind == "video" and not os.path.isfile(spec):
            raise SourceError(f"video file '{spec}' does not exist")
        target = int(spec) if spec.isdigit() else spec
        self._capture = cv2.VideoCapture(target)
        if not self._capture.isOpened():
            raise SourceError(f"{kind} '{spec}' cannot be opened")
        self.requested = ""
        if settings is not None:
            self._request(settings)

    def _request(self, s: DeviceSettings) -> None:
        if s.fourcc:
            # The format first: it decides which sizes and rates the device offers.
            self._capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*s.fourcc))
        if s.width and s.height:
            self._capture.set(cv2.CAP_PROP_FRAME_WIDTH, s.width)
            self._capture.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height)
        if s.frame_rate:
            self._capture.set(cv2.CAP_PROP_FPS, s.frame_rate)
        self.requested = s.requested()

    def read(self) -> np.ndarray:
        """Return the next frame as RGB; a video restarts when ``loop`` is set.

        Raises EndOfStream at the end of a video that does not loop, FrameReadError when no frame could be read.
        """
        ok, frame = self._capture.read()
        if not ok and self.kind == "video":
            if not self.loop:
                raise EndOfStream(self.spec)
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._capture.read()
        if not ok or frame is None:
            raise FrameReadError(f"{self.kind} '{self.spec}': frame could not be read")
        return _to_rgb(frame)

    def close(self):
        """Release the capture."""
        self._capture.release()


class ImageSource:
    """Sorted image files from a folder or a glob pattern."""

    def __init__(self, spec: str, loop: bool):
        self.spec, self.loop = spec, loop
        if os.path.isdir(spec):
            files = [os.path.join(spec, f) for f in os.listdir(spec)]
        else:
            files = glob.glob(spec)
        self.files = sorted(f for f in files if f.lower().endswith(_IMAGE_SUFFIXES))
        if not self.files:
            raise SourceError(f"image source '{spec}' matches no image files")
        self._index = 0

    def read(self) -> np.ndarray:
        """Return the next image file's pixels; the files restart when ``loop`` is set.

        Raises EndOfStream after the last file when not looping, FrameReadError for an unreadable or non-8-bit file.
        """
        if self._index >= len(self.files):
            if not self.loop:
                raise EndOfStream(self.spec)
            self._index = 0
        path = self.files[self._index]
        self._index += 1
        frame = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if frame is None or frame.dtype != np.uint8:
            raise FrameReadError(f"image '{path}' is unreadable or not 8-bit")
        return _to_rgb(frame)

    def close(self):
        """Do nothing: no file stays open."""
        pass


def source_kind(spec: str) -> str:
    """Guess the kind of ``spec``: a number or /dev/video* is a device, a folder or glob images."""
    if spec.isdigit() or re.fullmatch(r"/dev/video\d+", spec):
        return "device"
    if os.path.isdir(spec) or any(c in spec for c in "*?[") or spec.lower().endswith(_IMAGE_SUFFIXES):
        return "images"
    return "video"


def open_source(spec: str, kind: str = "auto", loop: bool = True, settings: DeviceSettings | None = None):
    """Open ``spec`` as a frame source of ``kind``.

    Open ``spec`` as a frame source of ``kind`` (one of SOURCE_TYPES); ``settings`` go to
    devices and video files (a file ignores them, like a device that cannot comply).
    """
    if not spec:
        raise SourceError("source is empty: give a device index, a video file or an image folder/glob")
    if kind not in SOURCE_TYPES:
        raise SourceError(f"source type '{kind}' is not one of {', '.join(SOURCE_TYPES)}")
    kind = source_kind(spec) if kind == "auto" else kind
    if kind == "images":
        return ImageSource(spec, loop)
    return CaptureSource(spec, kind, loop, settings)
