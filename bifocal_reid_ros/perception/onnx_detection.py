"""Person detector from a YOLO-family ONNX export the user supplies (onnxruntime, CPU).

Pre-processing is the Ultralytics letterbox: the image is scaled by ``r = min(H / h, W / w)``
to ``round(w r) x round(h r)`` (INTER_LINEAR), centred on an H x W canvas of grey 114, taken as
RGB / 255 in NCHW. A grey image is repeated into three channels. Output boxes are in pixels of
the network input and are mapped back through the exact per-axis scale and offset of that
letterbox, then clipped to the image.

Output layouts (the model's first output; ``layout: auto`` decides from its shape, found by
running the model once at load, A x B after the batch dimension of 1):

* ``yolov5``: 1 x N x (5 + C) rows ``cx, cy, w, h, objectness, C class scores``; score =
  objectness x class score;
* ``yolov8`` (also YOLOv11): 1 x (4 + C) x N, columns ``cx, cy, w, h, C class scores``, no
  objectness;
* ``end2end``: 1 x N x 6 rows ``x1, y1, x2, y2, score, class`` with NMS already applied
  (Ultralytics ``nms=True``, YOLOv10).

``auto``: 5 <= A < B is yolov8 (few channels, many anchors); otherwise B = 6 is end2end and
B >= 7 yolov5. A one-class YOLOv5 export (B = 6) needs ``layout: yolov5``, an end-to-end export
whose count of detections varies and gave 5 or more rows for the blank image at load
``layout: end2end``. Anything else is refused
with the shape and the layouts it was compared with.

As in Ultralytics (single label per box), a box's class is its best-scoring class: a box is a
person when that class is ``class_id`` and its score reaches ``score_threshold``; class-free
IoU NMS (``nms_iou``) follows, except for end2end. At most ``MAX_CANDIDATES`` best candidates
enter NMS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..onnx_session import OnnxImageModel, OnnxModelError
from .detection import Detection, non_max_suppression

LAYOUTS = ("auto", "yolov5", "yolov8", "end2end")
PAD_VALUE = 114          # letterbox border grey (Ultralytics)
MAX_CANDIDATES = 1000    # bounds NMS's pairwise IoU matrix when the threshold is low
_KNOWN = "YOLOv5 1 x N x (5 + C), YOLOv8/v11 1 x (4 + C) x N, end-to-end 1 x N x 6 (x1, y1, x2, y2, score, class)"


@dataclass(frozen=True)
class Letterbox:
    """Where the image lies in the network input: per-axis scale and the top-left offset."""

    scale_x: float
    scale_y: float
    left: int
    top: int

    def to_image(self, xyxy: np.ndarray) -> np.ndarray:
        """(N, 4) x0, y0, x1, y1 in network-input pixels -> the same box in image pixels."""
        out = np.asarray(xyxy, dtype=np.float64).copy()
        out[:, 0::2] = (out[:, 0::2] - self.left) / self.scale_x
        out[:, 1::2] = (out[:, 1::2] - self.top) / self.scale_y
        return out


def letterbox(image: np.ndarray, size) -> tuple[np.ndarray, Letterbox]:
    """Letterbox an RGB (or grey) uint8 image into ``size`` = (H, W).

    Returns the 1 x 3 x H x W float32 tensor in 0..1 and the Letterbox to map boxes back.
    """
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3) \
            or (image.ndim == 3 and image.shape[2] not in (1, 3)) or 0 in image.shape[:2]:
        raise ValueError(f"image: expected uint8 (H, W) or (H, W, 3), got "
                         f"{getattr(image, 'dtype', type(image).__name__)} {getattr(image, 'shape', '')}")
    if image.ndim == 2 or image.shape[2] == 1:
        image = cv2.cvtColor(image.reshape(image.shape[:2]), cv2.COLOR_GRAY2RGB)
    height, width = size
    h, w = image.shape[:2]
    r = min(height / h, width / w)
    new_w, new_h = max(1, round(w * r)), max(1, round(h * r))
    left, top = (width - new_w) // 2, (height - new_h) // 2
    canvas = np.full((height, width, 3), PAD_VALUE, np.uint8)
    canvas[top:top + new_h, left:left + new_w] = image if (new_w, new_h) == (w, h) else \
        cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    tensor = canvas.transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    return tensor, Letterbox(new_w / w, new_h / h, left, top)


def decide_layout(shape, layout: str = "auto") -> str:
    """Decide the layout of an output of ``shape`` (``layout`` checked against it unless auto).

    Raises OnnxModelError when the shape fits no known layout (or not the one asked for).
    """
    shape = tuple(int(v) for v in shape)
    if layout not in LAYOUTS:
        raise OnnxModelError(f"layout {layout!r} is not one of {', '.join(LAYOUTS)}")
    if len(shape) != 3 or shape[0] != 1:
        raise OnnxModelError(f"output shape {list(shape)} matches no known detection layout ({_KNOWN})")
    rows, cols = shape[1:]
    fits = {"yolov5": rows > 0 and cols >= 6, "yolov8": rows >= 5 and cols > 0, "end2end": cols == 6}
    if layout != "auto":
        if not fits[layout]:
            raise OnnxModelError(f"output shape {list(shape)} does not fit layout {layout} ({_KNOWN})")
        return layout
    # YOLOv8 has 4 box rows and at least one class; fewer rows are a short end-to-end output.
    found = "yolov8" if 5 <= rows < cols else "end2end" if cols == 6 else "yolov5" if cols >= 7 else None
    if found is None or not fits[found]:
        raise OnnxModelError(f"output shape {list(shape)} matches no known detection layout ({_KNOWN})")
    return found


def num_classes(shape, layout: str) -> int | None:
    """Class count of a YOLOv5/v8 output; None for end2end (classes are ids, not columns)."""
    return {"yolov5": shape[2] - 5, "yolov8": shape[1] - 4}.get(layout)


class OnnxDetectionModel:
    """A YOLO-family ONNX file loaded and its output layout decided (one run at load).

    Raises OnnxModelError naming the file and the problem (see OnnxImageModel and ``decide_layout``).
    """

    def __init__(self, path, layout: str = "auto", input_size=None):
        self.image_model = OnnxImageModel(path, input_size)
        if self.image_model.batch not in (None, 1):
            raise OnnxModelError(f"ONNX model {str(self.image_model.path)!r} has a fixed batch of "
                                 f"{self.image_model.batch}; a detector takes one image (batch 1 or dynamic)")
        height, width = self.image_model.input_size
        outputs = self.image_model.run(np.full((1, 3, height, width), PAD_VALUE / 255.0, np.float32))
        self.output_shape = tuple(outputs[0].shape)
        try:
            self.layout = decide_layout(self.output_shape, layout)
        except OnnxModelError as err:
            raise OnnxModelError(f"ONNX model {str(self.image_model.path)!r}: {err}") from None
        self.num_classes = num_classes(self.output_shape, self.layout)

    @property
    def input_size(self) -> tuple[int, int]:
        """Network input (height, width)."""
        return self.image_model.input_size

    def candidates(self, tensor: np.ndarray, class_id: int, score_threshold: float):
        """Run the model; boxes whose best class is ``class_id`` with a score >= ``score_threshold``.

        Returns (N, 4) x0, y0, x1, y1 in network-input pixels and (N,) scores.
        """
        out = self.image_model.run(tensor)[0]
        # The end-to-end count of detections may vary; anchors and classes may not.
        if tuple(out.shape) != self.output_shape and not (self.layout == "end2end" and out.ndim == 3
                                                          and out.shape[0] == 1 and out.shape[2] == 6):
            raise ValueError(f"output shape {list(out.shape)} differs from the {list(self.output_shape)} at load")
        out = out[0].astype(np.float32, copy=False)
        if self.layout == "end2end":
            keep = (np.rint(out[:, 5]) == class_id) & (out[:, 4] >= score_threshold)
            return out[keep, :4], out[keep, 4]
        # The wanted class first, so the best class is only looked for among the few that pass.
        if self.layout == "yolov8":  # rows: one per anchor, cx, cy, w, h, [objectness,] class scores
            rows, first, objectness = out.T, 4, np.ones(out.shape[1], np.float32)
        else:
            rows, first, objectness = out, 5, out[:, 4]
        score = rows[:, first + class_id] * objectness
        passed = np.flatnonzero(score >= score_threshold)
        classes = rows[passed, first:] * objectness[passed, None]
        keep = passed[np.argmax(classes, axis=1) == class_id] if len(passed) else passed
        centre, half = rows[keep, :2], rows[keep, 2:4] / 2
        return np.hstack([centre - half, centre + half]), score[keep]


@dataclass(frozen=True)
class OnnxDetectorSettings:
    """What the detector keeps of the model's output."""

    class_id: int = 0                # COCO person
    score_threshold: float = 0.25    # lowest kept score, 0..1
    nms_iou: float = 0.45            # IoU above which the weaker of two boxes is dropped

    def __post_init__(self):
        if self.class_id < 0:
            raise ValueError(f"class_id: must be >= 0, got {self.class_id!r}")
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold: must be within [0, 1], got {self.score_threshold!r}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou: must be within [0, 1], got {self.nms_iou!r}")


class OnnxPersonDetector:
    """People (``settings.class_id``) found by an OnnxDetectionModel in RGB or grey uint8 images."""

    def __init__(self, model: OnnxDetectionModel, settings: OnnxDetectorSettings = OnnxDetectorSettings()):
        if model.num_classes is not None and settings.class_id >= model.num_classes:
            raise OnnxModelError(f"class_id {settings.class_id} is not among the {model.num_classes} classes of "
                                 f"ONNX model {str(model.image_model.path)!r}")
        self.model, self.settings = model, settings

    def detect(self, image: np.ndarray) -> list[Detection]:
        """People in an RGB (not BGR) or grey uint8 image; boxes (x, y, w, h) in its pixels."""
        tensor, box = letterbox(image, self.model.input_size)
        s = self.settings
        xyxy, scores = self.model.candidates(tensor, s.class_id, s.score_threshold)
        keep = np.argsort(-scores, kind="stable")[:MAX_CANDIDATES]
        h, w = image.shape[:2]
        boxes = box.to_image(xyxy[keep])
        boxes[:, 0::2] = np.clip(boxes[:, 0::2], 0.0, w)
        boxes[:, 1::2] = np.clip(boxes[:, 1::2], 0.0, h)
        xywh = np.column_stack([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]])
        valid = (xywh[:, 2] > 0) & (xywh[:, 3] > 0)
        xywh, scores = xywh[valid], scores[keep][valid]
        # The exports emit probabilities; the clip only guards the 0..1 score contract.
        scores = np.clip(scores, 0.0, 1.0)
        order = range(len(xywh)) if self.model.layout == "end2end" else \
            non_max_suppression(xywh, scores, s.nms_iou, inside_fraction=math.inf)  # IoU alone
        return [Detection(tuple(float(v) for v in xywh[i]), float(scores[i])) for i in order]
