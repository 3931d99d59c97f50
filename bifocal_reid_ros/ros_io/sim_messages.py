"""Rendered simulator frames (SimFrame) -> the messages camera_node publishes in simulator mode.

Topic names are relative, as the node publishes them: ``{fisheye,rectilinear}/image_raw``,
``.../camera_info``, ``.../groundtruth/detections`` and ``groundtruth/identities``.
"""
from std_msgs.msg import Header

from bifocal_reid_ros.rig.rig import CAMERAS, Rig
from bifocal_reid_ros.ros_io.camera_info import raw_camera_infos
from bifocal_reid_ros.ros_io.detections import detection_array, ground_truth_identities
from bifocal_reid_ros.ros_io.image import array_to_image, convert_encoding


def truth_messages(frame, rig: Rig, stamp) -> list[tuple[str, object]]:
    """Ground truth of ``frame``: true boxes per view (track id = person label), identities."""
    out = []
    for cam in CAMERAS:
        header = Header(stamp=stamp, frame_id=rig.camera(cam).frame_id)
        out.append((f"{cam}/groundtruth/detections",
                    detection_array(header, ((p.label, p.box, 1.0) for p in frame.people[cam]))))
    # One identity per person seen in either view; foot points are in the rectilinear frame.
    people = {p.label: p for cam in CAMERAS for p in frame.people[cam]}.values()
    header = Header(stamp=stamp, frame_id=rig.rectilinear.frame_id)
    out.append(("groundtruth/identities", ground_truth_identities(header, people)))
    return out


def frame_messages(frame, rig: Rig, stamp, encoding: str = "rgb8") -> list[tuple[str, object]]:
    """Both images (RGB converted to ``encoding``) and CameraInfos of ``rig``, then the ground truth."""
    out = []
    infos = raw_camera_infos(rig)
    for cam in CAMERAS:
        header = Header(stamp=stamp, frame_id=rig.camera(cam).frame_id)
        pixels = convert_encoding(getattr(frame, cam), "rgb8", encoding)
        out.append((f"{cam}/image_raw", array_to_image(pixels, encoding, header)))
        infos[cam].header = header
        out.append((f"{cam}/camera_info", infos[cam]))
    return out + truth_messages(frame, rig, stamp)
