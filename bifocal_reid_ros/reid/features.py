"""Common interface of the re-id feature extractors (LOMO, GOG, an ONNX embedding model).

An extractor maps a batch of RGB crops at its ``input_size`` to one float32 row per crop.
``settings`` holds every parameter that changes the output, as JSON-native values (lists,
not tuples) so that ``json.loads(json.dumps(settings)) == settings``: a trained model
stores it and refuses an extractor whose settings differ, and
``make_extractor(name, **settings)`` rebuilds the same extractor from it.
"""

import importlib
from typing import Protocol, Sequence

import cv2
import numpy as np

GALLERY_SIZE = (128, 48)  # (height, width), VIPeR convention


class FeatureExtractor(Protocol):
    """What every feature extractor offers: a name, its settings, output dimension and input size."""

    name: str  # "lomo" | "gog" | "onnx"
    settings: dict  # everything that changes the output, JSON-native
    dim: int  # output dimension for input_size
    input_size: tuple  # (height, width)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 RGB at input_size -> (N, dim) float32."""
        ...


def check_image(image, name: str = "image") -> None:
    """Raise ValueError unless ``image`` is a non-empty HxWx3 uint8 array."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 RGB, got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {image.shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"{name} is empty: shape {image.shape}")


def check_batch(images, input_size: tuple, name: str = "images") -> None:
    """Raise ValueError unless ``images`` is a non-empty (N, H, W, 3) uint8 batch at input_size."""
    if not isinstance(images, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(images).__name__}")
    if images.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 RGB, got dtype {images.dtype}")
    if images.ndim != 4 or images.shape[3] != 3:
        raise ValueError(f"{name} must have shape (N, H, W, 3), got {images.shape}")
    if images.shape[0] == 0:
        raise ValueError(f"{name} is an empty batch: shape {images.shape}")
    if tuple(images.shape[1:3]) != tuple(input_size):
        raise ValueError(
            f"{name} must be at input_size {tuple(input_size)}, got {tuple(images.shape[1:3])}"
        )


def check_size(size, name: str = "size") -> tuple:
    """Return ``size`` as an (height, width) tuple of positive ints, or raise ValueError."""
    try:
        height, width = (int(v) for v in size)
        exact = all(int(v) == v for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (height, width), got {size!r}") from None
    if not exact or height <= 0 or width <= 0:
        raise ValueError(f"{name} must be two positive integers, got {size!r}")
    return height, width


def setting_list(value, length, name: str) -> list:
    """``value`` as a non-empty list (of ``length`` entries unless None), or ValueError."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValueError(f"{name} must be a list, got {value!r}")
    if len(value) == 0 or (length is not None and len(value) != length):
        raise ValueError(f"{name} must have {length or 'at least 1'} entries, got {value!r}")
    return list(value)


def setting_int(value, name: str) -> int:
    """``value`` as a positive int, or ValueError."""
    try:
        exact = not isinstance(value, bool) and float(value).is_integer()
    except (TypeError, ValueError):
        exact = False
    if not exact or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def setting_float(value, name: str) -> float:
    """``value`` as a positive finite float, or ValueError."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if not np.isfinite(number) or number <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return number


def resample_crop(image: np.ndarray, size=GALLERY_SIZE) -> np.ndarray:
    """Resample a uint8 RGB crop to ``size`` = (height, width).

    Uses cv2.INTER_AREA when shrinking (target no larger than the crop in both
    dimensions: area averaging does not alias) and cv2.INTER_LINEAR when enlarging in
    any dimension. A crop already at ``size`` is returned as an unchanged copy.
    """
    check_image(image)
    height, width = check_size(size)
    if image.shape[:2] == (height, width):
        return image.copy()
    shrinking = height <= image.shape[0] and width <= image.shape[1]
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(image, (width, height), interpolation=interpolation)


_EXTRACTORS = {
    "lomo": ("bifocal_reid_ros.reid.lomo", "LomoExtractor"),
    "gog": ("bifocal_reid_ros.reid.gog", "GogExtractor"),
    "onnx": ("bifocal_reid_ros.reid.onnx_embedding", "OnnxEmbeddingExtractor"),
}
FEATURES = tuple(_EXTRACTORS)  # the feature types, for parameter choices and command lines


def make_extractor(name: str, **settings) -> FeatureExtractor:
    """Build the extractor ``name`` ("lomo", "gog" or "onnx") with ``settings`` over its defaults.

    "onnx" also takes ``model``, the ONNX file's path (reid/onnx_embedding.py).
    """
    if name not in _EXTRACTORS:
        raise ValueError(f"name must be one of {sorted(_EXTRACTORS)}, got {name!r}")
    # Imported on use: the extractor modules import the checks above.
    module, class_name = _EXTRACTORS[name]
    cls = getattr(importlib.import_module(module), class_name)
    unknown = sorted(set(settings) - set(cls.DEFAULTS))
    if unknown:
        raise ValueError(
            f"unknown {name} setting(s) {unknown}; known: {sorted(cls.DEFAULTS)}"
        )
    return cls(**settings)


def extract(extractor: FeatureExtractor, crops: Sequence[np.ndarray]) -> np.ndarray:
    """Resample arbitrary-size uint8 RGB crops to extractor.input_size; (N, dim) float32."""
    crops = list(crops)
    if not crops:
        raise ValueError("crops is empty")
    for index, crop in enumerate(crops):
        check_image(crop, f"crops[{index}]")
    batch = np.stack(
        [resample_crop(crop, extractor.input_size) for crop in crops]
    )
    return extractor(batch)
