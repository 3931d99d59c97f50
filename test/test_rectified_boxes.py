"""Raw rectilinear boxes mapped into the rectified left image agree with the rectifying remap."""
import dataclasses

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.rectify.boxes import rectified_boxes
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.rig.rig import default_rig


def distorted_tilted_rig():
    """The reference rig with lens distortion on the rectilinear camera and a fisheye pose that is
    not parallel, so that the rectified left image differs from the raw one."""
    rig = default_rig()
    rectilinear = dataclasses.replace(rig.rectilinear, distortion=(-0.15, 0.05, 0.001, -0.001))
    rotation = cv2.Rodrigues(np.radians([2.0, -4.0, 1.5]))[0]
    return dataclasses.replace(rig, rectilinear=rectilinear, rotation=rotation,
                               translation=np.array([0.21, 0.01, 0.02]))


def test_boxes_cover_the_pixels_the_remap_moves_them_to():
    rig = distorted_tilted_rig()
    rectifier = StereoRectifier(rig)
    raw = rig.rectilinear
    info = rectifier.camera_info("left")
    box = (600, 300, 900, 800)
    dots = [(600, 300), (750, 300), (900, 550), (600, 800), (1500, 1000)]
    rectified_dots = []
    for x, y in dots:
        image = np.zeros((raw.height, raw.width), np.uint8)
        image[y - 2:y + 3, x - 2:x + 3] = 255  # a 5x5 dot
        ys, xs = np.nonzero(rectifier.apply_left(image) > 64)
        centre = (xs.mean(), ys.mean())
        rectified_dots.append(centre)
        [tiny] = rectified_boxes([(x - 0.5, y - 0.5, x + 0.5, y + 0.5)], raw, info["r"], info["p"],
                                 raw.width, raw.height)
        assert ((tiny[0] + tiny[2]) / 2, (tiny[1] + tiny[3]) / 2) == pytest.approx(centre, abs=0.5)
    [mapped] = rectified_boxes([box], raw, info["r"], info["p"], raw.width, raw.height)
    for x, y in rectified_dots[:4]:  # dots on the box edges lie inside the mapped box
        assert mapped[0] - 0.5 <= x <= mapped[2] + 0.5 and mapped[1] - 0.5 <= y <= mapped[3] + 0.5
    assert mapped != pytest.approx(box, abs=5.0)  # rotation and distortion do move it


def test_identity_rectification_keeps_boxes_and_clips_to_the_image():
    rig = default_rig()
    pinhole = StereoRectifier(rig, focal_px=rig.rectilinear.central_fx).left_camera  # 1936x1216
    k = pinhole.K
    p = np.hstack([k, np.zeros((3, 1))])
    assert rectified_boxes([(10, 20, 110, 220)], pinhole, np.eye(3), p, pinhole.width, pinhole.height) == \
        [pytest.approx((10, 20, 110, 220))]
    assert rectified_boxes([(-50, 1000, 100, 2000)], pinhole, np.eye(3), p, pinhole.width, pinhole.height) == \
        [pytest.approx((0, 1000, 100, pinhole.height))]
    assert rectified_boxes([(5000, 0, 6000, 10)], pinhole, np.eye(3), p, pinhole.width, pinhole.height) == []
