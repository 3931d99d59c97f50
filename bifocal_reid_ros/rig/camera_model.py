"""Camera models: Mei unified (omnidirectional), pinhole and equidistant (Kannala-Brandt) fisheye.

* ``mei``: as OpenCV ``cv2.omnidir`` (and Kalibr ``omni-radtan``): the point is put on the
  unit sphere, shifted by ``xi`` along z, projected to the normalised plane, distorted
  (k1, k2, p1, p2) and mapped with K.
* ``pinhole``: as ``cv2.projectPoints``, the special case ``xi = 0`` of the above with
  distortion (k1, k2, p1, p2), (k1, k2, p1, p2, k3) (ROS ``plumb_bob``) or
  (k1, k2, p1, p2, k3, k4, k5, k6) (ROS ``rational_polynomial``).
* ``equidistant``: as ``cv2.fisheye`` (ROS ``equidistant``): the incidence angle theta is
  distorted to ``theta * (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, the image
  radius on the normalised plane; distortion (k1, k2, k3, k4). Unlike cv2.fisheye, angles at
  and beyond 90 deg are imaged too (theta from atan2), as long as the mapping is monotonic.

Camera frames are REP-103 optical frames: x right, y down, z forward.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.polynomial import Polynomial as P

MODELS = ("mei", "pinhole", "equidistant")
# Number of distortion coefficients each model takes, in OpenCV order.
DISTORTION_COEFFICIENTS = {
    "mei": ("k1, k2, p1, p2",),
    "pinhole": ("k1, k2, p1, p2", "k1, k2, p1, p2, k3", "k1, k2, p1, p2, k3, k4, k5, k6"),
    "equidistant": ("k1, k2, k3, k4",),
}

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
    """Intrinsics of one camera: Mei unified model, pinhole (``xi = 0``) or equidistant fisheye."""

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
        if self.model != "mei" and self.xi != 0:
            raise ValueError(f"xi: must be 0 for a {self.model} camera, got {self.xi!r}")
        names = DISTORTION_COEFFICIENTS[self.model]
        lengths = [n.count(",") + 1 for n in names]
        expected = " or ".join(f"[{n}]" for n in names)
        try:
            dist = tuple(self.distortion)
        except TypeError:
            raise ValueError(f"distortion: expected {expected}, got {self.distortion!r}") from None
        if len(dist) not in lengths:
            raise ValueError(f"distortion: the {self.model} model takes {expected}, got {self.distortion!r}")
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
        """Distortion coefficients as a (1, n) array, as cv2.omnidir / cv2.projectPoints / cv2.fisheye take them."""
        return np.array([self.distortion], dtype=np.float64)

    @property
    def central_fx(self) -> float:
        """Horizontal focal length [px] at the image centre (fx / (1 + xi) for Mei)."""
        return self.fx / (1.0 + self.xi)

    @property
    def central_fy(self) -> float:
        """Vertical focal length [px] at the image centre (fy / (1 + xi) for Mei)."""
        return self.fy / (1.0 + self.xi)

    def _radial_polynomials(self):
        """(numerator, denominator) of the radial factor as numpy Polynomials in s = r^2."""
        d = self.distortion + (0.0,) * (8 - len(self.distortion))
        k1, k2, _, _, k3, k4, k5, k6 = d
        return P([1.0, k1, k2, k3]), P([1.0, k4, k5, k6])

    @cached_property  # a polynomial root per call: far too slow for every project()
    def _max_undistorted_r2(self) -> float:
        """Squared normalised radius where radial distortion stops being monotonic (radtan models)."""
        num, den = self._radial_polynomials()
        # d(r * N(s) / D(s))/dr = (N D + 2 s (N' D - N D')) / D^2 with s = r^2; D must stay > 0.
        slope = num * den + P([0.0, 2.0]) * (num.deriv() * den - num * den.deriv())
        return min(_first_positive_root(slope), _first_positive_root(den))

    @cached_property
    def _max_theta(self) -> float:
        """Incidence angle [rad] where the equidistant mapping stops being monotonic (at most pi)."""
        k1, k2, k3, k4 = self.distortion
        # d(theta (1 + k1 t + k2 t^2 + k3 t^3 + k4 t^4))/dtheta with t = theta^2.
        return min(math.sqrt(_first_positive_root(P([1.0, 3 * k1, 5 * k2, 7 * k3, 9 * k4]))), math.pi)

    def _radial(self, r2):
        """Radial factor and its derivative with respect to r^2."""
        num, den = self._radial_polynomials()
        n, d = num(r2), den(r2)
        return n / d, (num.deriv()(r2) * d - n * den.deriv()(r2)) / (d * d)

    # -- projection ---------------------------------------------------------------------
    def _distort(self, x, y):
        p1, p2 = self.distortion[2:4]
        r2 = x * x + y * y
        radial, _ = self._radial(r2)
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def _undistort(self, xd, yd):
        """Invert the radtan distortion by vectorised Newton iterations; NaN where it fails."""
        if not any(self.distortion):
            return xd, yd
        p1, p2 = self.distortion[2:4]
        x, y = xd.copy(), yd.copy()
        for _ in range(_UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            radial, slope = self._radial(r2)
            dradial = 2.0 * slope  # d(radial)/dx = dradial * x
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

    def _theta_distorted(self, theta):
        k1, k2, k3, k4 = self.distortion
        t = theta * theta
        return theta * (1.0 + t * (k1 + t * (k2 + t * (k3 + t * k4))))

    def _project_equidistant(self, pts) -> np.ndarray:
        rho = np.hypot(pts[..., 0], pts[..., 1])
        theta = np.arctan2(rho, pts[..., 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(rho > 0, self._theta_distorted(theta) / rho, 0.0)
        out = np.stack([self.fx * scale * pts[..., 0] + self.cx, self.fy * scale * pts[..., 1] + self.cy], axis=-1)
        out[~((np.linalg.norm(pts, axis=-1) > 0) & (theta < self._max_theta))] = np.nan
        return out

    def _unproject_equidistant(self, xd, yd) -> np.ndarray:
        theta_d = np.hypot(xd, yd)
        theta = theta_d.copy()
        k1, k2, k3, k4 = self.distortion
        for _ in range(_UNDISTORT_ITERATIONS):
            t = theta * theta
            error = self._theta_distorted(theta) - theta_d
            theta = theta - error / (1.0 + t * (3 * k1 + t * (5 * k2 + t * (7 * k3 + t * 9 * k4))))
            if np.nanmax(np.abs(error), initial=0.0) < _UNDISTORT_TOLERANCE:
                break
        bad = ~(np.abs(self._theta_distorted(theta) - theta_d) < 1e-9) | ~(theta < self._max_theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(theta_d > 0, np.sin(theta) / theta_d, 1.0)
        rays = np.stack([scale * xd, scale * yd, np.cos(theta)], axis=-1)
        rays[bad] = np.nan
        return rays

    def project(self, points) -> np.ndarray:
        """Camera-frame points (..., 3) -> pixels (..., 2); NaN where the model cannot image them."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape[-1:] != (3,):
            raise ValueError(f"points: expected shape (N, 3), got {pts.shape}")
        if self.model == "equidistant":
            return self._project_equidistant(pts)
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
        if self.model == "equidistant":
            return self._unproject_equidistant(xd, yd).reshape(pix.shape[:-1] + (3,))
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


def _first_positive_root(poly) -> float:
    """Smallest positive real root of a numpy Polynomial, inf if none."""
    roots = poly.trim().roots() if poly.trim().degree() > 0 else []
    positive = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
    return min(positive) if positive else math.inf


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
