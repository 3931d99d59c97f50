"""The rectified pair as disparity, points and height use it (from its two CameraInfo)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StereoGeometry:
    """Geometry of a rectified stereo pair.

    Left rectified intrinsics (P), baseline (from the right P), the left R
    (rectified-from-rectilinear; identity by default) and the right principal point column
    (the left one by default: both rectified cameras share it).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    rotation: np.ndarray | None = None
    cx_right: float | None = None

    def __post_init__(self):
        for name in ("fx", "fy", "baseline_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
        rot = np.eye(3) if self.rotation is None else np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
            raise ValueError(f"rotation: not a rotation matrix: {rot.tolist()}")
        object.__setattr__(self, "rotation", rot)
        if self.cx_right is None:
            object.__setattr__(self, "cx_right", self.cx)

    @property
    def projection(self) -> np.ndarray:
        """Return the left rectified projection matrix P (3x4, no baseline term)."""
        return np.array([[self.fx, 0.0, self.cx, 0.0], [0.0, self.fy, self.cy, 0.0], [0.0, 0.0, 1.0, 0.0]])

    def point(self, u: float, v: float, depth: float) -> np.ndarray:
        """Rectified-frame 3D point of pixel (u, v) at depth Z."""
        return np.array([(u - self.cx) * depth / self.fx, (v - self.cy) * depth / self.fy, depth])
