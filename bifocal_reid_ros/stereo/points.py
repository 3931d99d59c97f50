"""Disparity to 3D points in the left rectified optical frame, and PointCloud2-ready packing.

Pinhole stereo: ``Z = fx * B / (d - doffs)`` with ``doffs = cx_left - cx_right`` (zero when
both rectified cameras share the principal point; Middlebury calls ``cx_right - cx_left``
"doffs" and adds it), ``X = (x - cx) Z / fx``, ``Y = (y - cy) Z / fy``. A rectified right
CameraInfo carries the baseline as ``P[0,3] = Tx = -fx * B``. Frames follow REP-103 optical
axes (x right, y down, z forward); units are metres.
"""
from __future__ import annotations

import numpy as np

XYZRGB_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])


def baseline_from_projection(p_right) -> float:
    """Baseline B [m] from the rectified right camera's 3x4 projection matrix (or its 12 values)."""
    p = np.asarray(p_right, dtype=float).reshape(3, 4)
    if p[0, 0] <= 0:
        raise ValueError(f"p_right: P[0,0] (fx) must be > 0, got {p[0, 0]}")
    baseline = -p[0, 3] / p[0, 0]
    if baseline <= 0:
        raise ValueError(f"p_right: P[0,3] = {p[0, 3]} must be negative (Tx = -fx*B) for a right camera")
    return float(baseline)


def _check_intrinsics(fx: float, fy: float, baseline_m: float) -> None:
    for name, value in (("fx", fx), ("fy", fy), ("baseline_m", baseline_m)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def reprojection_matrix(fx: float, fy: float, cx: float, cy: float, baseline_m: float,
                        cx_right: float | None = None) -> np.ndarray:
    """Return the reprojection matrix Q of the rectified pair.

    4x4 Q with ``[X, Y, Z, W]^T = Q [x, y, d, 1]^T`` (divide by W), usable with
    ``cv2.reprojectImageTo3D``; allows fx != fy.
    """
    _check_intrinsics(fx, fy, baseline_m)
    doffs = 0.0 if cx_right is None else cx - cx_right
    return np.array([
        [fy, 0.0, 0.0, -fy * cx],
        [0.0, fx, 0.0, -fx * cy],
        [0.0, 0.0, 0.0, fx * fy],
        [0.0, 0.0, fy / baseline_m, -fy * doffs / baseline_m],
    ])


def disparity_to_points(disparity: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                        baseline_m: float, min_disparity: float = 0.0,
                        cx_right: float | None = None) -> np.ndarray:
    """Turn a disparity image into 3D points.

    (H, W, 3) float32 XYZ [m]; NaN where the disparity is invalid (< ``min_disparity`` or not
    finite) or does not lie in front of the camera.
    """
    _check_intrinsics(fx, fy, baseline_m)
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"disparity: expected an HxW array, got shape {d.shape}")
    doffs = 0.0 if cx_right is None else cx - cx_right
    shifted = d - np.float32(doffs)
    ok = np.isfinite(d) & (d >= min_disparity) & (shifted > 0)
    z = np.full(d.shape, np.nan, np.float32)
    z[ok] = np.float32(fx * baseline_m) / shifted[ok]
    h, w = d.shape
    x = (np.arange(w, dtype=np.float32)[None, :] - np.float32(cx)) * z / np.float32(fx)
    y = (np.arange(h, dtype=np.float32)[:, None] - np.float32(cy)) * z / np.float32(fy)
    return np.stack([x, y, z], axis=-1)


def pack_rgb(image: np.ndarray) -> np.ndarray:
    """Pack colours as PCL does: 0x00RRGGBB as uint32 reinterpreted as float32. Grey images give grey."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"image: expected uint8 pixels, got {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image: expected HxW or HxWx3 (RGB), got shape {img.shape}")
    c = img.astype(np.uint32)
    return ((c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]).view(np.float32)


def points_to_xyzrgb(points: np.ndarray, image: np.ndarray, organized: bool = False) -> np.ndarray:
    """Structured ``XYZRGB_DTYPE`` array for a PointCloud2 (fields x, y, z, rgb; 16 bytes a point).

    ``organized``: keep the (H, W) grid with NaN points (PointCloud2 height H, is_dense False);
    otherwise a 1-D array of the finite points only (height 1, is_dense True).
    """
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise ValueError(f"points: expected HxWx3, got shape {pts.shape}")
    rgb = pack_rgb(image)
    if rgb.shape != pts.shape[:2]:
        raise ValueError(f"image: shape {rgb.shape} differs from points {pts.shape[:2]}")
    cloud = np.empty(pts.shape[:2], XYZRGB_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = pts[..., 0], pts[..., 1], pts[..., 2]
    cloud["rgb"] = rgb
    if organized:
        return cloud
    return cloud[np.isfinite(pts).all(axis=2)]
