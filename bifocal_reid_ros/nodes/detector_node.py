"""detector_node: people detected and tracked per view, one track id per person across views.

Subscribes per view in ``views`` either the image (``backend: hog``) -
``rectilinear/image_raw`` and, for the fisheye, the near-path view ``fisheye/image_dewarped``
(``fisheye.view: dewarped``) or ``fisheye/image_raw`` (``fisheye.view: raw``) - or the
simulator's ``<view>/groundtruth/detections`` (``backend: groundtruth``). Publishes
``fisheye/detections`` and ``rectilinear/detections`` (PersonDetectionArray, header copied
from the input, track ids shared across the views in the overlap).

Fisheye boxes are always in the coordinates of the fisheye image the near path uses: with
``fisheye.view: dewarped`` the raw-image ground-truth boxes are mapped into the dewarped
view, whose camera follows from the ``dewarp.*`` parameters (the same names and defaults
as dewarp_node's, so one params file configures both). With both views, the two inputs of
one stamp are tracked together (exact stamp match); a stamp whose partner never arrives is
dropped.
"""

from rclpy.node import Node
from sensor_msgs.msg import Image

from bifocal_reid_msgs.msg import PersonDetectionArray

from bifocal_reid_ros.perception.cross_view import VIEWS, BifocalTracker, CrossViewMatcher
from bifocal_reid_ros.perception.detection import (BACKENDS, HogDetector, HogSettings, detections_in_view,
                                                   groundtruth_detections)
from bifocal_reid_ros.perception.tracking import TrackerSettings
from bifocal_reid_ros.ros_io.detections import detection_array, detections_from_array
from bifocal_reid_ros.ros_io.image import ImageConversionError, decoded, image_to_array
from bifocal_reid_ros.ros_io.dewarp_parameters import DEWARP_PARAMS, dewarped_view
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.rig_parameters import incomplete_rig, rig_error, rig_from_values, rig_params
from bifocal_reid_ros.ros_io.spin import main_for
from bifocal_reid_ros.ros_io.sync import ExactTimeSync, stamp_key


def _views_reason(views) -> str | None:
    if not views or any(v not in VIEWS for v in views) or len(set(views)) != len(views):
        return f"views = {views!r} must list fisheye and/or rectilinear, each once"
    return None


def _stride_reason(stride) -> str | None:
    return None if stride % 8 == 0 else f"hog.win_stride = {stride} is not a multiple of the 8 px HOG cell"


PARAMS = [
    Param("backend", "hog", "detector: hog (OpenCV HOG people detector on the images) or groundtruth "
          "(the simulator's true boxes, tracked like detections)", choices=BACKENDS, read_only=True),
    Param("views", ["fisheye", "rectilinear"], "views to detect in", read_only=True, check=_views_reason),
    Param("fisheye.view", "dewarped", "fisheye image the boxes refer to: dewarped (fisheye/image_dewarped, "
          "the near path) or raw (fisheye/image_raw)", choices=("dewarped", "raw"), read_only=True),
    *DEWARP_PARAMS,
    Param("hog.resize", 0.5, "image scale factor before HOG (people below ~100 px at this scale are missed)",
          min=0.05, max=4.0),
    Param("hog.win_stride", 8, "HOG window step [px of the resized image]", min=8, max=64, check=_stride_reason),
    Param("hog.scale", 1.05, "HOG pyramid step between detection scales", min=1.01, max=2.0),
    Param("hog.hit_threshold", 0.0, "minimum SVM margin of a HOG window hit", min=-5.0, max=10.0),
    Param("hog.nms_iou", 0.4, "overlap (IoU) above which the weaker of two boxes is suppressed", min=0.0, max=1.0),
    Param("tracker.min_hits", 3, "consecutive detections before a track is published with an id", min=1, max=100),
    Param("tracker.max_misses", 5, "consecutive missed frames a track survives", min=0, max=1000),
    Param("tracker.max_distance", 1.0, "largest centre jump of a match [predicted box heights]", min=0.01, max=10.0),
    Param("tracker.max_size_ratio", 1.5, "largest box height ratio of a match", min=1.0, max=10.0),
    Param("cross_view.min_iou", 0.3, "minimum IoU of a rectilinear box projected into the fisheye view and "
          "a fisheye box for one person", min=0.01, max=1.0),
    Param("cross_view.link_frames", 3, "consecutive associations before two tracks with different ids "
          "are given one id", min=1, max=100),
    *rig_params(),
]


class DetectorNode(Node):
    def __init__(self):
        super().__init__("detector_node")
        self.schema = ParameterSchema(PARAMS, cross_check=rig_error, overrides_check=incomplete_rig)
        values = self.schema.declare(self)
        self.backend, self.views = values["backend"], tuple(values["views"])
        self._reject = RejectionLog(self)
        self.tracker = BifocalTracker(self.views)
        self._build(values)
        self.sync = ExactTimeSync(self.views, on_reject=lambda view, why: self._reject(f"{view} image", why))
        self.pubs = {v: self.create_publisher(PersonDetectionArray, f"{v}/detections", PUBLISHER) for v in VIEWS}
        for view in self.views:
            if self.backend == "groundtruth":
                self.create_subscription(PersonDetectionArray, f"{view}/groundtruth/detections",
                                         lambda m, v=view: self._on_truth(v, m), SENSOR_SUBSCRIBER)
            else:
                topic = ("fisheye/image_dewarped" if values["fisheye.view"] == "dewarped" else "fisheye/image_raw") \
                    if view == "fisheye" else "rectilinear/image_raw"
                self.create_subscription(Image, topic, lambda m, v=view: self._on_image(v, m), SENSOR_SUBSCRIBER)
        self.add_post_set_parameters_callback(lambda _: self._build(self.schema.values))
        self.get_logger().info(f"{self.backend} detection in {', '.join(self.views)}"
                               f" (fisheye boxes in the {values['fisheye.view']} view)")

    def _build(self, values):
        self.rig = rig_from_values(values)
        self.dewarped = values["fisheye.view"] == "dewarped"
        self.cameras = {"rectilinear": self.rig.rectilinear,
                        "fisheye": dewarped_view(self.rig.fisheye, values)
                        if self.dewarped else self.rig.fisheye}
        self.hog = HogDetector(HogSettings(values["hog.resize"], values["hog.win_stride"], values["hog.scale"],
                                           values["hog.hit_threshold"], values["hog.nms_iou"])) \
            if self.backend == "hog" else None
        settings = TrackerSettings(values["tracker.min_hits"], values["tracker.max_misses"],
                                   values["tracker.max_distance"], values["tracker.max_size_ratio"])
        matcher = CrossViewMatcher.from_rig(self.rig, self.cameras["fisheye"], values["cross_view.min_iou"])
        self.tracker.reconfigure(settings, matcher, values["cross_view.link_frames"])

    def _wanted(self) -> bool:
        return any(self.pubs[v].get_subscription_count() for v in self.views)

    def _on_image(self, view: str, msg: Image):
        if not self._wanted():
            return
        camera = self.cameras[view]
        what = f"{view} image"
        if (msg.width, msg.height) != (camera.width, camera.height):
            return self._reject(what, f"size {msg.width}x{msg.height} differs from the {view} camera "
                                      f"{camera.width}x{camera.height} (rig / dewarp parameters)")
        try:
            detections = self.hog.detect(decoded(image_to_array(msg), msg.encoding)[0])
        except (ImageConversionError, ValueError) as err:
            return self._reject(what, str(err))
        self._add(view, msg.header, detections)

    def _on_truth(self, view: str, msg: PersonDetectionArray):
        if not self._wanted():
            return
        boxes = [box for _, box, _ in detections_from_array(msg)]
        detections = groundtruth_detections(boxes)
        if view == "fisheye" and self.dewarped:
            detections = detections_in_view(detections, self.rig.fisheye, self.cameras["fisheye"])
        self._add(view, msg.header, detections)

    def _add(self, view: str, header, detections):
        frame = self.sync.add(view, stamp_key(header), (header, detections))
        if frame is None:
            return
        t = header.stamp.sec + 1e-9 * header.stamp.nanosec
        try:
            tracked = self.tracker.update({v: d for v, (_, d) in frame.items()}, t)
        except ValueError as err:
            return self._reject(f"frame at {t:.3f} s", str(err))
        for v, (h, _) in frame.items():
            self.pubs[v].publish(detection_array(h, ((b.track_id, b.box, b.score) for b in tracked[v])))


main = main_for(DetectorNode, "detector_node")
