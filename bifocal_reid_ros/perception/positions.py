"""Where a tracked person stands, in the base frame, with its uncertainty, and which way they face.

Near path (fisheye only, no stereo): the foot point is at the bottom of the person's box in the
dewarped view, a distortion-free pinhole in the fisheye optical frame. An upright body's axis runs
in the image through the vanishing point of the vertical (the nadir; at infinity, so straight
down the image, for a level camera), so the foot pixel is where the line from the box's centre
toward that point meets the box's bottom edge (a pitched camera sees people off-centre lean).
Its ray meets the ground plane known from the mounting. The bottom of a box is the front of the feet, nearest the
rig; the person's centre (the stereo foot point and the simulator's truth are on the body axis)
lies ``person_radius_m`` further along the horizontal viewing direction.

Uncertainty model, two independent parts: the foot pixel (u, v) errs by sigma_px on both axes
(box localisation), giving J diag(sigma_px^2, sigma_px^2) J^T with J the Jacobian of the whole
mapping pixel -> ground point (central differences), which grows with the squared distance
along the viewing direction (a grazing ray), less across it; and where the body's centre lies
behind the box's bottom centre (feet apart, the radius not exact, the box centre not on the
body's axis) errs by ``radius_sigma_m`` in every ground direction. The mounting (ground plane)
and the camera pose are taken as exact. The covariance lies in the ground plane.

Overlap and long paths: the stereo foot point from height_node with its covariance (eqs. 1-3),
moved into the base frame with the covariance rotated alike.

Orientation: yaw about the base z axis. When the track moved faster than ``min_speed`` over the
last ``window_s`` (seen for half a window at least) the direction of that motion; otherwise the
person is taken to face the rig. Motion is measured within one source of positions: stereo and
ground points differ by their own biases, so a track switching between them starts afresh.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..rig.camera_model import CameraModel
from ..rig.frames import Transform

_STEP_PX = 0.5  # central-difference step of the pixel Jacobian (the mapping is smooth)


class PositionError(ValueError):
    """No ground position for this box; the message says why."""


@dataclass(frozen=True, eq=False)
class Position:
    """A point [m] and its 3x3 covariance [m^2] in one frame; ``source``: how it was measured."""

    point: np.ndarray
    covariance: np.ndarray
    source: str = ""


STEREO, GROUND = "stereo", "ground"


def _ground_point(pixel, camera: CameraModel, camera_in_base: Transform, ground_normal: np.ndarray,
                  ground_offset: float, person_radius_m: float) -> np.ndarray:
    ray = camera_in_base.rotation @ camera.unproject(np.asarray(pixel, dtype=np.float64))
    origin = camera_in_base.translation
    along = float(ground_normal @ ray)
    above = float(ground_normal @ origin + ground_offset)
    if not np.all(np.isfinite(ray)) or along >= -1e-9:
        raise PositionError(f"foot pixel ({pixel[0]:.1f}, {pixel[1]:.1f}): its ray does not meet the ground "
                            "(at or above the horizon)")
    if above <= 0:
        raise PositionError(f"the camera is {above:.3f} m above the ground plane: no ground point")
    hit = origin + (-above / along) * ray
    horizontal = ray - along * ground_normal
    return hit + person_radius_m * horizontal / np.linalg.norm(horizontal)


def ground_foot_point(box, camera: CameraModel, camera_in_base: Transform, ground_normal, ground_offset: float,
                      sigma_px: float, person_radius_m: float = 0.0, radius_sigma_m: float = 0.0) -> Position:
    """Foot point in the base frame of the person in ``box`` (x, y, w, h) of ``camera``'s image.

    ``camera_in_base`` maps the camera's optical frame into the base frame; the ground is the
    base-frame plane ``ground_normal . X + ground_offset = 0`` (normal up, unit length).
    """
    x, y, w, h = (float(v) for v in box)
    if w <= 0 or h <= 0:
        raise PositionError(f"box {tuple(box)} is empty")
    normal = np.asarray(ground_normal, dtype=np.float64)
    # Pixel centres sit at integer coordinates: the box's edges are half a pixel outside them.
    centre = np.array([x + (w - 1) / 2.0, y + (h - 1) / 2.0, 1.0])
    bottom = y + h - 0.5
    nadir = camera.K @ (camera_in_base.rotation.T @ -normal)  # homogeneous image of the down direction
    foot = np.cross(np.cross(centre, nadir), [0.0, 1.0, -bottom])  # axis line meets the bottom edge
    pixel = foot[:2] / foot[2] if abs(foot[2]) > 1e-9 * np.linalg.norm(foot) else np.array([centre[0], bottom])
    args = (camera, camera_in_base, normal, float(ground_offset), float(person_radius_m))
    point = _ground_point(pixel, *args)
    jacobian = np.empty((3, 2))
    for axis in range(2):
        step = np.zeros(2)
        step[axis] = _STEP_PX
        jacobian[:, axis] = (_ground_point(pixel + step, *args) - _ground_point(pixel - step, *args)) / (2 * _STEP_PX)
    in_plane = np.eye(3) - np.outer(normal, normal)
    return Position(point, sigma_px ** 2 * jacobian @ jacobian.T + radius_sigma_m ** 2 * in_plane, GROUND)


def ground_plane_in(camera_in_base: Transform, up_in_camera, height_m: float) -> tuple[np.ndarray, float]:
    """Return the ground plane in the base frame as (normal, offset).

    (normal, offset) in the base frame of the ground lying ``height_m`` below a camera whose
    frame sees world up as ``up_in_camera`` (the mounting: perception/height.py mounting_ground).
    """
    normal = camera_in_base.rotation @ np.asarray(up_in_camera, dtype=np.float64)
    normal /= np.linalg.norm(normal)
    return normal, float(height_m - normal @ camera_in_base.translation)


def transformed(position: Position, transform: Transform) -> Position:
    """``position`` in the parent frame of ``transform``."""
    return Position(transform.apply(position.point), transform.rotate_covariance(position.covariance),
                    position.source)


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """[x, y, z, w] of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


class Headings:
    """Per track, its recent ground positions (stamp, x, y) and the yaw rule of the module docstring."""

    def __init__(self, window_s: float, min_speed: float):
        if not window_s > 0 or not min_speed >= 0:
            raise ValueError(f"window_s must be > 0 and min_speed >= 0, got {window_s!r}, {min_speed!r}")
        self.window_s, self.min_speed = window_s, min_speed
        self._history: dict[int, deque] = {}
        self._source: dict[int, str] = {}

    def update(self, track_id: int, stamp: float, point, rig_position, source: str = "") -> tuple[float, float | None]:
        """Add a position of ``track_id``; return its heading and the distance it travelled.

        (yaw [rad], distance travelled over the window [m] or None when not moving) of ``track_id``
        standing at ``point`` (base frame, measured by ``source``) at ``stamp`` [s]; ``rig_position``:
        the rig in the base frame.
        """
        history = self._history.setdefault(track_id, deque())
        # Time going back (a bag loop) or another source: the old positions say nothing now.
        if history and (stamp < history[-1][0] or source != self._source.get(track_id)):
            history.clear()
        self._source[track_id] = source
        history.append((stamp, float(point[0]), float(point[1])))
        while stamp - history[0][0] > self.window_s:
            history.popleft()
        t0, x0, y0 = history[0]
        dt, dx, dy = stamp - t0, float(point[0]) - x0, float(point[1]) - y0
        travelled = math.hypot(dx, dy)
        # Half a window at least, so that one noisy step of a new track is no motion.
        if dt >= 0.5 * self.window_s and travelled > self.min_speed * dt:
            return math.atan2(dy, dx), travelled
        return math.atan2(float(rig_position[1]) - float(point[1]), float(rig_position[0]) - float(point[0])), None

    def expire(self, stamp: float) -> None:
        """Forget tracks not seen for a window."""
        for track_id in [t for t, h in self._history.items() if stamp - h[-1][0] > self.window_s]:
            del self._history[track_id], self._source[track_id]
