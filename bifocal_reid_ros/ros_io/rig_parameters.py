"""The rig calibration as node parameters (``rig.*``).

camera_node serves the whole calibration (and publishes it in CameraInfo); downstream nodes
that need the ground plane declare the mounting only (:func:`mounting_params`).
"""
from bifocal_reid_ros.rig.rig import RIG_PARAMETER_DEFAULTS, Mounting, Rig, RigError, rig_from_parameters
from bifocal_reid_ros.ros_io.parameters import Param

_DESCRIPTIONS = {
    "model": "camera model: mei (Mei unified, fisheye), pinhole or equidistant (Kannala-Brandt fisheye, "
             "cv2.fisheye)",
    "width": "image width [px]", "height": "image height [px]",
    "fx": "focal length x [px]", "fy": "focal length y [px]",
    "cx": "principal point x [px]", "cy": "principal point y [px]",
    "distortion": "distortion in OpenCV order: mei [k1, k2, p1, p2]; pinhole [k1, k2, p1, p2], "
                  "[k1, k2, p1, p2, k3] or [k1, k2, p1, p2, k3, k4, k5, k6]; equidistant [k1, k2, k3, k4]",
    "xi": "Mei mirror parameter (0 for the other models)", "frame_id": "optical frame id of the camera",
    "translation": "fisheye origin in the rectilinear optical frame [m]",
    "rotation": "fisheye orientation in the rectilinear optical frame, quaternion [x, y, z, w]",
    "height_m": "rig height above the ground [m]", "pitch_deg": "rig pitch toward the ground [deg]",
}


def rig_params() -> list[Param]:
    """Param specs of the rig with the reference hardware as defaults."""
    return [Param(name, default, f"rig: {name.split('.')[1]} {_DESCRIPTIONS[name.rsplit('.', 1)[1]]}")
            for name, default in RIG_PARAMETER_DEFAULTS.items()]


def mounting_params() -> list[Param]:
    """``rig.mounting.*`` with the reference defaults, for nodes that need the ground plane."""
    return [Param("rig.mounting.height_m", RIG_PARAMETER_DEFAULTS["rig.mounting.height_m"],
                  f"rig: mounting {_DESCRIPTIONS['height_m']}", min=0.01, max=1000.0),
            Param("rig.mounting.pitch_deg", RIG_PARAMETER_DEFAULTS["rig.mounting.pitch_deg"],
                  f"rig: mounting {_DESCRIPTIONS['pitch_deg']}", min=-90.0, max=90.0)]


def mounting_from_values(values) -> Mounting:
    """Return the rig mounting from the ``rig.mounting.*`` parameter values."""
    return Mounting(values["rig.mounting.height_m"], values["rig.mounting.pitch_deg"])


def rig_error(values) -> str | None:
    """Cross-parameter check for a ParameterSchema: why these rig values are invalid, or None."""
    try:
        rig_from_parameters({k: v for k, v in values.items() if k.startswith("rig.")})
    except RigError as err:
        return str(err)
    return None


def rig_from_values(values) -> Rig:
    """Return the rig from the ``rig.*`` parameter values (RigError when they describe no valid rig)."""
    return rig_from_parameters({k: v for k, v in values.items() if k.startswith("rig.")})


# A calibration is all or nothing: a rig file that sets some intrinsics of a camera (or one
# half of the pose) but lacks the others is malformed, not something to fill with defaults.
_GROUPS = {
    **{cam: [k for k in RIG_PARAMETER_DEFAULTS if k.startswith(f"rig.{cam}.") and not k.endswith(".frame_id")]
       for cam in ("fisheye", "rectilinear")},
    "pose": [k for k in RIG_PARAMETER_DEFAULTS if k.startswith("rig.fisheye_in_rectilinear.")],
}


def incomplete_rig(given) -> str | None:
    """Why the rig parameters ``given`` (from a params file / -p) are incomplete, or None."""
    given = set(given)
    for keys in _GROUPS.values():
        missing = [k for k in keys if k not in given]
        if missing and len(missing) < len(keys):
            return f"{missing[0]}: missing rig parameter (the rig file sets {sorted(given & set(keys))[0]})"
    return None
