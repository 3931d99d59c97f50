"""The rig's frames and a static transform tree.

The rig's frames: its static transforms (base -> rectilinear optical -> fisheye optical) and a
static transform tree that composes them.

Base frame (``base_link`` by default): REP-103 body axes, x forward (the rig's heading), y left,
z up, origin on the ground straight below the rectilinear camera (the simulator's world frame).
The rectilinear camera sits at (0, 0, mounting height) with its optical axis pitched down by the
mounting pitch. REP-103 optical frames have x right, y down, z forward, so its rotation is the
fixed optical rotation (optical z -> base x, x -> -y, y -> -z) followed by the pitch about the base
y axis. The fisheye follows from the rig file, ``X_rectilinear = R X_fisheye + t``: in tf terms
the transform with parent the rectilinear and child the fisheye optical frame is (t, R).

A ``Transform`` maps child coordinates into its parent's, ``X_parent = rotation @ X_child +
translation``, as a geometry_msgs/TransformStamped with ``header.frame_id`` parent and
``child_frame_id`` child does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .rig import Mounting, Rig

# Columns: the optical x, y, z axes in body axes (x forward, y left, z up).
OPTICAL_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True, eq=False)
class Transform:
    """``X_parent = rotation @ X_child + translation``."""

    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self):
        rot = np.array(self.rotation, dtype=np.float64)
        trans = np.array(self.translation, dtype=np.float64).reshape(-1)
        if rot.shape != (3, 3) or not np.all(np.isfinite(rot)) or \
                not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError(f"rotation: not a rotation matrix: {np.asarray(self.rotation).tolist()}")
        if trans.shape != (3,) or not np.all(np.isfinite(trans)):
            raise ValueError(f"translation: expected 3 finite numbers, got {self.translation!r}")
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "translation", trans)

    @classmethod
    def from_quaternion(cls, translation, quaternion) -> Transform:
        """From a translation and a quaternion [x, y, z, w] (normalised here; zero norm is refused)."""
        q = np.asarray(quaternion, dtype=np.float64)
        norm = float(np.linalg.norm(q))
        if q.shape != (4,) or not math.isfinite(norm) or norm < 1e-6:
            raise ValueError(f"rotation: quaternion [x, y, z, w] must be finite and non-zero, got {q.tolist()}")
        return cls(Rotation.from_quat(q / norm).as_matrix(), translation)

    @property
    def quaternion(self) -> np.ndarray:
        """The rotation as [x, y, z, w]."""
        return Rotation.from_matrix(self.rotation).as_quat()

    def apply(self, points) -> np.ndarray:
        """Child-frame points (..., 3) in the parent frame."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def then(self, inner: Transform) -> Transform:
        """``self`` after ``inner``: parent <- child of ``self`` composed with child <- grandchild."""
        return Transform(self.rotation @ inner.rotation, self.rotation @ inner.translation + self.translation)

    def inverse(self) -> Transform:
        """Return the inverse transform."""
        return Transform(self.rotation.T, -self.rotation.T @ self.translation)

    def rotate_covariance(self, covariance) -> np.ndarray:
        """Express a 3x3 position covariance of the child frame in the parent frame."""
        c = np.asarray(covariance, dtype=np.float64).reshape(3, 3)
        return self.rotation @ c @ self.rotation.T


IDENTITY = Transform(np.eye(3), np.zeros(3))


def rectilinear_in_base(mounting: Mounting) -> Transform:
    """Return the rectilinear optical frame in the base frame (module docstring)."""
    b = math.radians(mounting.pitch_deg)
    # A positive angle about y turns x (forward) toward -z (down).
    pitch = np.array([[math.cos(b), 0.0, math.sin(b)], [0.0, 1.0, 0.0], [-math.sin(b), 0.0, math.cos(b)]])
    return Transform(pitch @ OPTICAL_IN_BODY, [0.0, 0.0, mounting.height_m])


def fisheye_in_rectilinear(rig: Rig) -> Transform:
    """Return the fisheye optical frame in the rectilinear optical frame."""
    return Transform(rig.rotation, rig.translation)


@dataclass(frozen=True, eq=False)
class Link:
    """One static transform: ``transform`` maps ``child`` coordinates into ``parent``'s."""

    parent: str
    child: str
    transform: Transform


def rig_links(rig: Rig, base_frame: str) -> list[Link]:
    """Return the links base -> rectilinear optical -> fisheye optical, with the frame ids the images carry."""
    frames = [base_frame, rig.rectilinear.frame_id, rig.fisheye.frame_id]
    if not all(frames) or len(set(frames)) != 3:
        raise ValueError(f"frames: base, rectilinear and fisheye frame ids must be distinct and non-empty, "
                         f"got {frames}")
    return [Link(base_frame, rig.rectilinear.frame_id, rectilinear_in_base(rig.mounting)),
            Link(rig.rectilinear.frame_id, rig.fisheye.frame_id, fisheye_in_rectilinear(rig))]


class StaticTransforms:
    """Tree of static transforms, as tf2 keeps /tf_static.

    A tree of static transforms, as tf2 keeps /tf_static (without time): each frame has one
    parent; a later transform of the same child replaces the earlier one. ``lookup`` composes the
    links along the path between two frames.
    """

    def __init__(self):
        self._parent: dict[str, tuple[str, Transform]] = {}

    def add(self, link: Link) -> None:
        """Add (or replace) one link; ValueError if it would close a loop."""
        if not link.parent or not link.child or link.parent == link.child:
            raise ValueError(f"transform {link.parent!r} -> {link.child!r}: frame ids must be distinct and non-empty")
        frame = link.parent
        while frame in self._parent:
            frame = self._parent[frame][0]
            if frame == link.child:
                raise ValueError(f"transform {link.parent!r} -> {link.child!r} closes a loop in the tree")
        self._parent[link.child] = (link.parent, link.transform)

    @property
    def frames(self) -> set:
        """Return every frame id of the tree."""
        return set(self._parent) | {parent for parent, _ in self._parent.values()}

    def _to_root(self, frame: str) -> tuple[str, Transform]:
        """(root of ``frame``, the transform mapping ``frame`` coordinates into the root's)."""
        to_root = IDENTITY
        while frame in self._parent:
            parent, transform = self._parent[frame]
            to_root = transform.then(to_root)
            frame = parent
        return frame, to_root

    def lookup(self, target: str, source: str) -> Transform:
        """Return the transform mapping ``source`` coordinates into ``target``'s; LookupError says why not."""
        if source == target:
            return IDENTITY
        known = self.frames
        for frame in (target, source):
            if frame not in known:
                raise LookupError(f"frame {frame!r} is not in the transform tree "
                                  f"(known: {', '.join(sorted(known)) or 'none'})")
        (root_s, source_in_root), (root_t, target_in_root) = self._to_root(source), self._to_root(target)
        if root_s != root_t:
            raise LookupError(f"frames {target!r} and {source!r} are not connected (roots {root_t!r}, {root_s!r})")
        return target_in_root.inverse().then(source_in_root)
