"""detector_node: people detected and tracked per view, one track id per person across views.

``backend: stereo`` (perception/stereo_detection.py) subscribes the rectified overlap pair
(``stereo/{rectilinear,fisheye}/image_rect`` + ``camera_info``), ``rectilinear/image_raw`` (appearance
verification, far people) and, for the fisheye view, ``fisheye/dewarped/camera_info`` (its header and
camera: the dewarped boxes come from the stereo candidates, so the dewarped image itself is not
needed); all of one stamp are processed together, as
consecutive frames (``StereoSequenceDetector``: the far search spread over ``stereo.far_phases`` sets).
Otherwise it subscribes per view in ``views`` either the image (``backend: appearance``, the
multi-scale HOG of perception/appearance.py, ``hog``, the plain OpenCV detector, or ``onnx``,
a YOLO-family ONNX file ``onnx.model`` run by onnxruntime, perception/onnx_detection.py) -
``rectilinear/image_raw`` and, for the fisheye, the near-path view ``fisheye/dewarped/image``
(``fisheye.view: dewarped``) or ``fisheye/image_raw`` (``fisheye.view: raw``) - or another
detector's boxes on ``<view>/external/detections`` (``backend: external``: PersonDetectionArray,
header stamp and frame copied from the image the boxes were found in, rectilinear boxes in
``rectilinear/image_raw``, fisheye boxes in the image ``external.fisheye_image`` names; track
ids in the input are ignored). The simulator's ground truth is one such detector: remap
``<view>/external/detections`` to camera_node's ``<view>/groundtruth/detections``. Publishes
``fisheye/detections`` and ``rectilinear/detections`` (PersonDetectionArray, header copied
from the input, track ids shared across the views in the overlap).

Fisheye boxes are always in the coordinates of the fisheye image the near path uses: with
``fisheye.view: dewarped`` raw-image boxes (external input from ``fisheye/image_raw``) are
mapped into the dewarped view. The cameras come from the CameraInfos received, never from
parameters: each view's image camera from its sibling (``rectilinear/camera_info``,
``fisheye/dewarped/camera_info`` or ``fisheye/camera_info``), the pose between the views
(cross-view association) from the raw pair's R and P, the ground plane from ``rig.mounting.*``;
a changed CameraInfo is followed.
Input arriving before the CameraInfos it needs is rejected with the reason. With both views,
the two inputs of one stamp are tracked together (exact stamp match, or within the tolerance
with ``approximate_sync``; each view's detections keep that view's stamp); a stamp whose
partner never arrives is counted as unpaired on ``/diagnostics``. The stereo backend detects in
a worker thread on the newest complete set only (ros_io/newest.py): sets that arrive while it
is busy replace each other, and the replaced ones are counted on ``/diagnostics`` (``stereo
sets``) instead of queueing behind.
"""

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from bifocal_reid_msgs.msg import PersonDetectionArray

from bifocal_reid_ros.perception.appearance import AppearanceDetector, AppearanceSettings
from bifocal_reid_ros.perception.cross_view import VIEWS, BifocalTracker, CrossViewMatcher
from bifocal_reid_ros.perception.detection import (BACKENDS, HogDetector, HogSettings, detections_in_view,
                                                   external_detections)
from bifocal_reid_ros.perception.onnx_detection import (LAYOUTS, OnnxDetectionModel, OnnxDetectorSettings,
                                                        OnnxPersonDetector)
from bifocal_reid_ros.perception.stereo_detection import (FAR_PHASES, StereoDetectionSettings, StereoPersonDetector,
                                                          StereoRig, StereoSequenceDetector)
from bifocal_reid_ros.perception.tracking import TrackerSettings
from bifocal_reid_ros.ros_io.camera_info import CameraInfoError, camera_info_key, model_from_camera_info, \
    stereo_from_camera_infos
from bifocal_reid_ros.ros_io.detections import detection_array, detections_from_array
from bifocal_reid_ros.ros_io.image import ImageConversionError, convert_encoding, decoded, image_to_array
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, InputMonitor, sync_params
from bifocal_reid_ros.ros_io.newest import NewestWins
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.rig_parameters import mounting_from_values, mounting_params
from bifocal_reid_ros.ros_io.spin import StartupError, main_for
from bifocal_reid_ros.ros_io.sync import stamp_key, stamp_seconds


def _views_reason(views) -> str | None:
    if not views or any(v not in VIEWS for v in views) or len(set(views)) != len(views):
        return f"views = {views!r} must list fisheye and/or rectilinear, each once"
    return None


def _stride_reason(stride) -> str | None:
    return None if stride % 8 == 0 else f"hog.win_stride = {stride} is not a multiple of the 8 px HOG cell"


def _cross_reason(values) -> str | None:
    if values["backend"] == "stereo" and ("rectilinear" not in values["views"] or values["fisheye.view"] == "raw"):
        return "backend stereo needs the rectilinear view (verification, far people) and fisheye.view = dewarped"
    if values["external.fisheye_image"] == "dewarped" and values["fisheye.view"] == "raw":
        return "external.fisheye_image = dewarped needs fisheye.view = dewarped (boxes are not mapped back " \
               "into the raw fisheye image)"
    return None


PARAMS = [
    Param("backend", "stereo", "detector: stereo (upright clusters of person size in a coarse disparity of "
          "the rectified pair, verified by HOG at the scale their distance implies; HOG alone beyond stereo "
          "range), appearance (multi-scale HOG over a person-height range, one image per view), hog (plain "
          "OpenCV HOG), onnx (a YOLO-family ONNX export, onnx.model) or external (another detector's boxes "
          "on <view>/external/detections, e.g. the simulator's ground truth, tracked like detections)",
          choices=BACKENDS, read_only=True),
    Param("views", ["fisheye", "rectilinear"], "views to detect in", read_only=True, check=_views_reason),
    Param("fisheye.view", "dewarped", "fisheye image the boxes refer to: dewarped (fisheye/dewarped/image, "
          "the near path) or raw (fisheye/image_raw)", choices=("dewarped", "raw"), read_only=True),
    Param("external.fisheye_image", "raw", "image the external fisheye boxes were found in: raw "
          "(fisheye/image_raw; mapped into the dewarped view when fisheye.view is dewarped) or dewarped "
          "(fisheye/dewarped/image)", choices=("raw", "dewarped"), read_only=True),
    Param("hog.resize", 0.5, "image scale factor before HOG (people below ~100 px at this scale are missed)",
          min=0.05, max=4.0),
    Param("hog.win_stride", 8, "HOG window step [px of the resized image]", min=8, max=64, check=_stride_reason),
    Param("hog.scale", 1.05, "HOG pyramid step between detection scales", min=1.01, max=2.0),
    Param("hog.hit_threshold", 0.0, "minimum SVM margin of a HOG window hit", min=-5.0, max=10.0),
    Param("hog.nms_iou", 0.4, "overlap (IoU) above which the weaker of two boxes is suppressed", min=0.0, max=1.0),
    Param("appearance.min_height_px", 48.0, "smallest person searched by HOG (appearance backend and "
          "the stereo backend's far people) [px]", min=16.0, max=2000.0),
    Param("appearance.max_height_px", 600.0, "largest person searched by the appearance backend [px]",
          min=16.0, max=4000.0),
    Param("appearance.scale_step", 1.2, "ratio between HOG pyramid levels", min=1.01, max=2.0),
    Param("appearance.hit_threshold", 0.3, "minimum SVM margin of a HOG window hit", min=-5.0, max=10.0),
    Param("stereo.scale", 0.5, "resolution of the coarse disparity, relative to the rectified pair",
          min=0.1, max=1.0),
    Param("stereo.max_distance_m", 12.0, "stereo candidates up to this distance (HOG alone finds the farther) [m]",
          min=1.0, max=100.0),
    Param("stereo.verify_threshold", 0.0, "lowest HOG score (0..1) at which a stereo candidate is kept "
          "(0: person-sized shape alone)", min=0.0, max=1.0),
    Param("stereo.far_phases", FAR_PHASES, "frames one whole far-people HOG search is spread over (round robin "
          "over its levels; people found are re-verified near their box every frame); 1: all of it every frame",
          min=1, max=16),
    Param("stereo.far_thread", True, "run the far-people HOG search in a thread beside the coarse disparity and "
          "the stereo stage, and the stereo candidates' HOG in two threads (the same CPU, on both cores at once: "
          "shorter time per set); false: one after the other"),
    Param("onnx.model", "", "ONNX detector file for backend onnx (YOLOv5, YOLOv8/v11 or end-to-end export)",
          read_only=True),
    Param("onnx.layout", "auto", "output layout of onnx.model: auto (from its output shape), yolov5 "
          "(1 x N x (5 + C)), yolov8 (1 x (4 + C) x N) or end2end (1 x N x 6, NMS applied)", choices=LAYOUTS,
          read_only=True),
    Param("onnx.class_id", 0, "class of a person in onnx.model (0 in COCO)", min=0, max=100000, read_only=True),
    Param("onnx.score_threshold", 0.25, "lowest score of a kept ONNX detection", min=0.0, max=1.0),
    Param("onnx.nms_iou", 0.45, "overlap (IoU) above which the weaker of two ONNX detections is suppressed",
          min=0.0, max=1.0),
    Param("onnx.input_height", 0, "network input height for a model with dynamic dims; 0 = the model's [px]",
          min=0, max=8192, read_only=True),
    Param("onnx.input_width", 0, "network input width for a model with dynamic dims; 0 = the model's [px]",
          min=0, max=8192, read_only=True),
    Param("tracker.min_hits", 3, "consecutive detections before a track is published with an id", min=1, max=100),
    Param("tracker.max_misses", 5, "consecutive missed frames a track survives", min=0, max=1000),
    Param("tracker.max_distance", 1.0, "largest centre jump of a match [predicted box heights]", min=0.01, max=10.0),
    Param("tracker.max_size_ratio", 1.5, "largest box height ratio of a match", min=1.0, max=10.0),
    Param("cross_view.min_iou", 0.3, "minimum IoU of a rectilinear box projected into the fisheye view and "
          "a fisheye box for one person", min=0.01, max=1.0),
    Param("cross_view.link_frames", 3, "consecutive associations before two tracks with different ids "
          "are given one id", min=1, max=100),
    *sync_params(), *DIAGNOSTICS_PARAMS,
    *mounting_params(),
]

INFO_TOPICS = {"rectilinear": "rectilinear/camera_info", "fisheye": "fisheye/camera_info",
               "dewarped": "fisheye/dewarped/camera_info", "left": "stereo/rectilinear/camera_info",
               "right": "stereo/fisheye/camera_info"}
RECTIFIED = {"left": "stereo/rectilinear/image_rect", "right": "stereo/fisheye/image_rect"}


def needed_infos(views, dewarped: bool, raw_fisheye_input: bool, stereo: bool = False) -> list[str]:
    """Return the keys of INFO_TOPICS the configuration needs.

    Keys of INFO_TOPICS the configuration needs: each view's image camera, the raw fisheye
    to map raw-image boxes into the dewarped view, both raw infos for the pose between views,
    the rectified pair's for the stereo backend.
    """
    needed = {"left", "right", "rectilinear", "fisheye"} if stereo else set()
    if "rectilinear" in views:
        needed.add("rectilinear")
    if "fisheye" in views:
        needed.add("dewarped" if dewarped else "fisheye")
        if dewarped and raw_fisheye_input:
            needed.add("fisheye")
    if len(views) == 2:
        needed |= {"rectilinear", "fisheye"}
    return [key for key in INFO_TOPICS if key in needed]


class DetectorNode(Node):
    """The detector_node (module docstring): people detected and tracked per view."""

    def __init__(self, **options):  # rclpy Node options (bifocal_container: cli_args)
        super().__init__("detector_node", **options)
        self.schema = ParameterSchema(PARAMS, cross_check=_cross_reason)
        values = self.schema.declare(self)
        self.backend, self.views = values["backend"], tuple(values["views"])
        self.dewarped = values["fisheye.view"] == "dewarped"
        # External fisheye boxes found in the raw image are mapped into the dewarped view.
        self.raw_fisheye_input = self.backend == "external" and values["external.fisheye_image"] == "raw"
        self._reject = RejectionLog(self)
        self.tracker = BifocalTracker(self.views)
        self.inputs = InputMonitor(self._reject, self.schema)
        self.stereo = self.backend == "stereo"
        self.infos = {key: None for key in needed_infos(self.views, self.dewarped, self.raw_fisheye_input,
                                                        self.stereo)}
        self.info_keys = dict.fromkeys(self.infos)
        self.cameras = None  # built from the infos on demand
        for key in self.infos:
            self.inputs.subscribe(CameraInfo, INFO_TOPICS[key], lambda m, k=key: self._on_info(k, m),
                                  SENSOR_SUBSCRIBER)
        self.onnx_model = self._load_onnx(values) if self.backend == "onnx" else None
        self._build(values)
        # Each view's detections keep that view's stamp: reid_node pairs them with its image.
        keys = self.views + tuple(RECTIFIED) if self.stereo else self.views
        self.sync = self.inputs.pairing(keys, primary=self.views[0], idle=lambda: not self._wanted(),
                                        on_reject=lambda view, why: self._reject(f"{view} image", why))
        self.pubs = {v: self.inputs.publisher(PersonDetectionArray, f"{v}/detections", PUBLISHER) for v in VIEWS}
        for view in self.views:
            if self.backend == "external":
                self.inputs.subscribe(PersonDetectionArray, f"{view}/external/detections",
                                      lambda m, v=view: self._on_external(v, m), SENSOR_SUBSCRIBER)
            elif self.stereo:  # the fisheye member of a set is its dewarped camera_info (_on_info)
                if view == "rectilinear":
                    self.inputs.subscribe(Image, "rectilinear/image_raw",
                                          lambda m: self._on_stereo_input("rectilinear", m), SENSOR_SUBSCRIBER)
            else:
                topic = ("fisheye/dewarped/image" if values["fisheye.view"] == "dewarped" else "fisheye/image_raw") \
                    if view == "fisheye" else "rectilinear/image_raw"
                self.inputs.subscribe(Image, topic, lambda m, v=view: self._on_image(v, m), SENSOR_SUBSCRIBER)
        if self.stereo:
            # Detection takes longer than a frame on a loaded machine: it works on the newest set only.
            self.newest = NewestWins(self._reject, self._detect_stereo, "stereo sets")
            for key, topic in RECTIFIED.items():
                self.inputs.subscribe(Image, topic, lambda m, k=key: self._on_stereo_input(k, m), SENSOR_SUBSCRIBER)
        self.add_post_set_parameters_callback(lambda _: self._build(self.schema.values))
        source = f", external fisheye boxes from the {values['external.fisheye_image']} view" \
            if self.backend == "external" else ""
        self.get_logger().info(f"{self.backend} detection in {', '.join(self.views)}"
                               f" (fisheye boxes in the {values['fisheye.view']} view{source})")

    def _build(self, values):
        if self.backend == "hog":
            self.detector = HogDetector(HogSettings(values["hog.resize"], values["hog.win_stride"], values["hog.scale"],
                                                    values["hog.hit_threshold"], values["hog.nms_iou"]))
        elif self.backend == "onnx":
            self.detector = OnnxPersonDetector(self.onnx_model, OnnxDetectorSettings(
                values["onnx.class_id"], values["onnx.score_threshold"], values["onnx.nms_iou"]))
        elif self.backend in ("appearance", "stereo"):
            self.detector = AppearanceDetector(AppearanceSettings(
                values["appearance.min_height_px"], max(values["appearance.min_height_px"],
                                                        values["appearance.max_height_px"]),
                values["appearance.scale_step"], hit_threshold=values["appearance.hit_threshold"]))
        self.cameras = None  # the matcher takes min_iou and the mounting: rebuilt with the cameras

    def _load_onnx(self, values) -> OnnxDetectionModel:
        size = (values["onnx.input_height"], values["onnx.input_width"])
        try:
            model = OnnxDetectionModel(values["onnx.model"], values["onnx.layout"], size if any(size) else None)
            OnnxPersonDetector(model, OnnxDetectorSettings(values["onnx.class_id"]))  # the class exists
        except ValueError as err:  # OnnxModelError names the file and the problem
            raise StartupError(f"backend onnx: onnx.model: {err}") from None
        self.get_logger().info(f"onnx.model {model.image_model.path}: {model.layout} layout, output "
                               f"{list(model.output_shape)}, input {model.input_size[0]}x{model.input_size[1]}")
        return model

    def _on_info(self, key: str, msg: CameraInfo):
        content = camera_info_key(msg)
        if content != self.info_keys[key]:
            self.infos[key], self.info_keys[key], self.cameras = msg, content, None
            self.get_logger().info(f"{INFO_TOPICS[key]}: calibration {msg.width}x{msg.height} "
                                   f"k={[round(float(v), 3) for v in msg.k]}; cameras follow it")
        if self.stereo and key == "dewarped":  # published with each dewarped frame, with its header
            self._on_stereo_input("fisheye", msg)

    def _cameras(self) -> dict:
        """Image camera per view (and the raw fisheye); CameraInfoError naming what is missing or bad."""
        if self.cameras is not None:
            return self.cameras
        missing = [INFO_TOPICS[k] for k, msg in self.infos.items() if msg is None]
        if missing:
            raise CameraInfoError(f"no {', '.join(missing)} received yet")
        models = {}
        for key, msg in self.infos.items():
            try:
                models[key] = model_from_camera_info(msg)
            except CameraInfoError as err:
                raise CameraInfoError(f"{INFO_TOPICS[key]}: {err}") from None
        cameras = {"rectilinear": models.get("rectilinear"),
                   "fisheye": models.get("dewarped" if self.dewarped else "fisheye"),
                   "raw fisheye": models.get("fisheye")}
        values = self.schema.values
        settings = TrackerSettings(values["tracker.min_hits"], values["tracker.max_misses"],
                                   values["tracker.max_distance"], values["tracker.max_size_ratio"])
        matcher = None
        if len(self.views) == 2:
            stereo = stereo_from_camera_infos(self.infos["rectilinear"], self.infos["fisheye"])
            matcher = CrossViewMatcher(stereo.rectilinear, cameras["fisheye"], stereo.rotation, stereo.translation,
                                       mounting_from_values(values), values["cross_view.min_iou"])
        self.tracker.reconfigure(settings, matcher, values["cross_view.link_frames"])
        if self.stereo:
            cameras["stereo"] = self._stereo_detector(models, values)
        self.cameras = cameras
        return cameras

    def _stereo_detector(self, models: dict, values) -> StereoSequenceDetector:
        left, right = self.infos["left"], self.infos["right"]
        if right.p[0] <= 0 or right.p[3] >= 0:
            raise CameraInfoError(f"{INFO_TOPICS['right']}: P[0,3] = {right.p[3]} carries no baseline "
                                  "(a rectified right P holds -fx * baseline)")
        pose = stereo_from_camera_infos(self.infos["rectilinear"], self.infos["fisheye"])
        rig = StereoRig(models["left"], -right.p[3] / right.p[0], np.asarray(left.r, dtype=np.float64).reshape(3, 3),
                        models["rectilinear"], models.get("dewarped"), pose.rotation, pose.translation)
        try:
            settings = StereoDetectionSettings(scale=values["stereo.scale"],
                                               max_distance_m=values["stereo.max_distance_m"],
                                               verify_threshold=values["stereo.verify_threshold"])
        except ValueError as err:
            raise CameraInfoError(str(err)) from None
        # Consecutive sets of one rig: the far search spread over them (rebuilt with the cameras).
        return StereoSequenceDetector(StereoPersonDetector(rig, mounting_from_values(values), settings, self.detector,
                                                           values["stereo.far_thread"]), values["stereo.far_phases"])

    def _on_stereo_input(self, key: str, msg: Image | CameraInfo):
        """One message of the stereo backend's set; the set is detected once all four arrived."""
        if not self._wanted():
            return
        frame = self.sync.add(key, stamp_key(msg.header), msg)
        if frame is not None:
            self.newest.submit(frame)

    def _detect_stereo(self, frame: dict):
        """Detect and track one complete stereo set (in the worker thread: the newest set wins)."""
        try:
            cameras = self._cameras()
        except CameraInfoError as err:
            return self._reject("stereo set", str(err))
        expected = {"rectilinear": cameras["rectilinear"], "fisheye": cameras["fisheye"],
                    "left": cameras["stereo"].rig.rectified, "right": cameras["stereo"].rig.rectified}
        for key, m in frame.items():
            cam = expected[key]
            if (m.width, m.height) != (cam.width, cam.height):
                return self._reject(f"{key} image", f"size {m.width}x{m.height} differs from its camera_info's "
                                                    f"{cam.width}x{cam.height}")
        try:
            images = {k: decoded(image_to_array(frame[k]), frame[k].encoding)[0]
                      for k in ("left", "right", "rectilinear")}
            found = cameras["stereo"].detect(images["left"], images["right"], images["rectilinear"])
        except (ImageConversionError, ValueError) as err:
            return self._reject("stereo set", str(err))
        self._track({v: (frame[v].header, found[v]) for v in self.views})

    def _wanted(self) -> bool:
        return any(self.pubs[v].get_subscription_count() for v in self.views)

    def _on_image(self, view: str, msg: Image):
        if not self._wanted():
            return
        what = f"{view} image"
        try:
            camera = self._cameras()[view]
        except CameraInfoError as err:
            return self._reject(what, str(err))
        if (msg.width, msg.height) != (camera.width, camera.height):
            return self._reject(what, f"size {msg.width}x{msg.height} differs from the {view} camera "
                                      f"{camera.width}x{camera.height} (its camera_info)")
        try:
            pixels, encoding = decoded(image_to_array(msg), msg.encoding)
            if self.backend == "onnx" and encoding != "mono8":  # the network takes RGB; HOG any colour order
                pixels = convert_encoding(pixels, encoding, "rgb8")
            detections = self.detector.detect(pixels)
        except (ImageConversionError, ValueError) as err:
            return self._reject(what, str(err))
        self._add(view, msg.header, detections)

    def _on_external(self, view: str, msg: PersonDetectionArray):
        if not self._wanted():
            return
        what = f"{view}/external/detections"
        try:
            cameras = self._cameras()
        except CameraInfoError as err:
            return self._reject(what, str(err))
        mapped = view == "fisheye" and self.dewarped and self.raw_fisheye_input
        camera = cameras["raw fisheye"] if mapped else cameras[view]
        detections, reasons = external_detections(((box, score) for _, box, score in detections_from_array(msg)),
                                                  camera.width, camera.height)
        for reason in reasons:
            self._reject(what, reason)
        if mapped:
            detections = detections_in_view(detections, camera, cameras["fisheye"])
        self._add(view, msg.header, detections)

    def _add(self, view: str, header, detections):
        frame = self.sync.add(view, stamp_key(header), (header, detections))
        if frame is not None:
            self._track(frame)

    def _track(self, frame: dict):
        """Track one set {view: (header, detections)} and publish each view's tracked boxes."""
        stamp = frame[self.views[0]][0].stamp  # the set's time: its primary view's stamp
        t = stamp_seconds(stamp)
        try:
            tracked = self.tracker.update({v: d for v, (_, d) in frame.items()}, t)
        except ValueError as err:
            return self._reject(f"frame at {t:.3f} s", str(err))
        for v, (h, _) in frame.items():
            self.pubs[v].publish(detection_array(h, ((b.track_id, b.box, b.score) for b in tracked[v])))

    def destroy_node(self):
        """Stop the stereo worker and destroy the node."""
        if self.stereo:
            self.newest.close()
        return super().destroy_node()


main = main_for(DetectorNode, "detector_node")
