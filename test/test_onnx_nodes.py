"""The ONNX backends in their nodes over DDS: detector_node with backend onnx finds the box a
generated model reports in a BGR image stream; bad ONNX files stop detector_node and reid_node
at start with the problem named; reid_node refuses a gallery of another ONNX model."""
import numpy as np
import pytest

from bifocal_reid_msgs.msg import PersonDetectionArray
from bifocal_reid_ros.reid.gallery import Gallery
from bifocal_reid_ros.reid.matcher import Matcher
from bifocal_reid_ros.ros_io.detections import detections_from_array
from onnx_models import bright_box_model, embedding_model
from ros_harness import RectilinearFeed
from rigs import rig_for_size, write_rig

WIDTH, HEIGHT = 320, 160
BOX = (100, 40, 60, 100)  # (x, y, w, h), even edges: the 2x letterbox keeps them exact


def test_onnx_backend_publishes_the_models_box_in_image_pixels(ros, tmp_path):
    # Bright box in a 320x160 image, 640x640 network input: enlarged by 2, padded above and below.
    # The model's person score is 0.9 x 0.95; the bicycle class must not matter. It looks at the red
    # channel: a blue patch of the BGR image is found too unless the node hands the model RGB.
    model = bright_box_model(tmp_path / "box.onnx", size=(640, 640), classes=(0.95, 0.2), red_only=True)
    write_rig(tmp_path / "rig.yaml", WIDTH, HEIGHT)
    detector = ros.start("detector_node", params_file=tmp_path / "rig.yaml",
                         params={"backend": "onnx", "onnx.model": model, "views": ["rectilinear"],
                                 "tracker.min_hits": 1})
    feed = RectilinearFeed(ros, rig_for_size(WIDTH, HEIGHT))
    out = ros.collect(PersonDetectionArray, "rectilinear/detections")
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    x, y, w, h = BOX
    image[y:y + h, x:x + w] = (255, 255, 255)
    image[0:20, 0:40] = (255, 0, 0)  # blue in BGR
    assert feed.until(detector, image, lambda: len(out) and out.messages[-1].detections), detector.output()
    (track_id, box, score), = detections_from_array(out.messages[-1])
    assert np.asarray(box, float) == pytest.approx(BOX, abs=1e-3) and score == pytest.approx(0.855, abs=1e-4)
    assert track_id >= 1 and "yolov5 layout" in detector.output() and detector.returncode is None


@pytest.mark.parametrize("file, reason", [
    ("absent.onnx", "does not exist"),
    ("text.onnx", "not a valid ONNX file"),
    ("", "no ONNX model file given"),
])
def test_detector_node_refuses_a_bad_onnx_file_at_start(ros, tmp_path, file, reason):
    (tmp_path / "text.onnx").write_text("no model here")
    write_rig(tmp_path / "rig.yaml", WIDTH, HEIGHT)
    path = str(tmp_path / file) if file else ""
    detector = ros.start("detector_node", params_file=tmp_path / "rig.yaml",
                         params={"backend": "onnx", "onnx.model": path, "views": ["rectilinear"]})
    assert detector.wait(30) == 1
    assert "backend onnx: onnx.model:" in detector.output() and reason in detector.output(), detector.output()


def test_reid_node_refuses_a_bad_onnx_file_and_a_gallery_of_another_onnx_model(ros, tmp_path):
    (tmp_path / "text.onnx").write_text("no model here")
    params = {"view": "rectilinear", "feature": "onnx", "gallery": str(tmp_path / "g.sqlite")}
    node = ros.start("reid_node", params={**params, "onnx.model": str(tmp_path / "text.onnx")})
    assert node.wait(30) == 1
    assert "not a valid ONNX file" in node.output(), node.output()
    first, second = embedding_model(tmp_path / "first.onnx"), embedding_model(tmp_path / "second.onnx", seed=3)
    matcher = Matcher.load("", "onnx", {"model": first})
    Gallery.open(tmp_path / "g.sqlite", matcher.model_id, matcher.dim).close()
    node = ros.start("reid_node", params={**params, "onnx.model": second})
    assert node.wait(30) == 1
    assert "was made for model_id" in node.output(), node.output()
    node = ros.start("reid_node", params={**params, "onnx.model": first})
    assert ros.wait_for(lambda: "onnx+cosine" in node.output(), 30, process=node), node.output()
    assert node.returncode is None
