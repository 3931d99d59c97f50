"""CameraInfo fields and camera_calibration_parsers YAML for the rig's camera models.

Pinhole cameras use the ROS standard models ``plumb_bob`` (``d = [k1, k2, p1, p2, k3]``) and
``rational_polynomial`` (``d = [k1, k2, p1, p2, k3, k4, k5, k6]``); equidistant fisheyes ROS's
``equidistant`` (Kannala-Brandt as cv2.fisheye, ``d = [k1, k2, k3, k4]``). Mei cameras use
``distortion_model: "mei"`` (this project's convention, no ROS standard model) with
``d = [k1, k2, p1, p2, xi]``; k holds fx fy cx cy as usual.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from .camera_model import CameraModel

MEI_DISTORTION_MODEL = "mei"
PINHOLE_DISTORTION_MODEL = "plumb_bob"
RATIONAL_DISTORTION_MODEL = "rational_polynomial"
EQUIDISTANT_DISTORTION_MODEL = "equidistant"
DISTORTION_MODELS = (PINHOLE_DISTORTION_MODEL, RATIONAL_DISTORTION_MODEL, EQUIDISTANT_DISTORTION_MODEL,
                     MEI_DISTORTION_MODEL)


def camera_info_fields(camera: CameraModel) -> dict:
    """sensor_msgs/CameraInfo fields as plain lists: width, height, distortion_model, d, k, r, p."""
    if camera.model == "mei":
        model, d = MEI_DISTORTION_MODEL, list(camera.distortion) + [camera.xi]
    elif camera.model == "equidistant":
        model, d = EQUIDISTANT_DISTORTION_MODEL, list(camera.distortion)
    elif len(camera.distortion) == 8:
        model, d = RATIONAL_DISTORTION_MODEL, list(camera.distortion)
    else:
        model, d = PINHOLE_DISTORTION_MODEL, (list(camera.distortion) + [0.0])[:5]
    k = camera.K
    p = np.hstack([k, np.zeros((3, 1))])
    return {"width": camera.width, "height": camera.height, "distortion_model": model,
            "d": [float(v) for v in d], "k": k.ravel().tolist(), "r": np.eye(3).ravel().tolist(),
            "p": p.ravel().tolist()}


def camera_from_camera_info(width: int, height: int, distortion_model: str, d, k,
                            frame_id: str = "") -> CameraModel:
    """Inverse of :func:`camera_info_fields`: the models of :data:`DISTORTION_MODELS`, others refused."""
    d = [float(v) for v in d]
    k = np.asarray(k, dtype=np.float64).reshape(-1)
    if k.shape != (9,):
        raise ValueError(f"k: expected 9 numbers, got {k.size}")
    if abs(k[1]) > 1e-12:
        raise ValueError(f"k: skew must be 0, got {k[1]!r}")
    if distortion_model == MEI_DISTORTION_MODEL:
        if len(d) != 5:
            raise ValueError(f"d: distortion_model mei needs [k1, k2, p1, p2, xi], got {d!r}")
        model, dist, xi = "mei", d[:4], d[4]
    elif distortion_model == PINHOLE_DISTORTION_MODEL:
        if len(d) not in (4, 5):
            raise ValueError(f"d: plumb_bob needs [k1, k2, p1, p2, k3], got {d!r}")
        # k3 = 0 is the 4-coefficient radtan of the rig file (and of cv2.omnidir).
        model, dist, xi = "pinhole", d[:4] if len(d) == 4 or d[4] == 0.0 else d, 0.0
    elif distortion_model == RATIONAL_DISTORTION_MODEL:
        if len(d) != 8:
            raise ValueError(f"d: rational_polynomial needs [k1, k2, p1, p2, k3, k4, k5, k6], got {d!r}")
        model, dist, xi = "pinhole", d, 0.0
    elif distortion_model == EQUIDISTANT_DISTORTION_MODEL:
        if len(d) != 4:
            raise ValueError(f"d: equidistant needs [k1, k2, k3, k4], got {d!r}")
        model, dist, xi = "equidistant", d, 0.0
    else:
        raise ValueError(f"distortion_model: {distortion_model!r} is not supported; supported are "
                         f"{', '.join(DISTORTION_MODELS)}")
    return CameraModel(model, width, height, k[0], k[4], k[2], k[5], tuple(dist), xi, frame_id)


def _matrix(rows: int, cols: int, data) -> dict:
    return {"rows": rows, "cols": cols, "data": [float(v) for v in data]}


def camera_info_yaml(camera: CameraModel, camera_name: str, stereo: dict | None = None) -> dict:
    """Return the camera_calibration_parsers YAML document for one camera.

    The camera_calibration_parsers YAML document for one camera; ``stereo`` (fields r and p)
    the rectification of a stereo pair, as camera_calibration writes it.
    """
    f = {**camera_info_fields(camera), **(stereo or {})}
    return {"image_width": f["width"], "image_height": f["height"], "camera_name": camera_name,
            "camera_matrix": _matrix(3, 3, f["k"]), "distortion_model": f["distortion_model"],
            "distortion_coefficients": _matrix(1, len(f["d"]), f["d"]),
            "rectification_matrix": _matrix(3, 3, f["r"]), "projection_matrix": _matrix(3, 4, f["p"])}


def write_camera_info(camera: CameraModel, path, camera_name: str, stereo: dict | None = None) -> None:
    """Write :func:`camera_info_yaml` to ``path``."""
    header = "# distortion_model mei: d = [k1, k2, p1, p2, xi] (Mei unified model)\n" \
        if camera.model == "mei" else ""
    Path(path).write_text(header + yaml.safe_dump(camera_info_yaml(camera, camera_name, stereo),
                                                  default_flow_style=None, sort_keys=False))


def read_camera_info(path, frame_id: str = "") -> CameraModel:
    """Read a camera_calibration_parsers YAML file written by :func:`write_camera_info` or ROS tools."""
    doc = yaml.safe_load(Path(path).read_text())
    try:
        return camera_from_camera_info(doc["image_width"], doc["image_height"], doc["distortion_model"],
                                       doc["distortion_coefficients"]["data"], doc["camera_matrix"]["data"],
                                       frame_id)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: missing or malformed CameraInfo key {exc}") from None
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
