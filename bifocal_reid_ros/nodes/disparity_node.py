"""disparity_node: SGM disparity of the rectified pair, as stereo_image_proc's disparity node.

Topics have stereo_image_proc's generic names, set up by remapping (config/graph.yaml: left
is the rectilinear camera, right the fisheye). Subscribes ``left/image_rect``,
``right/image_rect`` and their ``left/camera_info``, ``right/camera_info``, paired by identical
stamps (or, with ``approximate_sync``, around the left image within the tolerance); publishes
``disparity`` (stereo_msgs/DisparityImage: 32FC1, f = fx of the left P, T = baseline
from the right P, invalid pixels below min_disparity) and, when subscribed, ``points2``
(PointCloud2 x y z rgb in the left rectified frame). Nothing is matched while neither output
has a subscriber.

``roi_mode``: only the boxes of ``left/detections`` are matched (each in a window
grown by ``roi_margin`` context and the disparity search reach), pixels outside the boxes
are invalid; no detections, no output. The detections are a fifth input of the pairing: the
rectified pair waits for the detections of its own stamp (they trail it by the detector's
time) while that stamp is within ``pairing_window_s`` of the newest one received, and is
matched once they arrive; boxes of another frame are never used. A pair whose detections do
not come within the window (the detector skipped that frame: it works on the newest only)
is not matched, and counted as unpaired on ``/diagnostics``.
The boxes are in the raw left image, so they are mapped into the rectified left image
through the raw ``left/raw/camera_info`` and the rectified left R and P (an identity R with
the same K and no distortion maps them unchanged).
"""
import array
from dataclasses import fields

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField
from stereo_msgs.msg import DisparityImage

from bifocal_reid_msgs.msg import PersonDetectionArray
from bifocal_reid_ros.rectify.boxes import rectified_boxes
from bifocal_reid_ros.ros_io.camera_info import CameraInfoError, model_from_camera_info
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, InputMonitor, sync_params
from bifocal_reid_ros.ros_io.image import array_to_image, convert_encoding, image_to_array
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.qos import LATEST_ONLY, PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.spin import main_for
from bifocal_reid_ros.ros_io.sync import stamp_key
from bifocal_reid_ros.stereo.geometry import StereoGeometry
from bifocal_reid_ros.stereo.points import XYZRGB_DTYPE, baseline_from_projection, disparity_to_points, \
    points_to_xyzrgb
from bifocal_reid_ros.stereo.sgm import PARAMETER_RANGES, SgmMatcher, SgmParameters, validation_error

SIDES = ("left", "right")
# OpenCV's fixed-point disparities have 4 fractional bits; without subpixel they are rounded.
SUBPIXEL_STEP = 1.0 / 16.0
_POINT_FIELDS = [PointField(name=name, offset=XYZRGB_DTYPE.fields[name][1], datatype=PointField.FLOAT32, count=1)
                 for name in XYZRGB_DTYPE.names]


def _core_param(name: str, default) -> Param:
    rng = PARAMETER_RANGES[name]
    return Param(name, default, rng.description, rng.minimum, rng.maximum, rng.step or None)


PARAMS = [
    *(_core_param(f.name, f.default) for f in fields(SgmParameters)),
    Param("roi_mode", False, "Match only the boxes of left/detections (plus roi_margin and the "
          "search reach); pixels outside them are invalid", read_only=True),
    Param("points_organized", False, "points2 keeps the image grid with NaN points (otherwise only "
          "valid points, is_dense)"),
    # In roi_mode the pair waits for its detections, which trail it by the detector's time: by
    # time, not by count; 10 pairs cap the memory.
    *sync_params(queue_size=10, window_s=1.0), *DIAGNOSTICS_PARAMS,
]


def sgm_parameters(values) -> SgmParameters:
    """Return the SGM parameters from the node's parameter values."""
    return SgmParameters(**{f.name: values[f.name] for f in fields(SgmParameters)})


def sgm_error(values) -> str | None:
    """Cross-parameter check for the schema: the core's reason, or None."""
    return validation_error(sgm_parameters(values))


def stereo_geometry(left: CameraInfo, right: CameraInfo, width: int, height: int) -> StereoGeometry:
    """Geometry of a rectified pair of ``width`` x ``height``; ValueError names the bad field."""
    for side, info in zip(SIDES, (left, right)):
        if (info.width, info.height) != (width, height):
            raise ValueError(f"{side} camera_info size {info.width}x{info.height} differs from the image "
                             f"{width}x{height}")
        if not np.isfinite(info.p).all():
            raise ValueError(f"{side} camera_info P {np.asarray(info.p).tolist()} is not finite")
    p_left = np.asarray(left.p).reshape(3, 4)
    if p_left[0, 0] <= 0 or p_left[1, 1] <= 0:
        raise ValueError(f"left camera_info P: fx {p_left[0, 0]} and fy {p_left[1, 1]} must be > 0")
    try:
        baseline = baseline_from_projection(right.p)
    except ValueError as err:
        raise ValueError(f"right camera_info {err}") from None
    return StereoGeometry(p_left[0, 0], p_left[1, 1], p_left[0, 2], p_left[1, 2], baseline, cx_right=right.p[2])


def grey_from_image(msg: Image) -> np.ndarray:
    """Grey uint8 pixels of an 8-bit mono or colour Image (a view for mono)."""
    return convert_encoding(image_to_array(msg), msg.encoding, "mono8")


def rgb_from_image(msg: Image) -> np.ndarray:
    """RGB (or grey) uint8 pixels of an Image accepted by :func:`grey_from_image`, for point colours."""
    pixels = image_to_array(msg)
    return pixels if msg.encoding in ("mono8", "8UC1") else convert_encoding(pixels, msg.encoding, "rgb8")


def disparity_image(disparity: np.ndarray, matcher: SgmMatcher, geometry: StereoGeometry, header) -> DisparityImage:
    """Return a DisparityImage with stereo_image_proc's fields for a matcher result."""
    p = matcher.params
    msg = DisparityImage(header=header, f=float(geometry.fx), t=float(geometry.baseline_m),
                         min_disparity=float(p.min_disparity),
                         max_disparity=float(p.min_disparity + p.disparity_range - 1),
                         delta_d=SUBPIXEL_STEP if p.subpixel else 1.0)
    msg.image = array_to_image(disparity, "32FC1", header)
    h, w = disparity.shape
    x, y, width, height = matcher.valid_window(w, h)
    msg.valid_window.x_offset, msg.valid_window.y_offset = x, y
    msg.valid_window.width, msg.valid_window.height = width, height
    return msg


def match_pair(matcher: SgmMatcher, left: Image, right: Image, boxes=None) -> np.ndarray:
    """Disparity of two rectified Image messages (the whole image, or only ``boxes`` (x0, y0, x1, y1))."""
    left_grey, right_grey = grey_from_image(left), grey_from_image(right)
    if left_grey.shape != right_grey.shape:
        raise ValueError(f"right image {right.width}x{right.height} differs from left {left.width}x{left.height}")
    if boxes is None:
        return matcher.compute(left_grey, right_grey)
    return matcher.compute_boxes(left_grey, right_grey, boxes)


def point_cloud(disparity: np.ndarray, colours: np.ndarray, geometry: StereoGeometry, min_disparity: float,
                organized: bool, header) -> PointCloud2:
    """PointCloud2 (x y z rgb float32) of the disparity in the left rectified frame."""
    g = geometry
    points = disparity_to_points(disparity, g.fx, g.fy, g.cx, g.cy, g.baseline_m, min_disparity, g.cx_right)
    cloud = points_to_xyzrgb(points, colours, organized)
    height, width = cloud.shape if organized else (1, cloud.shape[0])
    data = array.array("B")
    data.frombytes(cloud.tobytes())
    return PointCloud2(header=header, height=height, width=width, fields=_POINT_FIELDS, is_bigendian=False,
                       point_step=XYZRGB_DTYPE.itemsize, row_step=XYZRGB_DTYPE.itemsize * width, data=data,
                       is_dense=not organized)


class DisparityNode(Node):
    """The disparity_node (module docstring): SGM disparity of the rectified pair."""

    def __init__(self, **options):  # rclpy Node options (bifocal_container: cli_args)
        super().__init__("disparity_node", **options)
        self.schema = ParameterSchema(PARAMS, cross_check=sgm_error)
        values = self.schema.declare(self)
        self.matcher = SgmMatcher(sgm_parameters(values))
        self._reject = RejectionLog(self)
        self.info_seen = {side: False for side in SIDES}
        self.inputs = InputMonitor(self._reject, self.schema)
        keys = ("left", "right", "left_info", "right_info") + (("detections",) if values["roi_mode"] else ())
        self.sync = self.inputs.pairing(keys, on_reject=lambda _, why: self._reject("stereo pair", why))
        self.disparity_pub = self.inputs.publisher(DisparityImage, "disparity", PUBLISHER)
        self.points_pub = self.inputs.publisher(PointCloud2, "points2", PUBLISHER)
        for side in SIDES:
            self.inputs.subscribe(Image, f"{side}/image_rect", lambda m, s=side: self._on_image(s, m),
                                  LATEST_ONLY)
            self.inputs.subscribe(CameraInfo, f"{side}/camera_info", lambda m, s=side: self._on_info(s, m),
                                  LATEST_ONLY)
        self.raw_camera = None
        if values["roi_mode"]:
            self.inputs.subscribe(PersonDetectionArray, "left/detections", lambda m: self._add("detections", m),
                                  SENSOR_SUBSCRIBER)
            self.inputs.subscribe(CameraInfo, "left/raw/camera_info", self._on_raw_info, SENSOR_SUBSCRIBER)
        self.add_post_set_parameters_callback(self._rebuild)

    def _rebuild(self, _):
        params = sgm_parameters(self.schema.values)
        if params != self.matcher.params:
            self.matcher = SgmMatcher(params)

    def _on_info(self, side: str, msg: CameraInfo):
        self.info_seen[side] = True
        self._add(f"{side}_info", msg)

    def _on_raw_info(self, msg: CameraInfo):
        try:
            self.raw_camera = model_from_camera_info(msg)
        except CameraInfoError as err:
            self.raw_camera = None
            self._reject(self.resolve_topic_name("left/raw/camera_info"), str(err))

    def _on_image(self, side: str, msg: Image):
        if not self.info_seen[side]:
            return self._reject(self.resolve_topic_name(f"{side}/image_rect"),
                                f"no {self.resolve_topic_name(f'{side}/camera_info')} received yet")
        self._add(side, msg)

    def _add(self, key: str, msg):
        pair = self.sync.add(key, stamp_key(msg.header), msg)
        if pair is None:
            return
        want_points = self.points_pub.get_subscription_count() > 0
        if not want_points and not self.disparity_pub.get_subscription_count():
            return
        left, right = pair["left"], pair["right"]
        try:
            geometry = stereo_geometry(pair["left_info"], pair["right_info"], left.width, left.height)
            boxes = self._boxes(pair["detections"], left, pair["left_info"]) if "detections" in pair else None
            if boxes == []:
                return
            disparity = match_pair(self.matcher, left, right, boxes)
            colours = rgb_from_image(left) if want_points else None
        except ValueError as err:  # ImageConversionError included
            return self._reject("stereo pair", str(err))
        self.disparity_pub.publish(disparity_image(disparity, self.matcher, geometry, left.header))
        if want_points:
            self.points_pub.publish(point_cloud(disparity, colours, geometry, self.matcher.params.min_disparity,
                                                self.schema.values["points_organized"], left.header))

    def _boxes(self, det: PersonDetectionArray, left: Image, left_info: CameraInfo):
        """Boxes (x0, y0, x1, y1) of the frame's detections in the rectified left image ([] = none)."""
        if not det.detections:
            return []
        if self.raw_camera is None:
            raise ValueError("roi_mode needs left/raw/camera_info to map the detections; none received yet")
        rois = [d.roi for d in det.detections]
        return rectified_boxes([(r.x_offset, r.y_offset, r.x_offset + r.width, r.y_offset + r.height) for r in rois],
                               self.raw_camera, left_info.r, left_info.p, left.width, left.height)


main = main_for(DisparityNode, "disparity_node")
