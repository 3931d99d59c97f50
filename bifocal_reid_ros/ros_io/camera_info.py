"""sensor_msgs/CameraInfo <-> CameraModel.

Pinhole cameras use the standard ``plumb_bob`` model (d = [k1, k2, p1, p2, k3], k3 = 0).
The fisheye uses the project's ``mei`` convention: d = [k1, k2, p1, p2, xi] with the
cv2.omnidir meaning of every coefficient; it is no ROS standard model, so generic ROS
tools (image_proc) cannot undistort it - dewarp_node does.
"""
import numpy as np
from sensor_msgs.msg import CameraInfo

from bifocal_reid_ros.rig.camera_model import CameraModel

MEI = "mei"
PLUMB_BOB = "plumb_bob"


class CameraInfoError(ValueError):
    """A CameraInfo that does not describe a supported camera; names the field."""


def camera_info_from_model(camera: CameraModel, header=None, rotation=None, projection=None) -> CameraInfo:
    """CameraInfo of ``camera``; ``rotation``/``projection`` (R 3x3, P 3x4) for rectified views."""
    msg = CameraInfo()
    if header is not None:
        msg.header = header
    msg.width, msg.height = camera.width, camera.height
    k1, k2, p1, p2 = (float(v) for v in camera.distortion)
    if camera.model == "mei":
        msg.distortion_model, msg.d = MEI, [k1, k2, p1, p2, float(camera.xi)]
    else:
        msg.distortion_model, msg.d = PLUMB_BOB, [k1, k2, p1, p2, 0.0]
    msg.k = camera.K.astype(float).ravel().tolist()
    msg.r = (np.eye(3) if rotation is None else np.asarray(rotation, float)).ravel().tolist()
    if projection is None:
        projection = np.hstack([camera.K, np.zeros((3, 1))])
    msg.p = np.asarray(projection, float).ravel().tolist()
    return msg


def model_from_camera_info(msg: CameraInfo) -> CameraModel:
    """CameraModel described by ``msg`` (intrinsics K and distortion; R and P are ignored)."""
    k = np.asarray(msg.k, float).reshape(3, 3)
    d = list(msg.d)
    if msg.distortion_model == MEI:
        if len(d) != 5:
            raise CameraInfoError(f"CameraInfo.d has {len(d)} values, 'mei' needs [k1, k2, p1, p2, xi]")
        model, xi = "mei", d[4]
    elif msg.distortion_model in (PLUMB_BOB, ""):
        d = (d + [0.0] * 5)[:5] if len(d) <= 5 else d
        if len(d) != 5 or d[4] != 0.0:
            raise CameraInfoError(f"CameraInfo.d = {list(msg.d)}: only plumb_bob with k3 = 0 is supported")
        model, xi = "pinhole", 0.0
    else:
        raise CameraInfoError(
            f"CameraInfo.distortion_model '{msg.distortion_model}' is not supported ({MEI}, {PLUMB_BOB})"
        )
    try:
        return CameraModel(model=model, width=int(msg.width), height=int(msg.height),
                           fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2],
                           distortion=tuple(float(v) for v in d[:4]), xi=float(xi),
                           frame_id=msg.header.frame_id)
    except ValueError as err:
        raise CameraInfoError(f"CameraInfo: {err}") from None


def camera_info_mismatch(msg: CameraInfo, camera: CameraModel, tolerance: float = 1e-6) -> str | None:
    """Reason why ``msg`` contradicts ``camera`` (size, K or distortion), or None."""
    if (msg.width, msg.height) != (camera.width, camera.height):
        return (f"CameraInfo size {msg.width}x{msg.height} differs from the calibration "
                f"{camera.width}x{camera.height}")
    if not np.allclose(np.asarray(msg.k).reshape(3, 3), camera.K, atol=tolerance, rtol=tolerance):
        return f"CameraInfo.k {list(msg.k)} differs from the calibration {camera.K.ravel().tolist()}"
    try:
        other = model_from_camera_info(msg)
    except CameraInfoError as err:
        return str(err)
    if other.model != camera.model or not np.allclose(
            list(other.distortion) + [other.xi], list(camera.distortion) + [camera.xi], atol=tolerance):
        return f"CameraInfo distortion {msg.distortion_model} {list(msg.d)} differs from the calibration"
    return None
