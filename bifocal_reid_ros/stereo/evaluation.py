"""Disparity accuracy against ground truth (Middlebury conventions).

Ground truth is float with NaN where unknown. bad-N is the percentage of ALL known
ground-truth pixels whose estimate is off by more than N px, an invalid estimate counting as
bad; ``mae`` is the mean absolute error over pixels with both a valid estimate and ground
truth; ``density`` the percentage of known ground-truth pixels with a valid estimate.
"""
from __future__ import annotations

import cv2
import numpy as np


def _prepare(disparity, gt, min_disparity: float):
    d = np.asarray(disparity, dtype=np.float32)
    g = np.asarray(gt, dtype=np.float32)
    if d.shape != g.shape:
        raise ValueError(f"disparity: shape {d.shape} differs from ground truth {g.shape}")
    known = np.isfinite(g)
    if not known.any():
        raise ValueError("gt: no known ground-truth pixel")
    valid = np.isfinite(d) & (d >= min_disparity)
    return d, g, known, valid


def bad_n(disparity, gt, n: float, min_disparity: float = 0.0) -> float:
    """Percent of known ground-truth pixels with |d - gt| > n or an invalid d."""
    d, g, known, valid = _prepare(disparity, gt, min_disparity)
    good = valid & known & (np.abs(d - g) <= n)
    return 100.0 * (1.0 - good.sum() / known.sum())


def mae(disparity, gt, min_disparity: float = 0.0) -> float:
    """Mean |d - gt| over pixels with a valid estimate and known ground truth (NaN if none)."""
    d, g, known, valid = _prepare(disparity, gt, min_disparity)
    both = valid & known
    return float(np.abs(d[both] - g[both]).mean()) if both.any() else float("nan")


def density(disparity, gt, min_disparity: float = 0.0) -> float:
    """Percent of known ground-truth pixels that have a valid estimate."""
    _, _, known, valid = _prepare(disparity, gt, min_disparity)
    return 100.0 * (valid & known).sum() / known.sum()


def evaluate(disparity, gt, min_disparity: float = 0.0) -> dict[str, float]:
    """bad1, bad2, bad4 [%], mae [px], density [%]."""
    return {
        "bad1": bad_n(disparity, gt, 1.0, min_disparity),
        "bad2": bad_n(disparity, gt, 2.0, min_disparity),
        "bad4": bad_n(disparity, gt, 4.0, min_disparity),
        "mae": mae(disparity, gt, min_disparity),
        "density": density(disparity, gt, min_disparity),
    }


def textbook_sgbm(left: np.ndarray, right: np.ndarray, min_disparity: int,
                  disparity_range: int) -> np.ndarray:
    """Return a textbook cv2.StereoSGBM for comparison.

    Plain cv2.StereoSGBM with the usual settings (5x5 block, P1 = 8*w^2, P2 = 32*w^2, full
    SGBM mode, uniqueness 10, speckle 100/2, disp12 1), for comparison; invalid = min - 1.
    """
    w = 5
    sgbm = cv2.StereoSGBM.create(min_disparity, disparity_range, w, 8 * w * w, 32 * w * w,
                                 1, 63, 10, 100, 2, cv2.STEREO_SGBM_MODE_SGBM)
    return sgbm.compute(left, right).astype(np.float32) / 16.0
