"""Stereo height of a detected person: head top and foot point from its box and disparity.

Frames: the disparity lies in the rectified left image, a distortion-free pinhole whose
frame is the rectilinear optical frame rotated by ``rotation`` (the rectified CameraInfo R,
rectified-from-rectilinear); both rectified images share the principal point, so
``Z = f B / d``. Boxes arrive in the raw rectilinear image and are mapped into the rectified
image through the raw camera model. Pixel centres sit at integer coordinates, so a box of
rows y .. y + h - 1 has its top edge at y - 0.5 and its bottom edge at y + h - 0.5; the head
top and the foot are those edges at the box's centre column.

The torso's depth is the median disparity of the valid pixels in a central torso band
(never one pixel; the band avoids background in the box corners and the thin head and
legs), after dropping values more than 3 scaled MADs from a first median. That is the
torso's front surface: the person's vertical axis lies ``TORSO_HALF_DEPTH_M`` further along
the horizontal line of sight. Head and foot are where the rays through the box's top and
bottom edge meet the vertical plane through that axis, facing the camera (not at the
torso's camera depth: on a pitched camera the head is nearer along the optical axis than
the torso, by 0.45 m at 45 deg). The head point's signed distance from the ground plane is the
crown's height; the ground comes from the mounting (height, pitch) or from a plane fitted to
ground disparities below the box (RANSAC, then least squares, in (u, v, d) space where a 3D
plane is linear and the noise is the disparity's own).

The reported height is the stature (barefoot, standing, as a person states it): the crown's
height less ``crown_over_stature_m`` (default ``CROWN_OVER_STATURE_M``, 1.8 cm), what a box
that bounds a walking person includes beyond the stature: hair over the skull (0-4 cm, mean
2 cm) and shoe soles (1.5-3.5 cm, mean 2.5 cm), less the mean drop of the pelvis while the
legs swing +-20 deg (L (1 - J0(20 deg)) = 2.7 cm for a 0.91 m leg; the head bobs 0-5 cm). Those
are the body model's ranges (sim/body.py, where the articulated people are built from them);
standing people carry 4.5 cm, the rigid cylinder of the ideal simulator 0.

sigma per measurement: eq. (1) sigma_Z at the person's depth, eq. (3) sigma_Y at the head
row, eq. (4) with the pitch of the rectified axis toward the ground; a fitted plane adds
its own least-squares uncertainty propagated to the head. Eq. (4) treats the sigma_Z part
of sigma_Y as independent of the sin(beta) sigma_Z term: exact for a level camera,
approximate (by the cross term 2 sin(beta) cos(beta) (y - ppy)/f sigma_Z^2) when pitched.
The foot point's 3x3 covariance is eqs. (1)-(3) with their correlations (rig/precision.py
point_covariance: sigma_m on the disparity, sigma_row_px on both pixel axes of the foot).

``systematic_sigma`` per measurement: what every frame of a rig shares and no filter averages
away, the mounting's calibration uncertainty (``mounting_height_sigma_m``; the pitch's,
``mounting_pitch_sigma_deg``, times the head's horizontal distance: 0.3 deg is 2.6 cm at
5 m). The mounting ground only; a fitted plane's own uncertainty is in ``sigma``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..rectify.boxes import rectified_boxes
from ..rig.camera_model import CameraModel
from ..rig.precision import depth_sigma, height_sigma, lateral_sigma, point_covariance
from ..rig.rig import Mounting
from ..stereo.geometry import StereoGeometry

# Torso band as fractions of the box: rows 20-60 % from the top, the central half of the columns.
TORSO_ROWS = (0.2, 0.6)
TORSO_COLS = (0.25, 0.75)
# Torso front to the body's vertical axis [m]: half an adult's chest depth (0.2-0.3 m) and
# about the simulated articulated torso's radius (0.16 m, sim/body.py).
TORSO_HALF_DEPTH_M = 0.15
# Crown of a walking person's box over the stature [m] (module doc): hair 0.02 + soles 0.025 - gait drop 0.027.
CROWN_OVER_STATURE_M = 0.018
OUTLIER_MADS = 3.0
MAD_TO_SIGMA = 1.4826
# Ground sampled for the plane fit: below the box, half a box height deep, the box width
# widened by one box width on each side.
GROUND_DEPTH = 0.5
GROUND_WIDEN = 1.0
RANSAC_ITERATIONS = 64
RANSAC_INLIER_SIGMAS = 3.0


class HeightError(ValueError):
    """A box that gives no height measurement; the message says why."""


@dataclass(frozen=True)
class GroundPlane:
    """Points X (rectified frame) at height ``normal . X + offset`` above the ground.

    ``covariance``: of the (u, v, d) plane coefficients when fitted, else None (exact).
    """

    normal: np.ndarray
    offset: float
    coefficients: np.ndarray | None = None
    covariance: np.ndarray | None = None

    def height(self, point: np.ndarray) -> float:
        """Return the signed height [m] of ``point`` above the plane."""
        return float(self.normal @ point + self.offset)

    @property
    def pitch_deg(self) -> float:
        """Pitch of the optical axis toward the ground (eq. 4's beta)."""
        return math.degrees(math.asin(float(np.clip(-self.normal[2], -1.0, 1.0))))


def mounting_ground(mounting: Mounting, rotation) -> GroundPlane:
    """Ground plane of a rig at ``mounting`` in the rectified frame rotated by ``rotation``.

    The rectilinear camera pitched down by beta sees world up as (0, -cos beta, -sin beta).
    """
    b = math.radians(mounting.pitch_deg)
    up = np.asarray(rotation, dtype=np.float64).reshape(3, 3) @ np.array([0.0, -math.cos(b), -math.sin(b)])
    return GroundPlane(up, mounting.height_m)


def _plane_from_coefficients(coefficients: np.ndarray, geometry: StereoGeometry) -> tuple[np.ndarray, float]:
    """(N, fB) with N . X = fB the 3D plane of d = a u + b v + c (un-normalised)."""
    a, b, c = coefficients
    g = geometry
    return np.array([a * g.fx, b * g.fy, a * g.cx + b * g.cy + c]), g.fx * g.baseline_m


def fit_ground(window: np.ndarray, origin: tuple[int, int], geometry: StereoGeometry, min_disparity: float,
               sigma_m: float, min_pixels: int, rng: np.random.Generator) -> GroundPlane:
    """Fit the ground plane to a disparity window.

    Ground plane from the valid pixels of a disparity ``window`` whose top-left pixel is
    ``origin`` (u, v) in the image: RANSAC for d = a u + b v + c with inliers within 3 sigma_m,
    then least squares. The covariance assumes independent pixel errors of sigma_m.
    """
    v, u = np.nonzero(np.isfinite(window) & (window >= min_disparity))
    if len(u) < min_pixels:
        raise HeightError(f"{len(u)} valid ground pixels below the box, need {min_pixels}")
    d = window[v, u].astype(np.float64)
    design = np.stack([u + origin[0], v + origin[1], np.ones_like(u)], axis=1).astype(np.float64)
    threshold = RANSAC_INLIER_SIGMAS * max(sigma_m, 1e-3)
    best = None
    for _ in range(RANSAC_ITERATIONS):
        sample = rng.choice(len(u), 3, replace=False)
        try:
            coef = np.linalg.solve(design[sample], d[sample])
        except np.linalg.LinAlgError:
            continue
        inliers = np.abs(design @ coef - d) < threshold
        if best is None or inliers.sum() > best.sum():
            best = inliers
    if best is None or best.sum() < min_pixels:
        raise HeightError(f"ground fit: {0 if best is None else int(best.sum())} inlier pixels, need {min_pixels}")
    a_in, d_in = design[best], d[best]
    coef, *_ = np.linalg.lstsq(a_in, d_in, rcond=None)
    covariance = sigma_m ** 2 * np.linalg.inv(a_in.T @ a_in)
    normal, f_b = _plane_from_coefficients(coef, geometry)
    if normal[1] <= 0:  # the ground's normal must point up, i.e. against image y (down)
        raise HeightError("ground fit: the fitted plane is not below the camera")
    norm = np.linalg.norm(normal)
    # N . X = fB holds on the ground and the camera (X = 0) is above it: height = (fB - N . X) / |N|.
    return GroundPlane(-normal / norm, f_b / norm, coef, covariance)


def _plane_height_variance(plane: GroundPlane, geometry: StereoGeometry, point: np.ndarray) -> float:
    """Variance of the point's height from the fitted plane's coefficient covariance."""
    if plane.covariance is None:
        return 0.0
    normal, f_b = _plane_from_coefficients(plane.coefficients, geometry)
    norm = np.linalg.norm(normal)
    h = (f_b - normal @ point) / norm
    dh_dn = -(point + h * normal / norm) / norm
    g = geometry
    dn_dcoef = np.array([[g.fx, 0.0, 0.0], [0.0, g.fy, 0.0], [g.cx, g.cy, 1.0]])
    jac = dn_dcoef.T @ dh_dn
    return float(jac @ plane.covariance @ jac)


@dataclass(frozen=True)
class HeightMeasurement:
    """One frame's height measurement of a person.

    One frame's height [m] and sigma [m]; head and foot points in the rectilinear frame, the
    body axis' depth there (``distance``), the foot's covariance [m^2] there too.
    """

    height: float
    sigma: float
    head: np.ndarray
    foot: np.ndarray
    distance: float
    valid_pixels: int
    foot_covariance: np.ndarray | None = None
    systematic_sigma: float = 0.0


def robust_disparity(disparity: np.ndarray, box, min_disparity: float, min_pixels: int) -> tuple[float, int]:
    """(median disparity of the torso band after MAD outlier rejection, pixels used).

    ``box``: (x0, y0, x1, y1) edges in the disparity image.
    """
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    rows = slice(max(0, round(y0 + TORSO_ROWS[0] * h)), round(y0 + TORSO_ROWS[1] * h))
    cols = slice(max(0, round(x0 + TORSO_COLS[0] * w)), round(x0 + TORSO_COLS[1] * w))
    band = disparity[rows, cols]
    values = band[np.isfinite(band) & (band >= min_disparity)]
    if values.size < min_pixels:
        raise HeightError(f"{values.size} valid disparity pixels in the torso band, need {min_pixels}")
    median = np.median(values)
    mad = np.median(np.abs(values - median))
    kept = values[np.abs(values - median) <= OUTLIER_MADS * MAD_TO_SIGMA * mad]
    return float(np.median(kept)), int(kept.size)


def _horizontal_sight(point: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Return the unit horizontal direction from the camera (the origin) toward ``point``."""
    flat = point - (point @ up) * up
    norm = np.linalg.norm(flat)
    if norm < 1e-9:
        raise HeightError("the torso is straight below the camera: no line of sight to its axis")
    return flat / norm


def body_axis_point(surface: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Return the point of the body's vertical axis behind the torso's front ``surface`` point (camera frame)."""
    return surface + TORSO_HALF_DEPTH_M * _horizontal_sight(surface, up)


def on_vertical_plane(geometry: StereoGeometry, u: float, v: float, axis_point: np.ndarray,
                      up: np.ndarray) -> np.ndarray:
    """Return where the ray of pixel (u, v) meets the vertical plane through ``axis_point``, facing the camera.

    HeightError when the ray runs parallel to the plane or meets it behind the camera.
    """
    normal = _horizontal_sight(axis_point, up)
    ray = geometry.point(u, v, 1.0)
    along = float(ray @ normal)
    t = float(axis_point @ normal) / along if abs(along) > 1e-9 else -1.0
    if t <= 0:
        raise HeightError(f"the ray of pixel ({u:.1f}, {v:.1f}) does not reach the person's vertical plane")
    return t * ray


@dataclass(frozen=True)
class HeightSettings:
    """Settings of the height estimator: sigmas, ground model, minimum valid pixels, crown over stature."""

    sigma_m_px: float = 0.5      # matching sigma of the box's disparity [px]
    sigma_row_px: float = 1.0    # localisation sigma of the head row [px] (eq. 3's sigma_y)
    ground: str = "mounting"     # "mounting" or "plane"
    min_valid_pixels: int = 30
    crown_over_stature_m: float = CROWN_OVER_STATURE_M  # box top over the stature (module doc)
    mounting_height_sigma_m: float = 0.01   # calibration sigma of the mounting height [m]
    mounting_pitch_sigma_deg: float = 0.3   # and of its pitch [deg]


class HeightEstimator:
    """Height measurements of person boxes given in the raw ``camera`` (rectilinear) image."""

    GROUND_MODELS = ("mounting", "plane")

    def __init__(self, camera: CameraModel, mounting: Mounting, settings: HeightSettings = HeightSettings(),
                 seed: int = 0):
        if settings.ground not in self.GROUND_MODELS:
            raise ValueError(f"ground: must be one of {', '.join(self.GROUND_MODELS)}, got {settings.ground!r}")
        if not abs(settings.crown_over_stature_m) <= 0.2:
            raise ValueError(f"crown_over_stature_m: must be within [-0.2, 0.2], got {settings.crown_over_stature_m!r}")
        if not (settings.mounting_height_sigma_m >= 0 and settings.mounting_pitch_sigma_deg >= 0):
            raise ValueError("mounting_height_sigma_m, mounting_pitch_sigma_deg: must be >= 0, got "
                             f"{settings.mounting_height_sigma_m!r}, {settings.mounting_pitch_sigma_deg!r}")
        self.camera, self.mounting, self.settings = camera, mounting, settings
        self.rng = np.random.default_rng(seed)

    def rectified_box(self, box_xywh, geometry: StereoGeometry, width: int, height: int):
        """Edges (x0, y0, x1, y1) of a raw ``(x, y, w, h)`` box in the rectified image."""
        x, y, w, h = box_xywh
        if w <= 0 or h <= 0:
            raise HeightError(f"box {tuple(box_xywh)} is empty")
        if x < 0 or y < 0 or x + w > self.camera.width or y + h > self.camera.height:
            raise HeightError(f"box {tuple(box_xywh)} leaves the {self.camera.width}x{self.camera.height} image")
        edges = (x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5)
        mapped = rectified_boxes([edges], self.camera, geometry.rotation, geometry.projection, width, height)
        if not mapped:
            raise HeightError(f"box {tuple(box_xywh)} lies outside the rectified image")
        x0, y0, x1, y1 = mapped[0]
        # A box cut by the rectified image border has lost the head or the feet.
        if x0 <= 0 or y0 <= 0 or x1 >= width or y1 >= height:
            raise HeightError(f"box {tuple(box_xywh)} touches the rectified image border: person not whole")
        return mapped[0]

    def ground(self, disparity: np.ndarray, geometry: StereoGeometry, box, min_disparity: float) -> GroundPlane:
        """Return the ground plane under ``box``: from the mounting, or fitted to the disparity below the box.

        HeightError when the ground cannot be fitted (too few valid or inlier pixels, a plane not below the camera).
        """
        if self.settings.ground == "mounting":
            return mounting_ground(self.mounting, geometry.rotation)
        x0, y0, x1, y1 = box
        w, h = x1 - x0, y1 - y0
        rows = slice(round(y1), round(y1 + GROUND_DEPTH * h))
        cols = slice(max(0, round(x0 - GROUND_WIDEN * w)), round(x1 + GROUND_WIDEN * w))
        return fit_ground(disparity[rows, cols], (cols.start, rows.start), geometry, min_disparity,
                          self.settings.sigma_m_px, self.settings.min_valid_pixels, self.rng)

    def measure(self, disparity: np.ndarray, geometry: StereoGeometry, box_xywh,
                min_disparity: float = 0.0) -> HeightMeasurement:
        """Height of the person in raw box ``box_xywh``; HeightError says why there is none."""
        rows, cols = disparity.shape
        box = self.rectified_box(box_xywh, geometry, cols, rows)
        d, used = robust_disparity(disparity, box, min_disparity, self.settings.min_valid_pixels)
        if d <= 0:
            raise HeightError(f"torso disparity {d:.3f} px is not positive (person at infinity)")
        plane = self.ground(disparity, geometry, box, min_disparity)
        x0, y0, x1, y1 = box
        u = 0.5 * (x0 + x1)
        surface = geometry.point(u, y0 + 0.5 * sum(TORSO_ROWS) * (y1 - y0), geometry.fx * geometry.baseline_m / d)
        axis = body_axis_point(surface, plane.normal)
        head = on_vertical_plane(geometry, u, y0, axis, plane.normal)
        foot = on_vertical_plane(geometry, u, y1, axis, plane.normal)
        depth = float(axis[2])
        s = self.settings
        sigma_z = depth_sigma(depth, geometry.fx, geometry.baseline_m, s.sigma_m_px)
        sigma_y = lateral_sigma(y0 - geometry.cy, depth, geometry.fy, sigma_z, s.sigma_row_px)
        variance = float(height_sigma(plane.pitch_deg, sigma_z, sigma_y)) ** 2
        variance += _plane_height_variance(plane, geometry, head)
        systematic = 0.0
        if s.ground == "mounting":
            # A pitch error tilts the ground about the camera: heights move by the horizontal distance.
            lever = float(np.linalg.norm(head - (head @ plane.normal) * plane.normal))
            systematic = math.hypot(s.mounting_height_sigma_m, lever * math.radians(s.mounting_pitch_sigma_deg))
        foot_covariance = point_covariance(u, y1, depth, geometry.fx, geometry.baseline_m, s.sigma_m_px,
                                           geometry.cx, geometry.cy, s.sigma_row_px, s.sigma_row_px)
        back = geometry.rotation.T  # rectified -> rectilinear frame
        return HeightMeasurement(plane.height(head) - s.crown_over_stature_m, math.sqrt(variance), back @ head,
                                 back @ foot, float((back @ axis)[2]), used, back @ foot_covariance @ back.T,
                                 systematic)


@dataclass(frozen=True)
class TrackHeight:
    """Filtered height of one track.

    Filtered height of one track; head, foot (and its covariance) and distance are the latest
    measurement's.
    """

    track_id: int
    height: float
    sigma: float
    count: int
    head: np.ndarray
    foot: np.ndarray
    distance: float
    stamp: float
    foot_covariance: np.ndarray | None = None


class HeightFilter:
    """Per track, the inverse-variance weighted mean of its measurements.

    sigma^2 = 1 / sum(1 / sigma_i^2) + s^2: the first part shrinks as 1/sqrt(n) only if the
    measurements' errors are independent (SGM errors of a person standing still repeat from
    frame to frame, so then it is optimistic); s, the same weighted mean of the measurements'
    ``systematic_sigma``, does not shrink: those errors are one draw shared by every frame (the
    mounting's calibration). Stored as a gallery height, the track's sigma therefore holds both.
    Tracks not measured for ``max_age_s`` are forgotten (a reused track id must not inherit
    another person's height).
    """

    def __init__(self, max_age_s: float):
        if not max_age_s > 0:
            raise ValueError(f"max_age_s: must be > 0, got {max_age_s!r}")
        self.max_age_s = max_age_s
        self._sums: dict[int, tuple[float, float, float]] = {}
        self._tracks: dict[int, TrackHeight] = {}

    def update(self, track_id: int, stamp: float, m: HeightMeasurement) -> TrackHeight:
        """Add measurement ``m`` of ``track_id`` taken at ``stamp`` [s]."""
        previous = self._tracks.get(track_id)
        if previous is not None and stamp <= previous.stamp:
            raise HeightError(f"track {track_id}: stamp {stamp:.9f} s is not after its last {previous.stamp:.9f} s")
        if not (math.isfinite(m.height) and math.isfinite(m.sigma) and m.sigma > 0):
            raise HeightError(f"track {track_id}: measurement height {m.height} sigma {m.sigma} is not usable")
        if previous is not None and stamp - previous.stamp > self.max_age_s:
            self.forget(track_id)
        weight_sum, weighted, systematic = self._sums.get(track_id, (0.0, 0.0, 0.0))
        weight = 1.0 / m.sigma ** 2
        weight_sum, weighted = weight_sum + weight, weighted + weight * m.height
        systematic += weight * m.systematic_sigma
        self._sums[track_id] = (weight_sum, weighted, systematic)
        count = 1 if track_id not in self._tracks else self._tracks[track_id].count + 1
        sigma = math.sqrt(1.0 / weight_sum + (systematic / weight_sum) ** 2)
        track = TrackHeight(track_id, weighted / weight_sum, sigma, count, m.head, m.foot, m.distance, stamp,
                            m.foot_covariance)
        self._tracks[track_id] = track
        return track

    def forget(self, track_id: int) -> None:
        """Drop the filtered height of ``track_id``."""
        self._sums.pop(track_id, None)
        self._tracks.pop(track_id, None)

    def expire(self, stamp: float) -> list[int]:
        """Forget the tracks last measured more than ``max_age_s`` before ``stamp``; their ids."""
        old = [t for t, track in self._tracks.items() if stamp - track.stamp > self.max_age_s]
        for track_id in old:
            self.forget(track_id)
        return old

    def tracks(self) -> list[TrackHeight]:
        """Return the filtered heights of every kept track."""
        return list(self._tracks.values())
