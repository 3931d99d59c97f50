"""Small rigs for node tests (full 1936x1216 frames would make every test slow)."""
import dataclasses

from bifocal_reid_ros.rig.rig import default_rig, save_rig


def rig_for_size(width, height):
    """The reference rig with both cameras cropped to width x height (principal point centred)."""
    rig = default_rig()
    crop = {cam: dataclasses.replace(rig.camera(cam), width=width, height=height,
                                     cx=(width - 1) / 2, cy=(height - 1) / 2)
            for cam in ("fisheye", "rectilinear")}
    return dataclasses.replace(rig, **crop)


def write_rig(path, width, height):
    save_rig(rig_for_size(width, height), path)
    return path
