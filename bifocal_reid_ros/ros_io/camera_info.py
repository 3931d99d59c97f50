"""sensor_msgs/CameraInfo <-> CameraModel (field conventions in rig/camera_info.py).

The fisheye uses the project's ``mei`` convention, d = [k1, k2, p1, p2, xi]; it is no
ROS standard model, so generic ROS tools (image_proc) cannot undistort it: dewarp_node does.
The raw pair's R and P carry the stereo pose (rectify/stereo_rectify.py).
"""
from sensor_msgs.msg import CameraInfo

from bifocal_reid_ros.rectify.stereo_rectify import pose_from_rectification, raw_camera_info_fields
from bifocal_reid_ros.rig.camera_info import camera_from_camera_info, camera_info_fields
from bifocal_reid_ros.rig.camera_model import CameraModel
from bifocal_reid_ros.rig.rig import StereoCameras


class CameraInfoError(ValueError):
    """A CameraInfo that does not describe a supported camera; names the field."""


def camera_info_msg(fields: dict, header=None) -> CameraInfo:
    """Build a CameraInfo from plain fields (width, height, distortion_model, d, k, r, p)."""
    msg = CameraInfo(**fields)
    if header is not None:
        msg.header = header
    return msg


def camera_info_from_model(camera: CameraModel, header=None) -> CameraInfo:
    """Return the CameraInfo message of ``camera``, with ``header`` if given."""
    return camera_info_msg(camera_info_fields(camera), header)


def model_from_camera_info(msg: CameraInfo) -> CameraModel:
    """Return the CameraModel described by ``msg`` (K and distortion; R and P are ignored)."""
    try:
        return camera_from_camera_info(msg.width, msg.height, msg.distortion_model, msg.d, msg.k,
                                       msg.header.frame_id)
    except ValueError as err:
        raise CameraInfoError(f"CameraInfo.{err}") from None


def camera_info_key(msg: CameraInfo) -> tuple:
    """Return the calibration content of ``msg`` (no header): equal keys, equal calibration. Cheap enough per frame."""
    return (msg.width, msg.height, msg.distortion_model, tuple(msg.d), tuple(msg.k), tuple(msg.r), tuple(msg.p),
            msg.header.frame_id)


def raw_camera_infos(rig: StereoCameras) -> dict:
    """Return a CameraInfo per raw camera; R and P carry the stereo pose as in a calibrated ROS stereo pair."""
    return {cam: camera_info_msg(fields) for cam, fields in raw_camera_info_fields(rig).items()}


def stereo_from_camera_infos(rectilinear: CameraInfo, fisheye: CameraInfo) -> StereoCameras:
    """Both cameras and the pose between them from the raw CameraInfos (rectilinear = left)."""
    cameras = {}
    for cam, msg in (("rectilinear", rectilinear), ("fisheye", fisheye)):
        try:
            cameras[cam] = model_from_camera_info(msg)
        except CameraInfoError as err:
            raise CameraInfoError(f"{cam}/camera_info: {err}") from None
    try:
        rotation, translation = pose_from_rectification(rectilinear.r, rectilinear.p, fisheye.r, fisheye.p)
        return StereoCameras(cameras["fisheye"], cameras["rectilinear"], rotation, translation)
    except ValueError as err:  # RigError included
        raise CameraInfoError(f"camera_info R/P of the pair (rectilinear left, fisheye right): {err}") from None
