"""dewarp_node: perspective view of the fisheye (near path) and the rectified overlap pair.

Subscribes ``fisheye/image_raw``, ``rectilinear/image_raw`` and their ``camera_info``;
publishes ``fisheye/dewarped/image`` + ``fisheye/dewarped/camera_info`` and
``stereo/rectilinear/image_rect``, ``stereo/fisheye/image_rect`` + ``stereo/*/camera_info``
(P of the right view carries -fx * baseline, as stereo_image_proc expects).

The calibration is the raw CameraInfos' (as in image_proc): K and distortion per camera, the
stereo pose from their R and P as in a calibrated ROS stereo pair (rectilinear left, fisheye
right; rectify/stereo_rectify.py). Maps are built once per calibration: a CameraInfo whose
content changes, or an output parameter change, rebuilds them (logged once). The rectified pair is made of
the raw images of one stamp (or, with ``approximate_sync``, the closest within the tolerance)
and carries the rectilinear image's stamp on both sides.
"""

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from bifocal_reid_ros.rectify.dewarp import DEFAULT_HFOV_DEG, DEFAULT_SIZE, PerspectiveDewarper
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.rig.rig import CAMERAS
from bifocal_reid_ros.ros_io.camera_info import CameraInfoError, camera_info_from_model, camera_info_key, \
    camera_info_msg, model_from_camera_info, stereo_from_camera_infos
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, InputMonitor, sync_params
from bifocal_reid_ros.ros_io.image import ImageConversionError, ReusableImage, convert_encoding, decoded, \
    image_to_array
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.spin import main_for
from bifocal_reid_ros.ros_io.sync import stamp_key

PARAMS = [
    Param("dewarp.width", DEFAULT_SIZE[0], "dewarped fisheye view width [px]", min=16, max=8192),
    Param("dewarp.height", DEFAULT_SIZE[1], "dewarped fisheye view height [px]", min=16, max=8192),
    Param("dewarp.hfov_deg", DEFAULT_HFOV_DEG, "horizontal opening angle of the dewarped view [deg]; "
          "0 = use dewarp.focal_px", min=0.0, max=179.0),
    Param("dewarp.focal_px", 0.0, "focal length of the dewarped view [px] when dewarp.hfov_deg is 0; "
          "0 = the fisheye's focal length at its centre", min=0.0, max=100000.0),
    Param("rectify.width", 0, "rectified pair width [px]; 0 = the rectilinear width scaled by "
          "rectify.focal_px over the rectilinear focal length (the rectilinear field of view)", min=0, max=8192),
    Param("rectify.height", 0, "rectified pair height [px]; 0 = the rectilinear height, scaled as the width",
          min=0, max=8192),
    Param("rectify.focal_px", 0.0, "rectified focal length [px]; 0 = the coarser camera's central focal "
          "length (a finer pair only interpolates the fisheye, at 4x the work per halving)",
          min=0.0, max=100000.0),
    Param("rectify.encoding", "mono8", "encoding of the rectified pair: mono8 (what SGM matches; a "
          "third of the remap work of rgb8) or same (as the raw images)", choices=("mono8", "same")),
    *sync_params(), *DIAGNOSTICS_PARAMS,
]


def dewarp_settings(values) -> dict:
    """Keyword arguments of PerspectiveDewarper from parameter values."""
    hfov = values["dewarp.hfov_deg"] or None
    return {"width": values["dewarp.width"], "height": values["dewarp.height"], "hfov_deg": hfov,
            "focal_px": None if hfov else (values["dewarp.focal_px"] or None)}


class DewarpNode(Node):
    """The dewarp_node (module docstring): the fisheye's perspective view and the rectified pair."""

    def __init__(self, **options):  # rclpy Node options (bifocal_container: cli_args)
        super().__init__("dewarp_node", **options)
        self.schema = ParameterSchema(PARAMS)
        self.schema.declare(self)
        self._reject = RejectionLog(self)
        self._buffers: dict[tuple, ReusableImage] = {}
        self.infos = {cam: None for cam in CAMERAS}       # latest CameraInfo per raw camera
        self.info_keys = {cam: None for cam in CAMERAS}   # its content, to notice a change cheaply
        self.info_error = {cam: None for cam in CAMERAS}
        self.dewarper = self.rectifier = None             # built on demand from the infos
        self.last_stamp = {cam: (-1, 0) for cam in CAMERAS}
        self.inputs = InputMonitor(self._reject, self.schema)
        # The rectified pair is one stereo pair: both sides take the rectilinear (left) stamp.
        self.sync = self.inputs.pairing(CAMERAS, primary="rectilinear",
                                        on_reject=lambda cam, why: self._reject(f"{cam}/image_raw", why))
        self.dewarped_pub = self.inputs.publisher(Image, "fisheye/dewarped/image", PUBLISHER)
        self.dewarped_info_pub = self.inputs.publisher(CameraInfo, "fisheye/dewarped/camera_info", PUBLISHER)
        self.rect_pubs = {cam: self.inputs.publisher(Image, f"stereo/{cam}/image_rect", PUBLISHER) for cam in CAMERAS}
        self.rect_info_pubs = {cam: self.inputs.publisher(CameraInfo, f"stereo/{cam}/camera_info", PUBLISHER)
                               for cam in CAMERAS}
        for cam in CAMERAS:
            self.inputs.subscribe(Image, f"{cam}/image_raw", lambda m, c=cam: self._on_image(c, m),
                                  SENSOR_SUBSCRIBER)
            self.inputs.subscribe(CameraInfo, f"{cam}/camera_info", lambda m, c=cam: self._on_info(c, m),
                                  SENSOR_SUBSCRIBER)
        self.add_post_set_parameters_callback(lambda _: self._invalidate(*CAMERAS))

    def _invalidate(self, *cams):
        """Mark the maps that depend on ``cams`` for a rebuild before their next use."""
        if "fisheye" in cams:
            self.dewarper = None
        self.rectifier = None

    def _dewarper(self) -> PerspectiveDewarper:
        if self.dewarper is None:
            self.dewarper = PerspectiveDewarper(model_from_camera_info(self.infos["fisheye"]),
                                                **dewarp_settings(self.schema.values))
            camera = self.dewarper.camera
            self.get_logger().info(f"dewarp map built: {camera.width}x{camera.height} f={camera.fx:.1f}px")
        return self.dewarper

    def _rectifier(self) -> StereoRectifier:
        """Return the rectifier of the latest infos; CameraInfoError when they describe no stereo pair."""
        if self.rectifier is None:
            values = self.schema.values
            stereo = stereo_from_camera_infos(self.infos["rectilinear"], self.infos["fisheye"])
            try:
                self.rectifier = StereoRectifier(stereo, values["rectify.width"] or None,
                                                 values["rectify.height"] or None, values["rectify.focal_px"] or None)
            except ValueError as err:
                raise CameraInfoError(f"camera_info R/P of the pair: {err}") from None
            self.rect_fields = {"rectilinear": self.rectifier.camera_info("left"),
                                "fisheye": self.rectifier.camera_info("right")}
            left = self.rectifier.left_camera
            self.get_logger().info(f"rectification maps built: {left.width}x{left.height} f={left.fx:.1f}px "
                                   f"baseline={self.rectifier.baseline_m:.3f}m")
        return self.rectifier

    def _on_info(self, cam: str, msg: CameraInfo):
        key = camera_info_key(msg)
        if key == self.info_keys[cam]:
            return
        self.infos[cam], self.info_keys[cam] = msg, key
        try:
            model_from_camera_info(msg)
            self.info_error[cam] = None
            self.get_logger().info(f"{cam}/camera_info: calibration {msg.width}x{msg.height} {msg.distortion_model} "
                                   f"k={[round(float(v), 3) for v in msg.k]} d={[round(float(v), 6) for v in msg.d]}; "
                                   "maps follow it")
        except CameraInfoError as err:
            self.info_error[cam] = str(err)
            self._reject(f"{cam}/camera_info", self.info_error[cam])
        self._invalidate(cam)

    def _on_image(self, cam: str, msg: Image):
        stamp = stamp_key(msg.header)
        if stamp <= self.last_stamp[cam]:  # the dewarped view is published before pairing
            return self._reject(f"{cam}/image_raw",
                                f"stamp {stamp[0]}.{stamp[1]:09d} is not after the last "
                                f"frame ({self.last_stamp[cam][0]}.{self.last_stamp[cam][1]:09d})")
        self.last_stamp[cam] = stamp
        info = self.infos[cam]
        if info is None:
            return self._reject(f"{cam}/image_raw", f"no {cam}/camera_info received yet")
        if self.info_error[cam]:
            return self._reject(f"{cam}/image_raw", f"its camera_info is unusable: {self.info_error[cam]}")
        if (msg.width, msg.height) != (info.width, info.height):
            return self._reject(f"{cam}/image_raw", f"size {msg.width}x{msg.height} differs from {cam}/camera_info "
                                                    f"{info.width}x{info.height}")
        try:
            self._process(cam, msg, *decoded(image_to_array(msg), msg.encoding))
        except ImageConversionError as err:
            self._reject(f"{cam}/image_raw", str(err))

    def _process(self, cam: str, msg: Image, pixels, encoding: str):
        if cam == "fisheye" and self.dewarped_pub.get_subscription_count():
            self.dewarped_pub.publish(self.dewarp(pixels, encoding, msg.header))
        if cam == "fisheye" and (self.dewarped_pub.get_subscription_count()
                                 or self.dewarped_info_pub.get_subscription_count()):  # fusion_node reads its size
            self.dewarped_info_pub.publish(camera_info_from_model(self._dewarper().camera, msg.header))
        pair = self.sync.add(cam, stamp_key(msg.header), (msg.header, pixels, encoding))
        if pair is None or not any(p.get_subscription_count() for p in self.rect_pubs.values()):
            return
        try:
            self._rectifier()
        except CameraInfoError as err:
            return self._reject("stereo pair", str(err))
        stamp = pair["rectilinear"][0].stamp
        for side, (raw_header, image, encoding) in pair.items():
            header = Header(stamp=stamp, frame_id=raw_header.frame_id)
            self.rect_pubs[side].publish(self.rectify(side, image, encoding, header))
            self.rect_info_pubs[side].publish(camera_info_msg(self.rect_fields[side], header))

    def _buffer(self, output: str, encoding: str) -> ReusableImage:
        key = (output, encoding)
        if key not in self._buffers:
            self._buffers[key] = ReusableImage(encoding)
        return self._buffers[key]

    def dewarp(self, pixels, encoding: str, header) -> Image:
        """Return the dewarped view as a message, remapped straight into the outgoing buffer."""
        out = self._buffer("dewarped", encoding)
        dewarper = self._dewarper()
        camera = dewarper.camera
        dewarper.apply(pixels, out.pixels(camera.height, camera.width))
        return out.message(header)

    def rectify(self, side: str, pixels, encoding: str, header) -> Image:
        """Return the rectified ``side`` image as a message (the input encoding, or mono8 by parameter)."""
        target = encoding if self.schema.values["rectify.encoding"] == "same" else "mono8"
        out = self._buffer(side, target)
        camera = self.rectifier.left_camera
        remap = self.rectifier.apply_left if side == "rectilinear" else self.rectifier.apply_right
        remap(convert_encoding(pixels, encoding, target), out.pixels(camera.height, camera.width))
        return out.message(header)


main = main_for(DewarpNode, "dewarp_node")
