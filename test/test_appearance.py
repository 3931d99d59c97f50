"""Monocular appearance detector: the perspective prior (fit, bands) and the search it narrows."""
import cv2
import numpy as np
import pytest

from bifocal_reid_ros.perception.appearance import AppearanceDetector, Perspective, SequenceDetector
from bifocal_reid_ros.perception.detection import iou_matrix


def test_perspective_fit_recovers_the_line_despite_outliers_and_refuses_what_it_cannot_describe():
    rng = np.random.default_rng(0)
    feet = rng.uniform(100, 550, 200)
    heights = (0.2 * feet + 20) * rng.uniform(0.9, 1.1, 200)
    heights[:30] *= rng.choice([0.4, 2.5], 30)  # body parts and merged groups
    fitted = Perspective.fit(feet, heights)
    assert fitted is not None
    assert fitted.slope == pytest.approx(0.2, rel=0.1) and fitted.offset == pytest.approx(20, abs=10)
    assert Perspective.fit(feet[:5], heights[:5]) is None                        # too few people
    assert Perspective.fit(feet, 200 - 0.2 * feet) is None                       # smaller down the image
    assert Perspective.fit(np.full(50, 300.0), heights[:50]) is None             # no spread of rows


def test_a_box_fits_when_its_height_suits_its_foot_row_and_the_bands_hold_those_feet():
    p = Perspective(0.2, 20.0, 1.5)                        # 100 px tall at foot row 400
    assert p.fits((10, 300, 40, 100)) and p.fits((10, 330, 40, 70))
    assert not p.fits((10, 200, 40, 200)) and not p.fits((10, 350, 40, 50))
    with pytest.raises(ValueError, match="slope"):
        Perspective(0.0, 20.0)
    first, last = p.foot_rows(90, 110)
    assert first < 400 < last
    assert p.fits((0, first + 1 - 90, 10, 90)) and not p.fits((0, first - 20 - 90, 10, 90))
    assert p.fits((0, last - 1 - 110, 10, 110)) and not p.fits((0, last + 20 - 110, 10, 110))


def test_people_small_and_large_are_still_found_when_the_learnt_perspective_narrows_the_search(shared_data):
    capture = cv2.VideoCapture(str(shared_data / "video" / "vtest.avi"))
    frames = {}
    for index in range(701):
        ok, frame = capture.read()
        assert ok, f"vtest.avi ended at frame {index}"
        if index % 50 == 0:
            frames[index] = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    capture.release()
    detector = AppearanceDetector()
    sequence = SequenceDetector(detector)
    for frame in frames.values():
        sequence.detect(frame)
    perspective = sequence.perspective
    assert perspective is not None, "no perspective learnt from 15 frames of a fixed camera"
    # The walkers are smaller further up the image (the camera looks down from a first floor).
    assert perspective.slope > 0
    # Frames with walkers far away (under 75 px) and near (over 100 px, low in the image); a
    # search region that does not start at the image top shifts every band.
    for index, roi in ((200, None), (600, None), (700, None), (700, (0, 100, 768, 476))):
        whole = np.array([d.box for d in detector.detect(frames[index], roi=roi)]).reshape(-1, 4)
        standing = whole[np.array([perspective.fits(b) for b in whole], dtype=bool)]
        assert (standing[:, 3] < 75).any() and (standing[:, 3] > 100).any(), (index, roi, standing)
        narrowed = np.array([d.box for d in detector.detect(frames[index], roi=roi, perspective=perspective)])
        assert len(narrowed) and (iou_matrix(standing, narrowed).max(axis=1) >= 0.5).all(), \
            (index, roi, standing, narrowed)
