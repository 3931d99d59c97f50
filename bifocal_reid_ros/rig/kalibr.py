"""Import a two-camera Kalibr camchain YAML (omni/pinhole + radtan, pinhole + equidistant) as a Rig."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import yaml

from .camera_model import CameraModel
from .rig import DEFAULT_FRAME_IDS, Mounting, Rig, RigError, default_rig

_KALIBR_CAMERAS = ("cam0", "cam1")
# Kalibr prints T_cn_cnm1 with limited digits; snap nearly-orthonormal matrices.
_ROTATION_TOLERANCE = 1e-3


def _camera(name: str, cam: Mapping, frame_id: str) -> CameraModel:
    model = cam.get("camera_model")
    intr = cam.get("intrinsics")
    if model not in ("omni", "pinhole"):
        raise RigError(f"{name}.camera_model: must be omni or pinhole, got {model!r}")
    n = 5 if model == "omni" else 4
    if not isinstance(intr, list) or len(intr) != n:
        fields = "[xi, fx, fy, cx, cy]" if model == "omni" else "[fx, fy, cx, cy]"
        raise RigError(f"{name}.intrinsics: {model} needs {fields}, got {intr!r}")
    xi, (fx, fy, cx, cy) = (intr[0], intr[1:]) if model == "omni" else (0.0, intr)
    dist_model = cam.get("distortion_model")
    if dist_model == "none":
        dist = [0.0] * 4
    elif dist_model in ("radtan", "equidistant"):
        dist = cam.get("distortion_coeffs")
        names = "[k1, k2, r1, r2]" if dist_model == "radtan" else "[k1, k2, k3, k4]"
        if not isinstance(dist, list) or len(dist) != 4:
            raise RigError(f"{name}.distortion_coeffs: {dist_model} needs {names}, got {dist!r}")
        if dist_model == "equidistant" and model != "pinhole":
            raise RigError(f"{name}.distortion_model: equidistant needs camera_model pinhole, got {model!r}")
    else:
        raise RigError(f"{name}.distortion_model: must be radtan, equidistant or none, got {dist_model!r}")
    res = cam.get("resolution")
    if not isinstance(res, list) or len(res) != 2:
        raise RigError(f"{name}.resolution: expected [width, height], got {res!r}")
    try:
        ours = "mei" if model == "omni" else "equidistant" if dist_model == "equidistant" else "pinhole"
        return CameraModel(ours, res[0], res[1], fx, fy, cx, cy, tuple(dist), xi, frame_id)
    except ValueError as exc:
        raise RigError(f"{name}: {exc}") from None


def _transform(cam1: Mapping) -> tuple[np.ndarray, np.ndarray]:
    key = "cam1.T_cn_cnm1"
    try:
        T = np.array(cam1["T_cn_cnm1"], dtype=np.float64)
    except KeyError:
        raise RigError(f"{key}: missing (pose of cam0 in cam1)") from None
    except (TypeError, ValueError):
        raise RigError(f"{key}: expected a 4x4 matrix, got {cam1['T_cn_cnm1']!r}") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise RigError(f"{key}: expected a 4x4 rigid transform, got {cam1['T_cn_cnm1']!r}")
    u, _, vt = np.linalg.svd(T[:3, :3])
    rot = u @ vt
    if np.abs(rot - T[:3, :3]).max() > _ROTATION_TOLERANCE or np.linalg.det(rot) < 0:
        raise RigError(f"{key}: upper-left 3x3 is not a rotation: {T[:3, :3].tolist()}")
    return rot, T[:3, 3]


def rig_from_kalibr(camchain: Mapping, fisheye: str | None = None, mounting: Mounting | None = None) -> Rig:
    """Rig from a parsed camchain; ``fisheye`` ('cam0'/'cam1') overrides picking the omni camera."""
    if not isinstance(camchain, Mapping) or any(not isinstance(camchain.get(c), Mapping) for c in _KALIBR_CAMERAS):
        raise RigError("camchain: expected cam0 and cam1 entries")
    if fisheye is None:
        omni = [c for c in _KALIBR_CAMERAS if camchain[c].get("camera_model") == "omni"
                or camchain[c].get("distortion_model") == "equidistant"]
        if len(omni) != 1:
            raise RigError(f"fisheye: cannot tell which camera is the fisheye ({len(omni)} omni or equidistant "
                           "cameras); name it explicitly (cam0 or cam1)")
        fisheye = omni[0]
    if fisheye not in _KALIBR_CAMERAS:
        raise RigError(f"fisheye: must be cam0 or cam1, got {fisheye!r}")
    rectilinear = "cam1" if fisheye == "cam0" else "cam0"
    fish = _camera(fisheye, camchain[fisheye], DEFAULT_FRAME_IDS["fisheye"])
    rect = _camera(rectilinear, camchain[rectilinear], DEFAULT_FRAME_IDS["rectilinear"])
    rot, trans = _transform(camchain["cam1"])  # X_cam1 = rot @ X_cam0 + trans
    if fisheye == "cam1":
        rot, trans = rot.T, -rot.T @ trans
    return Rig(fish, rect, rot, trans, mounting or default_rig().mounting)


def load_kalibr(path, fisheye: str | None = None, mounting: Mounting | None = None) -> Rig:
    """Read a camchain YAML file; errors name the file and the key."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise RigError(f"{path}: cannot read camchain: {exc}") from None
    try:
        return rig_from_kalibr(doc, fisheye, mounting)
    except RigError as exc:
        raise RigError(f"{path}: {exc}") from None
