"""The simulated world: ground plane, people, and where the rig's cameras are in it.

World frame: z up, origin on the ground straight below the rectilinear camera, x forward
(the rig's heading), y left. The rectilinear camera sits at (0, 0, mounting height),
pitched down by the mounting pitch about its x axis; the fisheye follows from the rig
extrinsics ``X_rectilinear = R @ X_fisheye + t``.

A person is a vertical cylinder of radius PERSON_RADIUS_M (0.5 m wide) standing on the
ground, topped by a hemisphere of that radius (``top_radius_m``) whose pole is at the person's
height: a round top, as a head is, so that the box top is the top of the person's axis seen
from the rig (a flat top's near rim would read high under the estimator's round-head
geometry, perception/height.py). Its texture is wrapped over the half facing the rig, so
the rig sees a curved surface (disparity varies across the body): a surface point at angle
a from the facing direction and height z takes texture column (1 + sin a) / 2 (so the image
looks undistorted from the rig) and row 1 - z / height; the far half repeats it mirrored.
The solid keeps the silhouette consistent from both cameras and from above. A person with
a ``body`` (sim/body.py) is instead a walking set of capsules, textured the same way over
its apparent height.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..rig.rig import Rig
from .body import Body, capsules, top_m
from .textures import Appearance

PERSON_RADIUS_M = 0.25


def top_radius_m(height_m: float) -> float:
    """Return the radius of the rigid person's hemispherical top [m] (the body radius; less for a person lower)."""
    return min(PERSON_RADIUS_M, height_m)


@dataclass(frozen=True, eq=False)
class Person:
    """One person at one instant: ground position [m], heading [rad, CCW from x], height [m].

    ``height_m`` is the stature; with a ``body`` the rendered person is articulated and its
    top (``top_m``) includes hair and shoes.
    """

    id: str
    x: float
    y: float
    heading_rad: float
    height_m: float
    appearance: Appearance
    body: Body | None = None

    @property
    def top_m(self) -> float:
        """Height of the rendered person's highest point [m]."""
        return self.height_m if self.body is None else top_m(self.height_m, self.body)

    def capsules(self) -> tuple[np.ndarray, np.ndarray]:
        """Place the body in the world: segments (K, 2, 3) and radii (K,); only for a person with a body."""
        return capsules(self.x, self.y, self.heading_rad, self.height_m, self.body)

    @property
    def foot(self) -> np.ndarray:
        """Foot point (axis on the ground) in the world frame."""
        return np.array([self.x, self.y, 0.0])

    @property
    def head(self) -> np.ndarray:
        """Head point (axis at the person's height) in the world frame."""
        return np.array([self.x, self.y, self.height_m])


@dataclass(frozen=True, eq=False)
class WorldState:
    """Everything that moves, at time ``t`` [s], and the static clutter (sim/clutter.py Obstacle)."""

    people: tuple
    t: float = 0.0
    obstacles: tuple = ()


@dataclass(frozen=True, eq=False)
class CameraPose:
    """``X_camera = rotation @ (X_world - centre)``."""

    rotation: np.ndarray
    centre: np.ndarray

    def to_camera(self, points_world) -> np.ndarray:
        """World points (..., 3) -> camera optical frame."""
        return (np.asarray(points_world, dtype=np.float64) - self.centre) @ self.rotation.T


def rectilinear_pose(rig: Rig) -> CameraPose:
    """Rectilinear camera at the mounting height, optical axis pitched down by the pitch."""
    b = math.radians(rig.mounting.pitch_deg)
    forward = np.array([math.cos(b), 0.0, -math.sin(b)])
    right = np.array([0.0, -1.0, 0.0])
    down = np.cross(forward, right)  # optical frame is right-handed: x right, y down, z forward
    return CameraPose(np.stack([right, down, forward]), np.array([0.0, 0.0, rig.mounting.height_m]))


def camera_poses(rig: Rig) -> dict:
    """World poses of both cameras, keyed ``fisheye`` / ``rectilinear``."""
    rect = rectilinear_pose(rig)
    # X_fish = R^T (X_rect - t) = R^T R_rect (X_w - C_rect) - R^T t; the centre is X_rect = t.
    fisheye = CameraPose(rig.rotation.T @ rect.rotation, rect.centre + rect.rotation.T @ rig.translation)
    return {"fisheye": fisheye, "rectilinear": rect}


def rig_centre(rig: Rig) -> np.ndarray:
    """Midpoint between the two camera centres (the point the people's textures face)."""
    poses = camera_poses(rig)
    return 0.5 * (poses["fisheye"].centre + poses["rectilinear"].centre)


def facing_direction(person: Person, rig: Rig) -> np.ndarray:
    """Return the unit ground vector from the person's axis toward the rig (the textured side)."""
    d = rig_centre(rig)[:2] - np.array([person.x, person.y])
    n = np.linalg.norm(d)
    return d / n if n > 1e-9 else np.array([-1.0, 0.0])


def relative_heading(person: Person, rig: Rig) -> float:
    """Person heading minus the direction to the rig, wrapped to (-pi, pi]."""
    f = facing_direction(person, rig)
    angle = person.heading_rad - math.atan2(f[1], f[0])
    return math.atan2(math.sin(angle), math.cos(angle))
