"""Stereo pairs with ground truth: image files, Middlebury Tsukuba, Middlebury 2014 Motorcycle.

Each loader returns ``(left, right, gt)``: grey uint8 images and float32 ground-truth
disparity with NaN where unknown.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

TSUKUBA_FOLDER = Path("stereo") / "middlebury_tsukuba"


@dataclass(frozen=True)
class StereoSample:
    """A stereo pair with its ground-truth disparity and a search range that covers it."""

    left: np.ndarray
    right: np.ndarray
    gt: np.ndarray
    disparity_range: int  # search range that covers the ground truth (a multiple of 16, >= 32)


def _read_grey(path: Path, name: str) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{name}: no such file: {path}")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{name}: not a readable image: {path}")
    return image


def _range_for(gt: np.ndarray) -> int:
    top = float(np.nanmax(gt)) if np.isfinite(gt).any() else 0.0
    return max(32, 16 * int(np.ceil((top + 1) / 16)))


def load_files(left: Path, right: Path, gt: Path, gt_scale: float = 1.0) -> StereoSample:
    """Load a stereo pair and its ground truth from image files.

    A pair and its ground truth from image files; ``gt`` pixel values / ``gt_scale`` are
    disparities, 0 means unknown (Middlebury v2 convention).
    """
    if not gt_scale > 0:
        raise ValueError(f"gt_scale must be > 0, got {gt_scale}")
    left_img, right_img = _read_grey(Path(left), "left"), _read_grey(Path(right), "right")
    gt_path = Path(gt)
    if not gt_path.is_file():
        raise FileNotFoundError(f"gt: no such file: {gt_path}")
    raw = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"gt: not a readable image: {gt_path}")
    if raw.ndim == 3:
        raw = raw[..., 0]
    if raw.shape != left_img.shape or right_img.shape != left_img.shape:
        raise ValueError(f"image sizes differ: left {left_img.shape}, right {right_img.shape}, gt {raw.shape}")
    disp = raw.astype(np.float32) / np.float32(gt_scale)
    disp[raw == 0] = np.nan
    return StereoSample(left_img, right_img, disp, _range_for(disp))


def load_tsukuba(data_dir: Path) -> StereoSample:
    """Middlebury Tsukuba from ``<data_dir>/stereo/middlebury_tsukuba`` (ground truth x16)."""
    folder = Path(data_dir) / TSUKUBA_FOLDER
    return load_files(folder / "left.bmp", folder / "right.bmp", folder / "disparity_x16.bmp", 16.0)


def load_motorcycle() -> StereoSample:
    """Middlebury 2014 Motorcycle as shipped (downscaled) with scikit-image; unknown = inf."""
    from skimage.data import stereo_motorcycle  # deferred: scikit-image is slow to import

    left, right, gt = stereo_motorcycle()
    gt = np.where(np.isfinite(gt), gt, np.nan).astype(np.float32)
    return StereoSample(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY),
                        gt, _range_for(gt))
