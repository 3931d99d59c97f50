"""Mei unified (omnidirectional) and pinhole camera models with radtan distortion.

Projection follows OpenCV ``cv2.omnidir`` (and Kalibr ``omni-radtan``): the point is put on
the unit sphere, shifted by ``xi`` along z, projected to the normalised plane, distorted
(k1, k2, p1, p2) and mapped with K. A pinhole is the special case ``xi = 0``.
Camera frames are REP-103 optical frames: x right, y down, z forward.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MODELS = ("mei", "pinhole")

# Newton iterations for inverting the distortion; converges in < 10 for sane lenses.
_UNDISTORT_ITERATIONS = 20
_UNDISTORT_TOLERANCE = 1e-12


def _check_finite(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return value


def _check_size(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name}: must be > 0, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one camera: Mei unified model (``xi > 0``) or pinhole (``xi = 0``)."""

    model: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple = (0.0, 0.0, 0.0, 0.0)
    xi: float = 0.0
    frame_id: str = ""

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"model: must be one of {', '.join(MODELS)}, got {self.model!r}")
        set_ = object.__setattr__
        set_(self, "width", _check_size("width", self.width))
        set_(self, "height", _check_size("height", self.height))
        for name in ("fx", "fy", "cx", "cy", "xi"):
            set_(self, name, _check_finite(name, getattr(self, name)))
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        if self.xi < 0:
            raise ValueError(f"xi: must be >= 0, got {self.xi!r}")
        if self.model == "pinhole" and self.xi != 0:
            raise ValueError(f"xi: must be 0 for a pinhole camera, got {self.xi!r}")
        try:
            dist = tuple(self.distortion)
        except TypeError:
            raise ValueError(f"distortion: expected 4 numbers, got {self.distortion!r}") from None
        if len(dist) != 4:
            raise ValueError(f"distortion: expected 4 numbers (k1, k2, p1, p2), got {self.distortion!r}")
        set_(self, "distortion", tuple(_check_finite("distortion", d) for d in dist))
        if not isinstance(self.frame_id, str):
            raise ValueError(f"frame_id: expected a string, got {self.frame_id!r}")

    # -- matrices -----------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:
        """Distortion (k1, k2, p1, p2) as a (1, 4) array, the shape cv2.omnidir expects."""
        return np.array([self.distortion], dtype=np.float64)

    @property
    def central_fx(self) -> float:
        """Horizontal focal length [px] at the image centre (fx / (1 + xi) for Mei)."""
        return self.fx / (1.0 + self.xi)

    @property
    def central_fy(self) -> float:
        """Vertical focal length [px] at the image centre (fy / (1 + xi) for Mei)."""
        return self.fy / (1.0 + self.xi)

    @property
    def _max_undistorted_r2(self) -> float:
        """Squared normalised radius where radial distortion stops being monotonic."""
        k1, k2 = self.distortion[:2]
        # d(r * (1 + k1 r^2 + k2 r^4))/dr = 1 + 3 k1 s + 5 k2 s^2 with s = r^2.
        roots = np.roots([5.0 * k2, 3.0 * k1, 1.0]) if (k1 or k2) else []
        positive = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
        return min(positive) if positive else math.inf

    # -- projection ---------------------------------------------------------------------
    def _distort(self, x, y):
        k1, k2, p1, p2 = self.distortion
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def _undistort(self, xd, yd):
        """Invert the radtan distortion by vectorised Newton iterations; NaN where it fails."""
        if not any(self.distortion):
            return xd, yd
        k1, k2, p1, p2 = self.distortion
        x, y = xd.copy(), yd.copy()
        for _ in range(_UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            radial = 1.0 + k1 * r2 + k2 * r2 * r2
            dradial = 2.0 * k1 + 4.0 * k2 * r2  # d(radial)/dx = dradial * x
            ex, ey = self._distort(x, y)
            ex, ey = ex - xd, ey - yd
            a = radial + dradial * x * x + 2.0 * p1 * y + 6.0 * p2 * x
            b = dradial * x * y + 2.0 * p1 * x + 2.0 * p2 * y
            d = radial + dradial * y * y + 6.0 * p1 * y + 2.0 * p2 * x
            det = a * d - b * b
            with np.errstate(divide="ignore", invalid="ignore"):
                x = x - (d * ex - b * ey) / det
                y = y - (a * ey - b * ex) / det
            if np.nanmax(np.abs(ex) + np.abs(ey), initial=0.0) < _UNDISTORT_TOLERANCE:
                break
        ex, ey = self._distort(x, y)
        bad = ~(np.hypot(ex - xd, ey - yd) < 1e-9) | ~(x * x + y * y < self._max_undistorted_r2)
        x[bad] = np.nan
        y[bad] = np.nan
        return x, y

    def project(self, points) -> np.ndarray:
        """Camera-frame points (..., 3) -> pixels (..., 2); NaN where the model cannot image them."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape[-1:] != (3,):
            raise ValueError(f"points: expected shape (N, 3), got {pts.shape}")
        norm = np.linalg.norm(pts, axis=-1)
        # Mei images a point when z/|X| > -xi (xi <= 1) or > -1/xi (xi > 1); pinhole: z > 0.
        limit = self.xi if self.xi <= 1.0 else 1.0 / self.xi
        with np.errstate(divide="ignore", invalid="ignore"):
            denom = pts[..., 2] / norm + self.xi
            x = pts[..., 0] / norm / denom
            y = pts[..., 1] / norm / denom
        valid = (norm > 0) & (pts[..., 2] > -limit * norm) & (x * x + y * y < self._max_undistorted_r2)
        xd, yd = self._distort(x, y)
        out = np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=-1)
        out[~valid] = np.nan
        return out

    def unproject(self, pixels) -> np.ndarray:
        """Pixels (..., 2) -> unit rays (..., 3) in the camera frame; NaN outside the model."""
        pix = np.asarray(pixels, dtype=np.float64)
        if pix.shape[-1:] != (2,):
            raise ValueError(f"pixels: expected shape (N, 2), got {pix.shape}")
        xd = np.atleast_1d((pix[..., 0] - self.cx) / self.fx)
        yd = np.atleast_1d((pix[..., 1] - self.cy) / self.fy)
        x, y = self._undistort(xd, yd)
        r2 = x * x + y * y
        disc = 1.0 + (1.0 - self.xi * self.xi) * r2
        with np.errstate(invalid="ignore"):
            factor = (self.xi + np.sqrt(disc)) / (r2 + 1.0)
        rays = np.stack([factor * x, factor * y, factor - self.xi], axis=-1)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        return rays.reshape(pix.shape[:-1] + (3,))

    # -- derived figures ----------------------------------------------------------------
    def contains(self, pixels) -> np.ndarray:
        """Boolean mask: pixel lies inside the image (pixel centres at integer coordinates)."""
        pix = np.asarray(pixels, dtype=np.float64)
        u, v = pix[..., 0], pix[..., 1]
        return (u >= -0.5) & (u <= self.width - 0.5) & (v >= -0.5) & (v <= self.height - 0.5)

    def field_of_view_deg(self, max_incidence_deg: float | None = None) -> tuple[float, float]:
        """(horizontal, vertical) opening angle through the principal point [deg].

        Measured on the image row/column through (cx, cy) over the pixels the model can
        unproject (may exceed 180 deg for Mei); ``max_incidence_deg`` additionally drops rays
        farther than that from the optical axis, e.g. 90 for a 180 deg fisheye lens.
        """
        u = np.linspace(-0.5, self.width - 0.5, 4 * self.width + 1)
        v = np.linspace(-0.5, self.height - 0.5, 4 * self.height + 1)
        row = self.unproject(np.stack([u, np.full_like(u, self.cy)], axis=-1))
        col = self.unproject(np.stack([np.full_like(v, self.cx), v], axis=-1))
        if max_incidence_deg is not None:
            cos_limit = math.cos(math.radians(_positive("max_incidence_deg", max_incidence_deg)))
            row[row[:, 2] < cos_limit] = np.nan
            col[col[:, 2] < cos_limit] = np.nan
        h = np.arctan2(row[:, 0], row[:, 2])
        w = np.arctan2(col[:, 1], col[:, 2])
        return (math.degrees(np.nanmax(h) - np.nanmin(h)), math.degrees(np.nanmax(w) - np.nanmin(w)))

    def working_distance_m(self, person_height_px: float = 128.0, person_height_m: float = 1.75) -> float:
        """Depth at which a person of ``person_height_m`` is ``person_height_px`` tall at the centre."""
        return working_distance_m(self.central_fy, person_height_px, person_height_m)


def focal_px(focal_mm: float, pixel_pitch_um: float) -> float:
    """Focal length in pixels from millimetres and the pixel pitch in micrometres."""
    return _positive("focal_mm", focal_mm) * 1000.0 / _positive("pixel_pitch_um", pixel_pitch_um)


def working_distance_m(focal_length_px: float, person_height_px: float = 128.0,
                       person_height_m: float = 1.75) -> float:
    """DESIGN section 3: ``Z = f * h_pW / (h_pI * p)`` with f / p given as pixels."""
    return (_positive("focal_length_px", focal_length_px) * _positive("person_height_m", person_height_m)
            / _positive("person_height_px", person_height_px))


def _positive(name: str, value) -> float:
    value = _check_finite(name, value)
    if value <= 0:
        raise ValueError(f"{name}: must be > 0, got {value!r}")
    return value
