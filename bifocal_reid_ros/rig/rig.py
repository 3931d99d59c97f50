"""The bifocal rig: two cameras, the pose between them, the mounting; ROS parameter I/O."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from .camera_model import CameraModel

CAMERAS = ("fisheye", "rectilinear")
PIXEL_PITCH_UM = 5.86
DEFAULT_FRAME_IDS = {"fisheye": "fisheye_optical_frame", "rectilinear": "rectilinear_optical_frame"}
_QUATERNION_TOLERANCE = 1e-4

RIG_FILE_HEADER = """\
# Bifocal rig calibration (ROS 2 params file). camera_node serves it in CameraInfo, where every
# downstream node takes it from; nodes that need the ground plane read mounting from here.
# Per camera: model ("mei" = Mei unified omnidirectional model, "pinhole", or "equidistant" =
# Kannala-Brandt fisheye as cv2.fisheye), image size, intrinsics fx fy cx cy [px], distortion
# in OpenCV order (mei: [k1, k2, p1, p2]; pinhole: [k1, k2, p1, p2], [k1, k2, p1, p2, k3] or
# [k1, k2, p1, p2, k3, k4, k5, k6]; equidistant: [k1, k2, k3, k4]) and xi (Mei mirror
# parameter, 0 for the other models).
# fisheye_in_rectilinear: pose of the fisheye in the rectilinear optical frame,
#   X_rectilinear = R(rotation) * X_fisheye + translation; translation [m],
#   rotation as quaternion [x, y, z, w].
# mounting: height of the rig above the ground [m], pitch toward the ground [deg].
# CameraInfo published for the fisheye uses distortion_model "mei" (not a ROS standard
# model) with d = [k1, k2, p1, p2, xi] and k from fx fy cx cy; a pinhole uses "plumb_bob"
# (d = [k1, k2, p1, p2, k3]) or, with 8 coefficients, "rational_polynomial"; an equidistant
# camera "equidistant". R and P of the two CameraInfos carry the pose as in a calibrated ROS
# stereo pair (rectilinear left, fisheye right: its P holds -fx * baseline).
"""


class RigError(ValueError):
    """Invalid rig description; the message names the parameter key and the bad value."""


@dataclass(frozen=True)
class Mounting:
    """Height of the rig above the ground [m] and pitch toward the ground [deg]."""

    height_m: float
    pitch_deg: float

    def __post_init__(self):
        for name in ("height_m", "pitch_deg"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(value):
                raise RigError(f"rig.mounting.{name}: expected a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.height_m <= 0:
            raise RigError(f"rig.mounting.height_m: must be > 0, got {self.height_m!r}")
        if abs(self.pitch_deg) > 90:
            raise RigError(f"rig.mounting.pitch_deg: must be within [-90, 90], got {self.pitch_deg!r}")


@dataclass(frozen=True, eq=False)
class StereoCameras:
    """Fisheye + rectilinear camera with ``X_rectilinear = rotation @ X_fisheye + translation``.

    What the rectification needs; downstream nodes build it from the CameraInfos they receive.
    """

    fisheye: CameraModel
    rectilinear: CameraModel
    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self):
        rot = np.array(self.rotation, dtype=np.float64)
        if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
            raise RigError(f"rig.fisheye_in_rectilinear.rotation: expected a finite 3x3 matrix, got {self.rotation!r}")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise RigError(f"rig.fisheye_in_rectilinear.rotation: not a rotation matrix: {rot.tolist()}")
        trans = np.array(self.translation, dtype=np.float64).reshape(-1)
        if trans.shape != (3,) or not np.all(np.isfinite(trans)):
            raise RigError("rig.fisheye_in_rectilinear.translation: expected 3 finite numbers, "
                           f"got {self.translation!r}")
        rot.setflags(write=False)
        trans.setflags(write=False)
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "translation", trans)

    @property
    def baseline_m(self) -> float:
        """Distance between the two camera centres [m]."""
        return float(np.linalg.norm(self.translation))

    def camera(self, name: str) -> CameraModel:
        """Return the camera called ``fisheye`` or ``rectilinear``."""
        if name not in CAMERAS:
            raise ValueError(f"camera: must be one of {', '.join(CAMERAS)}, got {name!r}")
        return getattr(self, name)


@dataclass(frozen=True, eq=False)
class Rig(StereoCameras):
    """The stereo cameras plus the mounting: the whole calibration camera_node serves."""

    mounting: Mounting


def default_rig() -> Rig:
    """Return the reference hardware of DESIGN.md section 2 (robot mounting: 1.2 m, pitch 0)."""
    width, height = 1936, 1216
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    f_rect = 5.0 * 1000.0 / PIXEL_PITCH_UM  # 853.24 px
    # Mei fit of the ideal equidistant 2.5 mm lens (r = 426.62 px * alpha): scipy
    # least_squares on the pixel radius over alpha in [0, 90] deg (901 samples), free
    # parameters fx = fy, xi, k1, k2 (p1 = p2 = 0). Max residual 0.037 px; centre focal
    # length fx / (1 + xi) = 426.57 px; radial distortion is monotonic over the whole sensor.
    fisheye = CameraModel("mei", width, height, 1055.8225032775936, 1055.8225032775936, cx, cy,
                          (-0.21284409482678, 0.1611850359530378, 0.0, 0.0), 1.4751418713204836,
                          DEFAULT_FRAME_IDS["fisheye"])
    rectilinear = CameraModel("pinhole", width, height, f_rect, f_rect, cx, cy,
                              frame_id=DEFAULT_FRAME_IDS["rectilinear"])
    return Rig(fisheye, rectilinear, np.eye(3), np.array([0.21, 0.0, 0.0]), Mounting(1.2, 0.0))


# -- flat ROS parameters ------------------------------------------------------------------
_CAMERA_FIELDS = {  # field -> (kind, list lengths allowed or None)
    "model": ("string", None), "width": ("int", None), "height": ("int", None),
    "fx": ("double", None), "fy": ("double", None), "cx": ("double", None), "cy": ("double", None),
    "distortion": ("double", (4, 5, 8)), "xi": ("double", None), "frame_id": ("string", None),
}
_PARAMETER_KINDS = {f"rig.{cam}.{field}": spec for cam in CAMERAS for field, spec in _CAMERA_FIELDS.items()}
_PARAMETER_KINDS.update({
    "rig.fisheye_in_rectilinear.translation": ("double", (3,)),
    "rig.fisheye_in_rectilinear.rotation": ("double", (4,)),
    "rig.mounting.height_m": ("double", None),
    "rig.mounting.pitch_deg": ("double", None),
})


def camera_to_parameters(cam: str, c: CameraModel) -> dict:
    """Return the intrinsics of camera ``cam`` as flat ROS parameters (``rig.<cam>.fx`` ...), frame id aside."""
    return {f"rig.{cam}.model": c.model, f"rig.{cam}.width": c.width, f"rig.{cam}.height": c.height,
            f"rig.{cam}.fx": c.fx, f"rig.{cam}.fy": c.fy, f"rig.{cam}.cx": c.cx, f"rig.{cam}.cy": c.cy,
            f"rig.{cam}.distortion": [float(d) for d in c.distortion], f"rig.{cam}.xi": c.xi}


def rig_to_parameters(rig: Rig) -> dict:
    """Flat ROS parameter names (``rig.fisheye.fx`` ...) -> plain Python values."""
    params: dict[str, Any] = {}
    for cam in CAMERAS:
        params.update(camera_to_parameters(cam, rig.camera(cam)))
        params[f"rig.{cam}.frame_id"] = rig.camera(cam).frame_id
    params["rig.fisheye_in_rectilinear.translation"] = [float(v) for v in rig.translation]
    params["rig.fisheye_in_rectilinear.rotation"] = [float(v) for v in Rotation.from_matrix(rig.rotation).as_quat()]
    params["rig.mounting.height_m"] = rig.mounting.height_m
    params["rig.mounting.pitch_deg"] = rig.mounting.pitch_deg
    return params


def _is_number(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))


def _typed(key: str, value):
    kind, length = _PARAMETER_KINDS[key]
    if length is not None:
        count = " or ".join(map(str, length))
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) not in length:
            raise RigError(f"{key}: expected a list of {count} numbers, got {value!r}")
        if not all(_is_number(v) and math.isfinite(v) for v in value):
            raise RigError(f"{key}: expected {count} finite numbers, got {value!r}")
        return [float(v) for v in value]
    if kind == "string":
        if not isinstance(value, str):
            raise RigError(f"{key}: expected a string, got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise RigError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if not _is_number(value) or not math.isfinite(value):
        raise RigError(f"{key}: expected a finite number, got {value!r}")
    return float(value)


def rig_from_parameters(params: Mapping[str, Any]) -> Rig:
    """Build a Rig from flat parameters; keys not starting with ``rig.`` are ignored."""
    unknown = sorted(k for k in params if k.startswith("rig.") and k not in _PARAMETER_KINDS)
    if unknown:
        raise RigError(f"{unknown[0]}: unknown rig parameter (value {params[unknown[0]]!r})")
    missing = [k for k in _PARAMETER_KINDS if k not in params]
    if missing:
        raise RigError(f"{missing[0]}: missing rig parameter")
    p = {k: _typed(k, params[k]) for k in _PARAMETER_KINDS}
    cameras = {}
    for cam in CAMERAS:
        try:
            cameras[cam] = CameraModel(**{f: p[f"rig.{cam}.{f}"] for f in _CAMERA_FIELDS})
        except ValueError as exc:
            raise RigError(f"rig.{cam}.{exc}") from None
    quat_key = "rig.fisheye_in_rectilinear.rotation"
    quat = np.array(p[quat_key])
    if abs(np.linalg.norm(quat) - 1.0) > _QUATERNION_TOLERANCE:
        raise RigError(f"{quat_key}: quaternion [x, y, z, w] must have unit norm, got {p[quat_key]!r} "
                       f"(norm {np.linalg.norm(quat):.6g})")
    rotation = Rotation.from_quat(quat / np.linalg.norm(quat)).as_matrix()
    mounting = Mounting(p["rig.mounting.height_m"], p["rig.mounting.pitch_deg"])
    return Rig(cameras["fisheye"], cameras["rectilinear"], rotation,
               np.array(p["rig.fisheye_in_rectilinear.translation"]), mounting)


RIG_PARAMETER_DEFAULTS: dict = rig_to_parameters(default_rig())


# -- params-file YAML ---------------------------------------------------------------------
def _flatten(tree: Mapping, prefix: str = "") -> dict:
    flat = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _nest(flat: Mapping[str, Any]) -> dict:
    tree: dict = {}
    for key, value in flat.items():
        node = tree
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def load_rig(path) -> Rig:
    """Read a ROS 2 params file holding ``rig`` under any node name (``/**``, ``camera_node``...)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise RigError(f"{path}: cannot read rig file: {exc}") from None
    if not isinstance(doc, Mapping):
        raise RigError(f"{path}: expected a ROS 2 params file (node: ros__parameters: rig: ...)")
    for node, body in doc.items():
        params = body.get("ros__parameters") if isinstance(body, Mapping) else None
        if isinstance(params, Mapping):
            flat = {k: v for k, v in _flatten(params).items() if k.startswith("rig.")}
            if flat:
                try:
                    return rig_from_parameters(flat)
                except RigError as exc:
                    raise RigError(f"{path}: {node}: {exc}") from None
    raise RigError(f"{path}: no node with ros__parameters.rig found")


def save_rig(rig: Rig, path) -> None:
    """Write the rig as a ROS 2 params file ``/**: ros__parameters: rig: ...`` with a header."""
    doc = {"/**": {"ros__parameters": _nest(rig_to_parameters(rig))}}
    text = yaml.safe_dump(doc, default_flow_style=None, sort_keys=False)
    Path(path).write_text(RIG_FILE_HEADER + text)
