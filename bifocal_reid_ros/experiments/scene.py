"""One probe person in front of the robot-height rig, rendered and cropped per view.

The person stands at ``distance`` [m] straight ahead of the rig centre (world x), heading
as given. Views: the dewarped fisheye (near path; the dewarp node's default view,
1280 x 960 px at 120 deg, scaled with the rig) and the raw rectilinear image.

Boxes (``boxes``): ``detector`` (default) runs the image detector the graph uses (the
``stereo`` backend, perception/stereo_detection.py, on the rectified pair at the dewarp
node's default scale, boxes in the raw rectilinear and the dewarped view) and takes its
highest-scoring detection per view: a view where it finds nobody has no crop. ``true`` is
the ablation with the renderer's true boxes (the fisheye's raw box mapped into the dewarped
view as the detector node does). ``scale`` < 1 renders a rig whose images and focal lengths are scaled:
a person at distance Z is ``scale`` times as many pixels tall as on the full rig, so it
looks like the full rig's person at Z / scale (the field of view, hence which view sees
the whole person, does not change).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import cv2

from ..perception.detection import detections_in_view, groundtruth_detections
from ..perception.stereo_detection import StereoPersonDetector, StereoRig
from ..stereo.geometry import StereoGeometry
from ..rectify.dewarp import DEFAULT_HFOV_DEG, DEFAULT_SIZE, PerspectiveDewarper
from ..rectify.stereo_rectify import StereoRectifier
from ..rig.rig import Rig, default_rig
from ..sim.render import SimFrame, renderer_for, scaled_rig
from ..sim.world import Person, WorldState, rig_centre

LUX = 500.0  # nominal light: the sensor noise is at its floor
FISHEYE, RECTILINEAR = "fisheye", "rectilinear"
DETECTOR_BOXES, TRUE_BOXES = "detector", "true"
BOX_SOURCES = (DETECTOR_BOXES, TRUE_BOXES)


@dataclass(frozen=True)
class ViewCrop:
    """A person in one view: box (x, y, w, h) in that view's image, the crop, whole in view."""

    box: tuple
    crop: np.ndarray
    whole: bool

    @property
    def height_px(self) -> float:
        """Return the box height [px]."""
        return float(self.box[3])


def _crop(image: np.ndarray, box) -> tuple[tuple, np.ndarray] | None:
    x, y, w, h = box
    x0, y0 = max(0, math.floor(x)), max(0, math.floor(y))
    x1, y1 = min(image.shape[1], math.ceil(x + w)), min(image.shape[0], math.ceil(y + h))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return (x0, y0, x1 - x0, y1 - y0), image[y0:y1, x0:x1]


class Scene:
    """Renderer, dewarper and stereo rectifier of the (optionally scaled) default rig."""

    def __init__(self, scale: float = 1.0, rig: Rig | None = None, boxes: str = DETECTOR_BOXES):
        if not 0.05 <= scale <= 1.0:
            raise ValueError(f"scale: must be within [0.05, 1], got {scale!r}")
        if boxes not in BOX_SOURCES:
            raise ValueError(f"boxes: expected one of {', '.join(BOX_SOURCES)}, got {boxes!r}")
        self.boxes = boxes
        base = rig if rig is not None else default_rig()
        self.scale = scale
        self.rig = base if scale == 1.0 else scaled_rig(base, scale)
        self.renderer = renderer_for(self.rig)
        self.dewarper = PerspectiveDewarper(self.rig.fisheye, round(DEFAULT_SIZE[0] * scale),
                                            round(DEFAULT_SIZE[1] * scale), hfov_deg=DEFAULT_HFOV_DEG)
        # The precision experiments run SGM at the rectilinear's full scale, as the model's f.
        self.rectifier = StereoRectifier(self.rig, focal_px=self.rig.rectilinear.central_fx)
        left = self.rectifier.left_camera
        self.geometry = StereoGeometry(left.fx, left.fy, left.cx, left.cy, self.rectifier.baseline_m,
                                       self.rectifier.rotation_left)
        self._lateral = float(rig_centre(self.rig)[1])
        self.detector = None
        if boxes == DETECTOR_BOXES:
            # The pair the graph gives the detector: dewarp_node's default rectification.
            self._pair = StereoRectifier(self.rig)
            self.detector = StereoPersonDetector(
                StereoRig(self._pair.left_camera, self._pair.baseline_m, self._pair.rotation_left,
                          self.rig.rectilinear, self.dewarper.camera, self.rig.rotation, self.rig.translation),
                self.rig.mounting)

    @property
    def sizes(self) -> dict:
        """(width, height) of each view's image."""
        d, r = self.dewarper.camera, self.rig.rectilinear
        return {FISHEYE: (d.width, d.height), RECTILINEAR: (r.width, r.height)}

    def person(self, person_id: str, appearance, distance: float, heading_rad: float, height_m: float,
               lateral: float = 0.0, body=None) -> Person:
        """``person_id`` ``distance`` m ahead of the rig centre, ``lateral`` m to its left (``body``: articulated)."""
        return Person(person_id, distance, self._lateral + lateral, heading_rad, height_m, appearance, body)

    def render(self, person: Person, rng: np.random.Generator) -> SimFrame:
        """Return the rendered frame of ``person`` alone at the experiments' light level."""
        return self.renderer.render(WorldState((person,)), LUX, rng)

    def views(self, frame: SimFrame) -> dict:
        """View name -> ViewCrop of the frame's (single) person, or None where it is not seen."""
        if self.detector is not None:
            return self._detected_views(frame)
        out = {FISHEYE: None, RECTILINEAR: None}
        rect = frame.people[RECTILINEAR]
        if rect and (c := _crop(frame.rectilinear, rect[0].box)):
            out[RECTILINEAR] = ViewCrop(c[0], c[1], rect[0].fully_visible)
        fish = frame.people[FISHEYE]
        if fish:
            mapped = detections_in_view(groundtruth_detections([fish[0].box]), self.rig.fisheye, self.dewarper.camera)
            if mapped and (c := _crop(self.dewarper.apply(frame.fisheye), mapped[0].box)):
                w, h = self.sizes[FISHEYE]
                x, y, bw, bh = c[0]
                # A box clipped by the dewarped view's border has lost part of the person.
                inside = x > 0 and y > 0 and x + bw < w and y + bh < h
                out[FISHEYE] = ViewCrop(c[0], c[1], fish[0].fully_visible and inside)
        return out

    def _detected_views(self, frame: SimFrame) -> dict:
        pair = self._pair.apply(frame.rectilinear, frame.fisheye)
        left, right = (cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in pair)
        found = self.detector.detect(left, right, frame.rectilinear)
        images = {RECTILINEAR: frame.rectilinear}
        if found[FISHEYE]:
            images[FISHEYE] = self.dewarper.apply(frame.fisheye)
        out = {FISHEYE: None, RECTILINEAR: None}
        for view, image in images.items():
            if not found[view]:
                continue
            best = max(found[view], key=lambda d: d.score)
            if c := _crop(image, best.box):
                x, y, bw, bh = c[0]
                # The detector clips its boxes to the image: one touching the border has lost part of the person.
                inside = x > 0 and y > 0 and x + bw < image.shape[1] and y + bh < image.shape[0]
                out[view] = ViewCrop(c[0], c[1], inside)
        return out
