"""ONNX person detector: generated models run in onnxruntime for each output layout, letterbox
boxes mapped back to the image, NMS, the person class filter, bad model files refused."""
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from onnx import TensorProto, helper

from bifocal_reid_ros.cli import detect
from bifocal_reid_ros.onnx_session import OnnxModelError
from bifocal_reid_ros.perception.onnx_detection import (OnnxDetectionModel, OnnxDetectorSettings, OnnxPersonDetector,
                                                        decide_layout)
from onnx_models import _save, bright_box_model, brightness_count_model, constant_output_model, image_input
from test_detection_eval import run


def detector(path, layout="auto", input_size=None, **settings):
    return OnnxPersonDetector(OnnxDetectionModel(path, layout, input_size), OnnxDetectorSettings(**settings))


def rectangle_image(width, height, box):
    image = np.zeros((height, width, 3), np.uint8)
    x, y, w, h = box
    image[y:y + h, x:x + w] = 255
    return image


@pytest.mark.parametrize("size, box", [
    ((640, 320), (100, 60, 200, 140)),   # shrunk by 2, padded above and below
    ((160, 80), (20, 10, 40, 30)),       # enlarged by 2
    ((640, 1280), (40, 200, 120, 400)),  # shrunk by 4, padded left and right
])
def test_a_box_in_the_image_comes_back_exactly_through_the_letterbox(tmp_path, size, box):
    # The model finds the bright rectangle in its (letterboxed) input: the box it reports is in
    # network-input pixels, and must come back to the rectangle drawn in the original image.
    found = detector(bright_box_model(tmp_path / "box.onnx", size=(320, 320))).detect(rectangle_image(*size, box))
    assert len(found) == 1
    assert found[0].box == pytest.approx(box, abs=1e-6)
    assert found[0].score == pytest.approx(0.9 * 0.95)


def test_a_box_comes_back_within_a_network_pixel_at_an_uneven_scale(tmp_path):
    box = (101, 57, 133, 201)
    found = detector(bright_box_model(tmp_path / "box.onnx")).detect(rectangle_image(500, 375, box))
    # 500 px -> 320 px: one network pixel is 1.5625 image pixels; the edges are resampled.
    assert found[0].box == pytest.approx(box, abs=1.5625)


def test_grey_images_are_taken_as_rgb(tmp_path):
    grey = rectangle_image(640, 320, (100, 60, 200, 140))[..., 0]
    found = detector(bright_box_model(tmp_path / "box.onnx")).detect(grey)
    assert found[0].box == pytest.approx((100, 60, 200, 140))


def yolov8_output(rows):
    """1 x (4 + C) x N from rows (cx, cy, w, h, class scores...)."""
    return np.asarray(rows, np.float32).T[None]


# Input 64x64 = the image: the letterbox is the identity, boxes come back as the model gives them.
ROWS = [  # cx, cy, w, h, person, bicycle, car
    (20, 30, 10, 20, 0.9, 0.0, 0.0),     # A: kept
    (21, 31, 10, 20, 0.8, 0.0, 0.0),     # B: IoU with A about 0.75 -> suppressed
    (26, 30, 10, 20, 0.7, 0.0, 0.0),     # C: IoU with A 0.25 -> kept
    (50, 40, 8, 16, 0.5, 0.0, 0.95),     # D: best class is car -> not a person
    (10, 10, 6, 12, 0.1, 0.0, 0.0),      # E: below the threshold
    (40, 20, 12, 24, 0.6, 0.2, 0.0),     # F: kept
    *[(0, 0, 0, 0, 0.0, 0.0, 0.0)] * 4,  # padding anchors
]
EXPECTED = [(15, 20, 10, 20, 0.9), (21, 20, 10, 20, 0.7), (34, 8, 12, 24, 0.6)]


def as_tuples(found):
    """Flat box and score values of the detections, in order (pytest.approx takes flat lists)."""
    return [v for d in found for v in (*d.box, d.score)]


def flat(rows):
    return [v for row in rows for v in row]


def test_yolov8_layout_nms_keeps_the_right_boxes_and_the_class_filter_drops_non_persons(tmp_path):
    path = constant_output_model(tmp_path / "v8.onnx", yolov8_output(ROWS))
    det = detector(path, score_threshold=0.25, nms_iou=0.45)
    assert det.model.layout == "yolov8" and det.model.num_classes == 3
    assert as_tuples(det.detect(np.zeros((64, 64, 3), np.uint8))) == pytest.approx(flat(EXPECTED))
    # Without suppression B comes back; with class 2 (car) only D.
    loose = detector(path, nms_iou=0.9).detect(np.zeros((64, 64, 3), np.uint8))
    assert len(loose) == 4 and loose[1].box == pytest.approx((16, 21, 10, 20))
    (car,) = detector(path, class_id=2).detect(np.zeros((64, 64, 3), np.uint8))
    assert car.box == pytest.approx((46, 32, 8, 16)) and car.score == pytest.approx(0.95)


def test_yolov5_layout_multiplies_objectness_and_maps_through_the_letterbox(tmp_path):
    rows = np.zeros((12, 7), np.float32)  # cx, cy, w, h, objectness, person, bicycle
    rows[0] = (32, 32, 16, 16, 0.8, 0.9, 0.1)
    rows[1] = (10, 10, 8, 8, 0.2, 0.9, 0.0)   # 0.2 x 0.9 = 0.18: below 0.25
    rows[2] = (50, 30, 8, 8, 0.9, 0.3, 0.6)   # a bicycle
    det = detector(constant_output_model(tmp_path / "v5.onnx", rows[None]))
    assert det.model.layout == "yolov5" and det.model.num_classes == 2
    # A 128x64 image in the 64x64 input: scale 0.5, 16 px of grey above and below.
    (person,) = det.detect(np.zeros((64, 128, 3), np.uint8))
    assert person.box == pytest.approx((48, 16, 32, 32)) and person.score == pytest.approx(0.72)


def test_end_to_end_layout_filters_the_class_and_the_threshold_without_nms(tmp_path):
    rows = np.zeros((10, 6), np.float32)  # x1, y1, x2, y2, score, class
    rows[0] = (10, 10, 30, 50, 0.9, 0)
    rows[1] = (11, 11, 31, 51, 0.8, 0)    # overlaps row 0: NMS was the exporter's business
    rows[2] = (40, 10, 60, 50, 0.9, 2)    # a car
    rows[3] = (40, 10, 60, 50, 0.2, 0)    # below the threshold
    det = detector(constant_output_model(tmp_path / "e2e.onnx", rows[None]))
    assert det.model.layout == "end2end"
    found = det.detect(np.zeros((64, 64, 3), np.uint8))
    assert as_tuples(found) == pytest.approx(flat([(10, 10, 20, 40, 0.9), (11, 11, 20, 40, 0.8)]))


def test_an_end_to_end_output_may_change_its_count_of_detections(tmp_path):
    rows = np.zeros((1, 10, 6), np.float32)
    rows[0, :, :4] = (10, 10, 30, 50)
    rows[0, :, 4] = np.linspace(0.9, 0.5, 10)
    det = detector(brightness_count_model(tmp_path / "count.onnx", rows))
    assert det.model.layout == "end2end" and det.model.output_shape == (1, 4, 6)
    assert det.detect(np.zeros((64, 64, 3), np.uint8)) == []
    assert len(det.detect(np.full((64, 64, 3), 255, np.uint8))) == 10


def test_boxes_are_clipped_to_the_image(tmp_path):
    rows = np.zeros((10, 6), np.float32)
    rows[0] = (-5, 50, 20, 80, 0.9, 0)
    (found,) = detector(constant_output_model(tmp_path / "e2e.onnx", rows[None])).detect(
        np.zeros((64, 64, 3), np.uint8))
    assert found.box == pytest.approx((0, 50, 20, 14))


def test_layout_is_decided_from_the_output_shape():
    assert decide_layout((1, 84, 8400)) == "yolov8"
    assert decide_layout((1, 25200, 85)) == "yolov5"
    assert decide_layout((1, 300, 6)) == "end2end"
    assert decide_layout((1, 300, 6), "yolov5") == "yolov5"  # a one-class YOLOv5 export
    assert decide_layout((1, 0, 6)) == "end2end"  # a dynamic count, nothing found
    for shape in [(1, 10, 4), (1, 8400), (2, 84, 8400), (1, 4, 4)]:
        with pytest.raises(OnnxModelError, match="matches no known detection layout"):
            decide_layout(shape)
    with pytest.raises(OnnxModelError, match="does not fit layout end2end"):
        decide_layout((1, 25200, 85), "end2end")


def test_the_input_size_comes_from_the_model_or_the_parameter_for_dynamic_dims(tmp_path):
    rows = np.zeros((10, 6), np.float32)
    path = constant_output_model(tmp_path / "dyn.onnx", rows[None], input_shape=(1, 3, "height", "width"))
    with pytest.raises(OnnxModelError, match="dynamic input size"):
        OnnxDetectionModel(path)
    assert OnnxDetectionModel(path, input_size=(96, 128)).input_size == (96, 128)
    fixed = constant_output_model(tmp_path / "fixed.onnx", rows[None])
    assert OnnxDetectionModel(fixed).input_size == (64, 64)
    with pytest.raises(OnnxModelError, match="fixed input size 64x64"):
        OnnxDetectionModel(fixed, input_size=(96, 128))


def test_bad_model_files_are_refused_with_the_problem_named(tmp_path):
    with pytest.raises(OnnxModelError, match="does not exist"):
        OnnxDetectionModel(tmp_path / "absent.onnx")
    with pytest.raises(OnnxModelError, match="no ONNX model file given"):
        OnnxDetectionModel("")
    (tmp_path / "text.onnx").write_text("not a model")
    with pytest.raises(OnnxModelError, match="not a valid ONNX file"):
        OnnxDetectionModel(tmp_path / "text.onnx")
    rows = np.zeros((1, 10, 6), np.float32)
    with pytest.raises(OnnxModelError, match="has rank 3"):
        OnnxDetectionModel(constant_output_model(tmp_path / "rank.onnx", rows, input_shape=(1, 3, 64)))
    with pytest.raises(OnnxModelError, match="has 1 channels"):
        OnnxDetectionModel(constant_output_model(tmp_path / "grey.onnx", rows, input_shape=(1, 1, 64, 64)))
    with pytest.raises(OnnxModelError, match=r"output shape \[1, 10, 4\] matches no known detection layout"):
        OnnxDetectionModel(constant_output_model(tmp_path / "layout.onnx", np.zeros((1, 10, 4), np.float32)))
    with pytest.raises(OnnxModelError, match="class_id 5 is not among the 3 classes"):
        detector(constant_output_model(tmp_path / "v8.onnx", yolov8_output(ROWS)), class_id=5)


def test_a_detector_with_a_fixed_batch_of_several_images_is_refused(tmp_path):
    rows = np.zeros((1, 10, 6), np.float32)
    with pytest.raises(OnnxModelError, match="fixed batch of 4"):
        OnnxDetectionModel(constant_output_model(tmp_path / "b4.onnx", rows, input_shape=(4, 3, 64, 64)))


def test_a_model_with_two_inputs_is_refused(tmp_path):
    nodes = [helper.make_node("Add", ["images", "other"], ["output0"])]
    path = _save(tmp_path / "two.onnx", nodes, [image_input(), image_input(name="other")],
                 [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 3, 64, 64])])
    with pytest.raises(OnnxModelError, match="has 2 inputs"):
        OnnxDetectionModel(path)


def test_bifocal_detect_runs_the_onnx_backend_on_an_image_folder(tmp_path, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    box = (100, 60, 200, 140)
    cv2.imwrite(str(folder / "0001.png"), rectangle_image(640, 320, box))
    model = bright_box_model(tmp_path / "box.onnx")
    assert detect.main([str(folder), "--backend", "onnx", "--model", model, "--format", "json"]) == 0
    (frame,) = json.loads(capsys.readouterr().out)["frames"]
    assert frame["boxes"] == [list(box)] and frame["scores"] == [pytest.approx(0.855)]
    assert detect.main([str(folder), "--backend", "onnx"]) == 2
    assert "--backend onnx needs --model" in capsys.readouterr().err
    assert detect.main([str(folder), "--backend", "onnx", "--model", str(tmp_path / "absent.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bifocal_detect_eval_runs_the_onnx_backend_and_needs_its_file(tmp_path):
    scenario = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "security_4m.yaml"
    silent = constant_output_model(tmp_path / "none.onnx", np.zeros((1, 10, 6), np.float32))  # finds nobody
    out = run("bifocal_reid_ros.cli.detect_eval", str(scenario), "--backend", "onnx", "--onnx-model", silent,
              "--every", "60", "--out", str(tmp_path / "o"))
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "o" / "evaluation.json").read_text())["results"]["onnx"]
    bands = [b for view in result["views"].values() for b in view]
    assert sum(b["truths"] for b in bands) >= 8 and all(b["detections"] == 0 for b in bands)
    out = run("bifocal_reid_ros.cli.detect_eval", str(scenario), "--backend", "onnx", "--out", str(tmp_path / "p"))
    assert out.returncode == 1 and "no ONNX model file given" in out.stderr
