"""Frame sources: a V4L2/USB device, a video file, or an image folder/glob.

Every source returns RGB uint8 frames. Start-up problems (missing file, device that does
not open, empty folder) raise ``SourceError``; a frame that cannot be read mid-stream
raises ``FrameReadError`` so the caller can apply its stop/retry policy; the end of a
non-looping stream raises ``EndOfStream``.
"""
import glob
import os
import re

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


class CaptureSource:
    """cv2.VideoCapture on a device index/path or a video file."""

    def __init__(self, spec: str, kind: str, loop: bool):
        self.spec, self.kind, self.loop = spec, kind, loop
        if kind == "video" and not os.path.isfile(spec):
            raise SourceError(f"video file '{spec}' does not exist")
        target = int(spec) if spec.isdigit() else spec
        self._capture = cv2.VideoCapture(target)
        if not self._capture.isOpened():
            raise SourceError(f"{kind} '{spec}' cannot be opened")

    def read(self) -> np.ndarray:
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
        pass


def source_kind(spec: str) -> str:
    """Guess the kind of ``spec``: a number or /dev/video* is a device, a folder or glob images."""
    if spec.isdigit() or re.fullmatch(r"/dev/video\d+", spec):
        return "device"
    if os.path.isdir(spec) or any(c in spec for c in "*?[") or spec.lower().endswith(_IMAGE_SUFFIXES):
        return "images"
    return "video"


def open_source(spec: str, kind: str = "auto", loop: bool = True):
    """Open ``spec`` as a frame source of ``kind`` (one of SOURCE_TYPES)."""
    if not spec:
        raise SourceError("source is empty: give a device index, a video file or an image folder/glob")
    if kind not in SOURCE_TYPES:
        raise SourceError(f"source type '{kind}' is not one of {', '.join(SOURCE_TYPES)}")
    kind = source_kind(spec) if kind == "auto" else kind
    if kind == "images":
        return ImageSource(spec, loop)
    return CaptureSource(spec, kind, loop)
