"""Synthetic stereo data with known answers: shifted textures, person boxes, depth noise (eq. 1)."""
from __future__ import annotations

import cv2
import numpy as np

from bifocal_reid_ros.stereo.points import disparity_to_points

WIDTH, HEIGHT = 1936, 1216


def synthetic_pair(width: int, height: int, shift: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Return a synthetic stereo pair of known disparity.

    Random texture (blurred noise) and the same texture shifted so that d = shift everywhere
    except the leftmost ``shift`` columns, which the right view does not see.
    """
    rng = np.random.default_rng(seed)
    noise = rng.random((height, width + shift)).astype(np.float32) * 255
    texture = cv2.GaussianBlur(noise, (0, 0), 1.0).astype(np.uint8)
    left = np.ascontiguousarray(texture[:, :width])
    right = np.ascontiguousarray(texture[:, shift:shift + width])  # x_right = x_left - shift
    return left, right


def person_boxes(width: int, height: int, count: int = 3, box_height: int = 300,
                 box_width: int = 120) -> list[tuple[int, int, int, int]]:
    """``count`` person boxes spread over the image (a 1.75 m person at ~5 m is ~300 px tall)."""
    xs = np.linspace(0.2 * width, 0.8 * width, count)
    ys = np.linspace(0.2 * height, 0.6 * height, count)
    return [(int(x - box_width / 2), int(y), int(x + box_width / 2), int(y + box_height)) for x, y in zip(xs, ys)]


def depth_noise_check(depth_m: float = 5.0, sigma_m: float = 0.25, focal_px: float = 853.0,
                      baseline_m: float = 0.21, size: tuple[int, int] = (400, 300), seed: int = 0) -> dict:
    """Check the depth-noise model (eq. 1) on a fronto-parallel plane.

    Fronto-parallel plane at ``depth_m``: disparity f*B/Z plus Gaussian noise sigma_m, turned
    back into points; the measured spread of Z against sigma_Z = Z^2 / (f B) * sigma_m (eq. 1).
    ``relative_error`` = |measured / predicted - 1| (first-order model, so it grows with
    sigma_m / d).
    """
    if depth_m <= 0 or sigma_m <= 0:
        raise ValueError(f"depth_m and sigma_m must be > 0, got {depth_m}, {sigma_m}")
    width, height = size
    rng = np.random.default_rng(seed)
    d_true = focal_px * baseline_m / depth_m
    disp = (d_true + rng.normal(0.0, sigma_m, (height, width))).astype(np.float32)
    pts = disparity_to_points(disp, focal_px, focal_px, width / 2, height / 2, baseline_m)
    z = pts[..., 2][np.isfinite(pts[..., 2])]
    measured = float(np.std(z))
    predicted = depth_m ** 2 / (focal_px * baseline_m) * sigma_m
    return {
        "depth_m": depth_m, "sigma_m_px": sigma_m, "disparity_px": d_true,
        "sigma_z_measured_m": measured, "sigma_z_predicted_m": predicted,
        "mean_z_m": float(np.mean(z)), "relative_error": abs(measured / predicted - 1.0),
    }
