"""Detection backends: HOG on real video frames, NMS on hand-made boxes, ground truth."""
import cv2
import numpy as np
import pytest

from bifocal_reid_ros.perception.detection import (Detection, HogDetector, HogSettings, detections_in_view,
                                                   external_detections, groundtruth_detections, iou_matrix,
                                                   non_max_suppression)
from bifocal_reid_ros.rectify.dewarp import PerspectiveDewarper
from bifocal_reid_ros.rig.rig import default_rig
from bifocal_reid_ros.sim.render import scaled_rig


def test_iou_of_hand_made_boxes():
    iou = iou_matrix([(0, 0, 10, 10)], [(0, 0, 10, 10), (5, 0, 10, 10), (20, 20, 5, 5), (0, 0, 0, 0)])
    np.testing.assert_allclose(iou, [[1.0, 50 / 150, 0.0, 0.0]])


def test_nms_keeps_the_best_of_each_overlapping_group():
    boxes = [(0, 0, 40, 100), (4, 2, 40, 100),      # one person, two hits
             (200, 0, 40, 100),                     # another person
             (205, 10, 20, 40),                     # weaker upper-body hit inside the second person
             (100, 0, 40, 100)]                     # a third, touching nobody
    scores = [0.7, 0.9, 0.6, 0.5, 0.1]
    assert non_max_suppression(boxes, scores, iou_threshold=0.4) == [1, 2, 4]
    assert non_max_suppression(boxes, scores, iou_threshold=0.4, inside_fraction=1.0) == [1, 2, 3, 4]
    assert non_max_suppression(boxes, scores, iou_threshold=1.0, inside_fraction=1.0) == [1, 0, 2, 3, 4]
    assert non_max_suppression([], [], 0.4) == []


def test_nms_drops_a_weaker_box_around_a_stronger_nested_one():
    boxes = [(100, 100, 40, 100), (110, 130, 20, 50)]  # a whole-person window around a body-part hit
    assert non_max_suppression(boxes, [0.6, 0.8], iou_threshold=0.4) == [1]
    assert non_max_suppression(boxes, [0.6, 0.8], iou_threshold=0.4, inside_fraction=1.0) == [1, 0]


def test_groundtruth_backend_passes_boxes_through():
    boxes = [(10, 20, 30, 80), (100, 5, 12, 40)]
    assert groundtruth_detections(boxes) == [Detection((10.0, 20.0, 30.0, 80.0), 1.0),
                                             Detection((100.0, 5.0, 12.0, 40.0), 1.0)]
    assert [d.score for d in groundtruth_detections(boxes, [0.3, 0.8])] == [0.3, 0.8]
    with pytest.raises(ValueError):
        groundtruth_detections(boxes, [0.3])


def test_external_boxes_are_checked_against_their_image():
    given = [((10, 20, 30, 80), 0.9), ((0, 0, 0, 10), 0.5), ((320, 0, 10, 10), 0.5), ((5, 5, 10, 10), 1.5),
             ((5, 5, 10, 10), float("nan")), ((300, 230, 40, 40), 0.2)]
    kept, reasons = external_detections(given, 320, 240)
    assert kept == [Detection((10.0, 20.0, 30.0, 80.0), 0.9), Detection((300.0, 230.0, 40.0, 40.0), 0.2)]
    assert reasons == ["box (0, 0, 0, 10) is empty", "box (320, 0, 10, 10) is outside the 320x240 image",
                       "box (5, 5, 10, 10): score 1.5 is not in 0..1", "box (5, 5, 10, 10): score nan is not in 0..1"]


def test_boxes_mapped_into_the_dewarped_view_keep_the_centre_ray():
    rig = scaled_rig(default_rig(), 0.25)
    camera = PerspectiveDewarper(rig.fisheye, 200, 150, hfov_deg=100.0).camera
    cx, cy = rig.fisheye.cx, rig.fisheye.cy
    (d,) = detections_in_view([Detection((cx - 5, cy - 20, 10, 40), 0.7)], rig.fisheye, camera)
    x, y, w, h = d.box
    # Near the optical axis both are pinhole-like: scale by the focal length ratio.
    ratio = camera.fx / rig.fisheye.central_fx
    assert (x + w / 2, y + h / 2) == pytest.approx((camera.cx, camera.cy), abs=0.6)
    assert h == pytest.approx(40 * ratio, rel=0.05) and d.score == 0.7
    # A box at the fisheye's rim (beyond the 100 deg view) has nothing inside the dewarped image.
    assert detections_in_view([Detection((0, cy - 10, 5, 20), 1.0)], rig.fisheye, camera) == []


def test_settings_are_checked():
    with pytest.raises(ValueError, match="win_stride"):
        HogSettings(win_stride=12)
    with pytest.raises(ValueError, match="scale"):
        HogSettings(scale=1.0)


def test_hog_finds_people_in_video_frames(shared_data):
    capture = cv2.VideoCapture(str(shared_data / "video" / "vtest.avi"))
    frames = []
    for index in range(301):
        ok, frame = capture.read()
        assert ok, f"vtest.avi ended at frame {index}"
        if index % 100 == 0:
            frames.append(frame)
    capture.release()
    detector = HogDetector(HogSettings(resize=1.0))
    counts = []
    for frame in frames:
        detections = detector.detect(frame)
        counts.append(len(detections))
        for d in detections:
            x, y, w, h = d.box
            assert 0.5 <= d.score <= 1.0 and 1.6 < h / w < 2.4  # upright person-shaped, HOG hits only
            assert -16 <= x and x + w <= frame.shape[1] + 16 and -16 <= y and y + h <= frame.shape[0] + 16
    # Several people (about seven) walk through each of these frames; HOG finds some, not dozens.
    assert all(1 <= c <= 15 for c in counts) and sum(counts) >= 8, counts
    assert detector.detect(np.zeros((100, 50, 3), np.uint8)) == []  # smaller than one window
    assert detector.detect(np.full((300, 300), 128, np.uint8)) == []  # no gradients, no people
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(np.zeros((300, 300), np.uint16))
