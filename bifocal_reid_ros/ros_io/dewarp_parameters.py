"""The dewarped near-path view as node parameters (``dewarp.*``).

dewarp_node renders the view; detector_node and fusion_node need its camera to interpret
boxes in it. One definition keeps the three in agreement from one params file.
"""
from bifocal_reid_ros.rectify.dewarp import DEFAULT_HFOV_DEG, DEFAULT_SIZE, dewarped_camera
from bifocal_reid_ros.rig.camera_model import CameraModel
from bifocal_reid_ros.ros_io.parameters import Param

DEWARP_PARAMS = [
    Param("dewarp.width", DEFAULT_SIZE[0], "dewarped fisheye view width [px]", min=16, max=8192),
    Param("dewarp.height", DEFAULT_SIZE[1], "dewarped fisheye view height [px]", min=16, max=8192),
    Param("dewarp.hfov_deg", DEFAULT_HFOV_DEG, "horizontal opening angle of the dewarped view [deg]; "
          "0 = use dewarp.focal_px", min=0.0, max=179.0),
    Param("dewarp.focal_px", 0.0, "focal length of the dewarped view [px] when dewarp.hfov_deg is 0; "
          "0 = the fisheye's focal length at its centre", min=0.0, max=100000.0),
]


def dewarp_settings(values) -> dict:
    """Keyword arguments of PerspectiveDewarper / dewarped_camera from parameter values."""
    hfov = values["dewarp.hfov_deg"] or None
    return {"width": values["dewarp.width"], "height": values["dewarp.height"], "hfov_deg": hfov,
            "focal_px": None if hfov else (values["dewarp.focal_px"] or None)}


def dewarped_view(fisheye: CameraModel, values) -> CameraModel:
    return dewarped_camera(fisheye, **dewarp_settings(values))
