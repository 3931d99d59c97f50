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
    # Frames with walkers far away (under 75 px) and near (over 95 px, low in the image); a
    # search region that does not start at the image top shifts every band.
    for index, roi in ((200, None), (600, None), (700, None), (700, (0, 100, 768, 476))):
        whole = np.array([d.box for d in detector.detect(frames[index], roi=roi)]).reshape(-1, 4)
        standing = whole[np.array([perspective.fits(b) for b in whole], dtype=bool)]
        assert (standing[:, 3] < 75).any() and (standing[:, 3] > 95).any(), (index, roi, standing)
        narrowed = np.array([d.box for d in detector.detect(frames[index], roi=roi, perspective=perspective)])
        assert len(narrowed) and (iou_matrix(standing, narrowed).max(axis=1) >= 0.5).all(), \
            (index, roi, standing, narrowed)


def _vtest_frames(shared_data, first, count):
    capture = cv2.VideoCapture(str(shared_data / "video" / "vtest.avi"))
    frames = []
    for index in range(first + count):
        ok, frame = capture.read()
        assert ok, f"vtest.avi ended at frame {index}"
        if index >= first:
            frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    capture.release()
    return frames


def test_a_person_is_found_at_several_sizes_with_a_box_that_scales_with_them(shared_data):
    frame = _vtest_frames(shared_data, 700, 1)[0]
    detector = AppearanceDetector()
    found = [d for d in detector.detect(frame) if d.box[3] > 100 and d.score > 0.7]
    assert found, "no clear near person in frame 700"
    x, y, w, h = found[0].box
    # The person with half a box of context each side, on a plain grey canvas at several sizes.
    x0, y0 = int(max(0, x - w)), int(max(0, y - 0.3 * h))
    crop = frame[y0:int(min(frame.shape[0], y + 1.3 * h)), x0:int(min(frame.shape[1], x + 2 * w))]
    # 15 sizes from 50 to 260 px: HOG's levels are 1.2x apart, so at some sizes a window of the
    # upper body outscores the whole body's; most sizes must give the whole person.
    whole_body = []
    for height in np.geomspace(50.0, 260.0, 15):
        scale = height / h
        small = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA if scale < 1 else
                           cv2.INTER_LINEAR)
        canvas = np.full((small.shape[0] + 200, small.shape[1] + 200, 3), 128, dtype=np.uint8)
        canvas[100:100 + small.shape[0], 100:100 + small.shape[1]] = small
        expected = (100 + (x - x0) * scale, 100 + (y - y0) * scale, w * scale, h * scale)
        boxes = np.array([d.box for d in detector.detect(canvas)]).reshape(-1, 4)
        assert len(boxes), f"person {height:.0f} px tall not found"
        best = boxes[np.argmax(iou_matrix(boxes, [expected])[:, 0])]
        assert iou_matrix([best], [expected])[0, 0] >= 0.5, (height, best, expected)
        # The calibrated box bounds the person, not the window: a standing body's proportions.
        assert 0.25 < best[2] / best[3] < 0.6, (height, best)
        whole_body.append(0.8 < best[3] / height < 1.25)
    assert sum(whole_body) >= 10, whole_body


def test_verification_on_the_finer_row_grid_holds_the_coarse_grid_and_the_rows_between(shared_data):
    frame = _vtest_frames(shared_data, 700, 1)[0]
    detector = AppearanceDetector()
    people = [d for d in detector.detect(frame) if d.box[3] > 100 and d.score > 0.7]
    assert people, "no clear near person in frame 700"
    box = people[0].box
    stride_px = detector.settings.win_stride * box[3] / 128  # one window row step in image pixels
    better = 0
    for dy in np.linspace(-stride_px, stride_px, 9):  # the candidate anywhere on or between grid rows
        moved = (box[0], box[1] + dy, box[2], box[3])
        coarse = detector.verify(frame, moved)
        fine = detector.verify(frame, moved, fine_rows=True)
        assert coarse is not None and fine is not None
        # Its windows are a superset of the coarse grid's: never a worse best window ...
        assert fine.score >= coarse.score - 1e-9, (dy, coarse, fine)
        better += fine.score > coarse.score + 1e-9
    # ... and for some placements a better one between the coarse grid's rows.
    assert better >= 1


def test_the_sequence_detector_keeps_people_between_its_partial_searches(shared_data):
    frames = _vtest_frames(shared_data, 300, 40)
    sequence = SequenceDetector(AppearanceDetector())
    whole = AppearanceDetector()
    kept = total = 0
    for frame in frames:
        fitted = sequence.perspective
        found = np.array([d.box for d in sequence.detect(frame)]).reshape(-1, 4)
        if fitted is None:
            continue
        assert len(sequence.searches()) > 2, "no partial search after the perspective fitted"
        # Against the full narrowed search of the same frame (every level, every frame).
        full = np.array([d.box for d in whole.detect(frame, perspective=fitted)]).reshape(-1, 4)
        total += len(full)
        if len(full) and len(found):
            kept += int((iou_matrix(full, found).max(axis=1) >= 0.5).sum())
    assert sequence.perspective is not None and total > 50, (sequence.perspective, total)
    assert kept >= 0.85 * total, (kept, total)


def test_bad_input_and_settings_are_refused():
    detector = AppearanceDetector(threads=1)
    with pytest.raises(ValueError, match="image"):
        detector.detect(np.zeros((100, 100), dtype=np.float32))
    with pytest.raises(ValueError, match="image"):
        detector.detect(np.zeros((100, 100, 4), dtype=np.uint8))
    with pytest.raises(ValueError, match="phases"):
        SequenceDetector(detector, phases=0)
    with pytest.raises(ValueError, match="phases"):
        SequenceDetector(detector, phases=len(detector.settings.levels()) + 1)
    with pytest.raises(ValueError, match="tolerance"):
        SequenceDetector(detector, tolerance=1.0)
    assert detector.detect(np.zeros((50, 40, 3), dtype=np.uint8)) == []   # smaller than any window
    assert detector.detect(np.zeros((200, 200), dtype=np.uint8), roi=(300, 300, 10, 10)) == []
