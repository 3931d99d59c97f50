"""Glue between detections and the gallery, without ROS: crops, descriptors, enrolment rules.

``Matcher`` binds a feature extractor to a distance. With a trained model file (from
``bifocal_train``) descriptors are XQDA embeddings compared by squared Euclidean distance
(the XQDA distance); without one they are the raw features (``lomo`` or ``gog``) compared by
plain Euclidean distance. The gallery's model id names exactly that choice, so a gallery
filled with one matcher is never matched with another.

Crops: a detection box is clipped to the image; a box that is empty, lies wholly outside or
is lower than the minimum height after clipping is rejected with a reason. The probe height
is the clipped box height, i.e. the pixels the descriptor was computed from before
resampling to the extractor's input size.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from bifocal_reid_ros.reid.features import extract, make_extractor, resample_crop
from bifocal_reid_ros.reid.gallery import height_error
from bifocal_reid_ros.reid.model_file import load_model
from bifocal_reid_ros.reid.xqda import euclidean_distance

class CropError(ValueError):
    """A detection or image that cannot be described; the message says why."""


@dataclass(frozen=True)
class Crop:
    track_id: int
    box: tuple[int, int, int, int]  # (x, y, w, h) clipped to the image
    pixels: np.ndarray  # view into the image

    @property
    def probe_height_px(self) -> int:
        return self.box[3]


@dataclass(frozen=True)
class Rejection:
    track_id: int
    box: tuple[int, int, int, int]  # as detected
    reason: str


def crop_box(image: np.ndarray, box, min_height_px: int) -> tuple[int, int, int, int]:
    """``box`` = (x, y, w, h) clipped to ``image``, or CropError when nothing usable is left."""
    x, y, w, h = (int(v) for v in box)
    if w <= 0 or h <= 0:
        raise CropError(f"box {w}x{h} at ({x}, {y}) is empty")
    rows, cols = image.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, cols), min(y + h, rows)
    if x1 <= x0 or y1 <= y0:
        raise CropError(f"box {w}x{h} at ({x}, {y}) is outside the {cols}x{rows} image")
    if y1 - y0 < min_height_px:
        raise CropError(f"crop height {y1 - y0} px is below min_crop_height_px {min_height_px}")
    return x0, y0, x1 - x0, y1 - y0


def crop_detections(image: np.ndarray, detections, min_height_px: int, tracks=None):
    """Crops of ``detections`` [(track_id, box, score)] (only ``tracks`` unless None) and the
    rejected ones: (list[Crop], list[Rejection])."""
    crops, rejected = [], []
    for track_id, box, _score in detections:
        if tracks is not None and track_id not in tracks:
            continue
        try:
            x, y, w, h = crop_box(image, box, min_height_px)
        except CropError as err:
            rejected.append(Rejection(int(track_id), tuple(box), f"track {track_id}: {err}"))
            continue
        crops.append(Crop(int(track_id), (x, y, w, h), image[y:y + h, x:x + w]))
    return crops, rejected


def _file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass
class Matcher:
    """Feature extractor + optional trained metric: crops -> descriptors -> gallery ranking."""

    extractor: object
    model: object = None  # ReidModel or None for plain features
    model_id: str = field(default="")

    @classmethod
    def load(cls, model_path: str = "", feature: str = "lomo") -> Matcher:
        """From a model file, or (empty path) the plain ``feature`` with its default settings."""
        if not model_path:
            extractor = make_extractor(feature)
            settings = json.dumps(extractor.settings, sort_keys=True)
            return cls(extractor, None, f"{extractor.name}+euclidean:{settings}")
        path = Path(model_path).expanduser()
        model = load_model(path)
        extractor = make_extractor(model.feature_name, **model.feature_settings)
        model.check_extractor(extractor)
        # The file's content names the metric: a retrained file at the same path is another model.
        return cls(extractor, model, f"{model.feature_name}+xqda:sha256:{_file_digest(path)}")

    @property
    def dim(self) -> int:
        return self.extractor.dim if self.model is None else self.model.embedding_dim

    @property
    def input_size(self) -> tuple:
        return tuple(self.extractor.input_size)

    def describe(self, crops) -> np.ndarray:
        """Arbitrary-size RGB crops -> (N, dim) float32 descriptors, extracted in one batch."""
        features = extract(self.extractor, crops)
        return features.astype(np.float32) if self.model is None else self.model.embed(features)

    def distance(self, probes, samples) -> np.ndarray:
        return euclidean_distance(probes, samples) if self.model is None else self.model.distance(probes, samples)

    def rank(self, gallery, descriptors, top_k: int):
        """Per descriptor row, up to ``top_k`` (person_id, distance) nearest first."""
        return gallery.match(descriptors, self.distance, top_k)


def thumbnail_png(crop: np.ndarray, size) -> bytes:
    """PNG of an RGB crop at the gallery resolution ``size`` = (height, width)."""
    ok, data = cv2.imencode(".png", cv2.cvtColor(resample_crop(crop, size), cv2.COLOR_RGB2BGR))
    if not ok:
        raise CropError("thumbnail could not be encoded")
    return data.tobytes()


def enroll_height(height: float, sigma: float) -> tuple[tuple[float, float] | None, str | None]:
    """An enrolment request's (height, height_sigma) -> ((height, sigma) or None when not given,
    reason it is refused or None). A height of 0 or NaN means not given."""
    if height == 0 or math.isnan(height):
        if sigma == 0 or math.isnan(sigma):
            return None, None
        return None, f"height_sigma {sigma:g} m given without a height"
    reason = height_error(height, sigma)
    return (None, reason) if reason else ((float(height), float(sigma)), None)


def enroll_request_error(person_id: str, track_id: int | None, num_samples: int, timeout_s: float,
                         num_images: int, max_images: int, height_given: bool = False) -> str | None:
    """Why an enrolment request is malformed, or None; ``track_id`` None: no live track.

    Images and a live track exclude each other; neither, with a height, sets the height of an
    enrolled person.
    """
    if not person_id.strip():
        return f"person_id must not be empty, got {person_id!r}"
    if track_id is None:
        if num_images == 0 and not height_given:
            return "give images or a live track_id (>= 0); got neither"
        if num_images > max_images:
            return f"{num_images} images exceed max_enroll_images {max_images}"
        return None
    if track_id < 0:
        return f"track_id must be >= 0 or TRACK_NONE (use images), got {track_id}"
    if num_images:
        return f"give images or a live track_id, not both (track_id {track_id}, {num_images} images)"
    if not 1 <= num_samples <= max_images:
        return f"num_samples must be in [1, max_enroll_images = {max_images}], got {num_samples}"
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        return f"timeout_s must be a positive number of seconds, got {timeout_s}"
    return None


class TrackCollection:
    """Samples of one live track gathered for an enrolment: at most one per frame."""

    def __init__(self, person_id: str, track_id: int, num_samples: int):
        self.person_id = person_id
        self.track_id, self.num_samples = int(track_id), int(num_samples)
        self.descriptors: list[np.ndarray] = []
        self.thumbnails: list[bytes | None] = []
        self.cancelled = False
        self.height = None  # (height, sigma, measurements): the track's latest filtered stereo height
        self._frames: set = set()

    def cancel(self) -> None:
        """Drop what was gathered (the person was forgotten meanwhile) and take nothing more."""
        self.cancelled = True
        self.descriptors.clear()
        self.thumbnails.clear()
        self.height = None

    def add_height(self, height: float, sigma: float, measurements: int) -> None:
        """The track's filtered height as height_node publishes it; the latest one is kept, as the
        per-track filter has combined every earlier measurement into it."""
        if not self.cancelled:
            self.height = (float(height), float(sigma), int(measurements))

    @property
    def done(self) -> bool:
        return len(self.descriptors) >= self.num_samples

    def add(self, frame_key, descriptor: np.ndarray, thumbnail: bytes | None = None) -> bool:
        """Take the track's sample of frame ``frame_key`` unless full or already sampled; returns done."""
        if not self.cancelled and not self.done and frame_key not in self._frames:
            self._frames.add(frame_key)
            self.descriptors.append(np.asarray(descriptor, dtype=np.float32))
            self.thumbnails.append(thumbnail)
        return self.done
