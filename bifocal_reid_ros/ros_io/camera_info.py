"""sensor_msgs/CameraInfo <-> CameraModel (field conventions in rig/camera_info.py).

The fisheye uses the project's ``mei`` convention, d = [k1, k2, p1, p2, xi]; it is no
ROS standard model, so generic ROS tools (image_proc) cannot undistort it: dewarp_node does.
"""
import numpy as np
from sensor_msgs.msg import CameraInfo

from bifocal_reid_ros.rig.camera_info import camera_from_camera_info, camera_info_fields
from bifocal_reid_ros.rig.camera_model import CameraModel


class CameraInfoError(ValueError):
    """A CameraInfo that does not describe a supported camera; names the field."""


def camera_info_msg(fields: dict, header=None) -> CameraInfo:
    """CameraInfo from plain fields (width, height, distortion_model, d, k, r, p)."""
    msg = CameraInfo(**fields)
    if header is not None:
        msg.header = header
    return msg


def camera_info_from_model(camera: CameraModel, header=None) -> CameraInfo:
    return camera_info_msg(camera_info_fields(camera), header)


def model_from_camera_info(msg: CameraInfo) -> CameraModel:
    """CameraModel described by ``msg`` (K and distortion; R and P are ignored)."""
    try:
        return camera_from_camera_info(msg.width, msg.height, msg.distortion_model, msg.d, msg.k,
                                       msg.header.frame_id)
    except ValueError as err:
        raise CameraInfoError(f"CameraInfo.{err}") from None


def camera_info_mismatch(msg: CameraInfo, camera: CameraModel, tolerance: float = 1e-6) -> str | None:
    """Why ``msg`` contradicts the calibrated ``camera`` (size, model, K, distortion), or None."""
    if (msg.width, msg.height) != (camera.width, camera.height):
        return (f"CameraInfo size {msg.width}x{msg.height} differs from the calibration "
                f"{camera.width}x{camera.height}")
    try:
        other = model_from_camera_info(msg)
    except CameraInfoError as err:
        return str(err)
    mine = [camera.fx, camera.fy, camera.cx, camera.cy, camera.xi, *camera.distortion]
    theirs = [other.fx, other.fy, other.cx, other.cy, other.xi, *other.distortion]
    if other.model != camera.model or not np.allclose(mine, theirs, rtol=tolerance, atol=tolerance):
        return (f"CameraInfo ({msg.distortion_model}, k={np.round(msg.k, 3).tolist()}, "
                f"d={np.round(msg.d, 6).tolist()}) differs from "
                f"the calibration ({camera.model}, fx={camera.fx}, xi={camera.xi})")
    return None
