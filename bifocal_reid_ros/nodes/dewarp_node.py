"""dewarp_node: perspective view of the fisheye (near path) and the rectified overlap pair.

Subscribes ``fisheye/image_raw``, ``rectilinear/image_raw`` and their ``camera_info``;
publishes ``fisheye/image_dewarped`` + ``fisheye/dewarped/camera_info`` and
``stereo/rectilinear/image_rect``, ``stereo/fisheye/image_rect`` + ``stereo/*/camera_info``
(P of the right view carries -fx * baseline, as stereo_image_proc expects). Maps are built
once per calibration; a ``rig.*`` or output parameter change rebuilds them.
"""

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from bifocal_reid_ros.rectify.dewarp import PerspectiveDewarper
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.rig.rig import CAMERAS
from bifocal_reid_ros.ros_io.camera_info import camera_info_from_model, camera_info_mismatch, camera_info_msg
from bifocal_reid_ros.ros_io.dewarp_parameters import DEWARP_PARAMS, dewarp_settings
from bifocal_reid_ros.ros_io.image import ImageConversionError, ReusableImage, convert_encoding, decoded, image_to_array
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.rig_parameters import incomplete_rig, rig_error, rig_from_values, rig_params
from bifocal_reid_ros.ros_io.spin import main_for
from bifocal_reid_ros.ros_io.sync import ExactTimeSync, stamp_key

PARAMS = [
    *DEWARP_PARAMS,
    Param("rectify.width", 0, "rectified pair width [px]; 0 = the rectilinear width scaled by "
          "rectify.focal_px over the rectilinear focal length (the rectilinear field of view)", min=0, max=8192),
    Param("rectify.height", 0, "rectified pair height [px]; 0 = the rectilinear height, scaled as the width",
          min=0, max=8192),
    Param("rectify.focal_px", 0.0, "rectified focal length [px]; 0 = the coarser camera's central focal "
          "length (a finer pair only interpolates the fisheye, at 4x the work per halving)",
          min=0.0, max=100000.0),
    Param("rectify.encoding", "mono8", "encoding of the rectified pair: mono8 (what SGM matches; a "
          "third of the remap work of rgb8) or same (as the raw images)", choices=("mono8", "same")),
    *rig_params(),
]


class DewarpNode(Node):
    def __init__(self):
        super().__init__("dewarp_node")
        self.schema = ParameterSchema(PARAMS, cross_check=rig_error, overrides_check=incomplete_rig)
        self._build(self.schema.declare(self))
        self._reject = RejectionLog(self)
        self._buffers: dict[tuple, ReusableImage] = {}
        self.info_error = {cam: None for cam in CAMERAS}
        self.last_stamp = {cam: (-1, 0) for cam in CAMERAS}
        self.sync = ExactTimeSync(CAMERAS, on_reject=lambda cam, why: self._reject(f"{cam}/image_raw", why))
        self.dewarped_pub = self.create_publisher(Image, "fisheye/image_dewarped", PUBLISHER)
        self.dewarped_info_pub = self.create_publisher(CameraInfo, "fisheye/dewarped/camera_info", PUBLISHER)
        self.rect_pubs = {cam: self.create_publisher(Image, f"stereo/{cam}/image_rect", PUBLISHER) for cam in CAMERAS}
        self.rect_info_pubs = {cam: self.create_publisher(CameraInfo, f"stereo/{cam}/camera_info", PUBLISHER)
                               for cam in CAMERAS}
        for cam in CAMERAS:
            self.create_subscription(Image, f"{cam}/image_raw", lambda m, c=cam: self._on_image(c, m),
                                     SENSOR_SUBSCRIBER)
            self.create_subscription(CameraInfo, f"{cam}/camera_info", lambda m, c=cam: self._on_info(c, m),
                                     SENSOR_SUBSCRIBER)
        self.add_post_set_parameters_callback(lambda _: self._build(self.schema.values))

    def _build(self, values):
        self.rig = rig_from_values(values)
        self.dewarper = PerspectiveDewarper(self.rig.fisheye, **dewarp_settings(values))
        self.rectifier = StereoRectifier(self.rig, values["rectify.width"] or None,
                                         values["rectify.height"] or None, values["rectify.focal_px"] or None)
        self.rect_fields = {"rectilinear": self.rectifier.camera_info("left"),
                            "fisheye": self.rectifier.camera_info("right")}
        self.get_logger().info(
            f"maps built: dewarped {self.dewarper.camera.width}x{self.dewarper.camera.height} "
            f"f={self.dewarper.camera.fx:.1f}px, rectified {self.rectifier.left_camera.width}x"
            f"{self.rectifier.left_camera.height} f={self.rectifier.left_camera.fx:.1f}px "
            f"baseline={self.rectifier.baseline_m:.3f}m")

    def _on_info(self, cam: str, msg: CameraInfo):
        self.info_error[cam] = camera_info_mismatch(msg, self.rig.camera(cam))
        if self.info_error[cam]:
            self._reject(f"{cam}/camera_info", self.info_error[cam])

    def _on_image(self, cam: str, msg: Image):
        stamp = stamp_key(msg.header)
        if stamp <= self.last_stamp[cam]:  # the dewarped view is published before pairing
            return self._reject(f"{cam}/image_raw", f"stamp {stamp[0]}.{stamp[1]:09d} is not after the last "
                                                   f"frame ({self.last_stamp[cam][0]}.{self.last_stamp[cam][1]:09d})")
        self.last_stamp[cam] = stamp
        if self.info_error[cam]:
            return self._reject(f"{cam}/image_raw", f"its camera_info contradicts the rig: {self.info_error[cam]}")
        camera = self.rig.camera(cam)
        if (msg.width, msg.height) != (camera.width, camera.height):
            return self._reject(f"{cam}/image_raw", f"size {msg.width}x{msg.height} differs from rig.{cam} "
                                                    f"{camera.width}x{camera.height}")
        try:
            self._process(cam, msg, *decoded(image_to_array(msg), msg.encoding))
        except ImageConversionError as err:
            self._reject(f"{cam}/image_raw", str(err))

    def _process(self, cam: str, msg: Image, pixels, encoding: str):
        if cam == "fisheye" and self.dewarped_pub.get_subscription_count():
            self.dewarped_pub.publish(self.dewarp(pixels, encoding, msg.header))
            self.dewarped_info_pub.publish(camera_info_from_model(self.dewarper.camera, msg.header))
        pair = self.sync.add(cam, stamp_key(msg.header), (msg.header, pixels, encoding))
        if pair is None or not any(p.get_subscription_count() for p in self.rect_pubs.values()):
            return
        for side, (header, image, encoding) in pair.items():
            self.rect_pubs[side].publish(self.rectify(side, image, encoding, header))
            self.rect_info_pubs[side].publish(camera_info_msg(self.rect_fields[side], header))

    def _buffer(self, output: str, encoding: str) -> ReusableImage:
        key = (output, encoding)
        if key not in self._buffers:
            self._buffers[key] = ReusableImage(encoding)
        return self._buffers[key]

    def dewarp(self, pixels, encoding: str, header) -> Image:
        """The dewarped view as a message, remapped straight into the outgoing buffer."""
        out = self._buffer("dewarped", encoding)
        camera = self.dewarper.camera
        self.dewarper.apply(pixels, out.pixels(camera.height, camera.width))
        return out.message(header)

    def rectify(self, side: str, pixels, encoding: str, header) -> Image:
        target = encoding if self.schema.values["rectify.encoding"] == "same" else "mono8"
        out = self._buffer(side, target)
        camera = self.rectifier.left_camera
        remap = self.rectifier.apply_left if side == "rectilinear" else self.rectifier.apply_right
        remap(convert_encoding(pixels, encoding, target), out.pixels(camera.height, camera.width))
        return out.message(header)

main = main_for(DewarpNode, "dewarp_node")
