"""The stereo detector's box of an articulated walking person: its top is the crown.

The height is measured from the box top (perception/height.py), so a box reaching above the
head reads the person too tall: with the HOG box calibration fitted to the flat-topped
cylinders the box top lay 7-8 cm above the crown at 5-10 m (experiment 4). Truth here is the
renderer's tight box around the rendered body (hair included).
"""
import dataclasses
import math

import numpy as np
import pytest

from bifocal_reid_ros.experiments import height_error
from bifocal_reid_ros.perception.height import HeightSettings
from bifocal_reid_ros.rig.rig import default_rig
from bifocal_reid_ros.sim.body import Body, Build
from bifocal_reid_ros.sim.render import renderer_for
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState

RIG = dataclasses.replace(default_rig(), mounting=height_error.MOUNTINGS["robot"])
PHASES = (0.3, 1.9, 3.5, 5.1)  # four instants of a stride [rad]


@pytest.mark.parametrize("distance", [5.0, 10.0])
def test_detector_box_top_is_the_crown(distance):
    est = height_error._estimating(RIG, None, HeightSettings(), "detector")
    renderer = renderer_for(RIG)
    rng = np.random.default_rng(7)
    appearance = procedural_appearance(rng)
    errors = []
    for phase in PHASES:
        body = Body(Build(0.02, 0.025), phase)
        person = Person("p", distance, 0.0, math.pi / 2, 1.75, appearance, body)  # walking across the view
        frame = renderer.render(WorldState((person,)), 1000.0, rng)
        truth = frame.people["rectilinear"][0]
        left, right = est.rectifier.apply(frame.rectilinear, frame.fisheye)
        box = height_error._person_box(est, left, right, frame.rectilinear, truth.box)
        if box is not None:
            errors.append((box[1] - truth.box[1]) * distance / RIG.rectilinear.fy)  # [m], + down
    assert len(errors) >= 3, f"the detector found the person in {len(errors)} of {len(PHASES)} frames"
    # 3 cm: about two thirds of the bias of the cylinder-fitted calibration, a quarter of a head.
    assert abs(float(np.median(errors))) < 0.03, errors
