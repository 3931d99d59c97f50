"""camera_node: captures the fisheye and the rectilinear camera as stamped pairs.

Publishes ``fisheye/image_raw``, ``fisheye/camera_info``, ``rectilinear/image_raw``,
``rectilinear/camera_info``; both images of a pair carry one identical stamp. CameraInfo
comes from the ``rig.*`` parameters (config/rig.yaml); its R and P carry the stereo pose as in
a calibrated ROS stereo pair (the right P holds -fx * baseline), so downstream nodes take the
whole calibration from it. A live ``rig.*`` change that contradicts the frames the sources
deliver (their size) is refused with the reason; one that keeps the size is published. With ``sim.scenario`` set, the rig
simulator renders the pairs and the ground truth is published too:
``{fisheye,rectilinear}/groundtruth/detections`` (true boxes, track id = person label) and
``groundtruth/identities`` (true person ids, heights, foot points in the rectilinear frame).
With ``publish_tf`` (default) the rig's static transforms go to ``/tf_static`` (rig/frames.py:
``base_frame`` -> rectilinear optical frame from the mounting -> fisheye optical frame from the
rig), again whenever the rig parameters change.
``/diagnostics`` carries the pair rate against ``rate_hz``, missed pairs and failed reads.
"""
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from bifocal_reid_msgs.msg import IdentityArray, PersonDetectionArray

from bifocal_reid_ros.capture.pair_source import CameraPair, SimulatedPair
from bifocal_reid_ros.capture.sources import SOURCE_TYPES, EndOfStream, FrameReadError, SourceError
from bifocal_reid_ros.rig.frames import rig_links
from bifocal_reid_ros.rig.rig import CAMERAS
from bifocal_reid_ros.ros_io.camera_info import raw_camera_infos
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, FrameRate
from bifocal_reid_ros.ros_io.image import array_to_image, convert_encoding
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.sim_messages import truth_messages
from bifocal_reid_ros.ros_io.rig_parameters import incomplete_rig, rig_from_values, rig_params
from bifocal_reid_ros.ros_io.spin import StartupError, main_for, request_exit
from bifocal_reid_ros.ros_io.tf import BASE_FRAME_PARAM, TF_STATIC_PUBLISHER, TF_STATIC_TOPIC, TFMessage, \
    rig_frames_error, tf_message

ENCODINGS = ("rgb8", "bgr8", "mono8")


def _source_params(cam: str) -> list[Param]:
    return [
        Param(f"{cam}.source", "", f"{cam} source: device index or /dev/videoN, video file, "
              "image folder or glob", read_only=True),
        Param(f"{cam}.source_type", "auto", f"how to open {cam}.source", choices=SOURCE_TYPES,
              read_only=True),
    ]


PARAMS = [
    *_source_params("fisheye"), *_source_params("rectilinear"),
    Param("sim.scenario", "", "scenario YAML to render with the rig simulator instead of cameras "
          "(config/scenarios/); empty = use the camera sources", read_only=True),
    Param("sim.dataset", "", "re-id data set (PKU layout) whose camera-02 images dress the simulated "
          "people; empty = the scenario's setting", read_only=True),
    Param("rate_hz", 10.0, "pair rate [Hz]", min=0.1, max=120.0),
    Param("loop", True, "restart video files and image folders at their end", read_only=True),
    Param("encoding", "rgb8", "published image encoding", choices=ENCODINGS),
    Param("on_read_error", "retry", "a frame that cannot be read: skip the pair and retry "
          "at the next tick, or stop the node (exit code 2)", choices=("retry", "stop")),
    *DIAGNOSTICS_PARAMS,
    Param("publish_tf", True, "publish the rig's static transforms on /tf_static (off when the robot's "
          "own description, e.g. a URDF, publishes them)", read_only=True),
    BASE_FRAME_PARAM,
    *rig_params(),
]


class CameraNode(Node):
    def __init__(self):
        super().__init__("camera_node")
        self.frame_sizes = {}  # (width, height) per camera, known once the first pair is read
        self.schema = ParameterSchema(PARAMS, cross_check=self._parameters_error, overrides_check=incomplete_rig)
        values = self.schema.declare(self)
        try:
            if values["sim.scenario"]:
                self.pair_source = SimulatedPair(values["sim.scenario"], values["sim.dataset"], values["loop"])
            else:
                self.pair_source = CameraPair({cam: values[f"{cam}.source"] for cam in CAMERAS},
                                              {cam: values[f"{cam}.source_type"] for cam in CAMERAS},
                                              values["loop"])
        except SourceError as err:
            raise StartupError(str(err)) from None
        self._reject = RejectionLog(self)
        self.frame_rate = FrameRate(self._reject, self.schema, lambda: self.values["rate_hz"])
        self._apply(values)
        # The first pair is read now so that a size that contradicts the calibration stops
        # the node at start-up instead of at every frame.
        self._pending = self._read_pair()
        if self._pending is None:
            raise StartupError("the first frame pair could not be read")
        for cam, frame in self._pending[0].items():
            camera = self.rig.camera(cam)
            if frame.shape[1::-1] != (camera.width, camera.height):
                source = values["sim.scenario"] or values[f"{cam}.source"]
                raise StartupError(
                    f"{cam}.source '{source}' delivers {frame.shape[1]}x{frame.shape[0]} "
                    f"frames but rig.{cam}.width x rig.{cam}.height is {camera.width}x{camera.height}")
        self.frame_sizes = {cam: frame.shape[1::-1] for cam, frame in self._pending[0].items()}
        self.image_pubs = {cam: self.create_publisher(Image, f"{cam}/image_raw", PUBLISHER) for cam in CAMERAS}
        self.info_pubs = {cam: self.create_publisher(CameraInfo, f"{cam}/camera_info", PUBLISHER)
                          for cam in CAMERAS}
        self.truth_pubs = {f"{cam}/groundtruth/detections": self.create_publisher(
            PersonDetectionArray, f"{cam}/groundtruth/detections", PUBLISHER) for cam in CAMERAS}
        self.truth_pubs["groundtruth/identities"] = self.create_publisher(IdentityArray, "groundtruth/identities",
                                                                          PUBLISHER)
        self.tf_pub = self.create_publisher(TFMessage, TF_STATIC_TOPIC, TF_STATIC_PUBLISHER) \
            if values["publish_tf"] else None
        self._publish_tf()
        self.add_post_set_parameters_callback(lambda _: self._apply(self.schema.values))
        self.get_logger().info(
            f"publishing pairs at {values['rate_hz']} Hz from " + (
                f"scenario {values['sim.scenario']}" if values["sim.scenario"] else
                f"{values['fisheye.source']} | {values['rectilinear.source']}"))

    def _parameters_error(self, values) -> str | None:
        """Why these parameter values are refused: an invalid rig, or CameraInfo that would
        contradict the frames the sources deliver."""
        reason = rig_frames_error(values)
        if reason:
            return reason
        rig = rig_from_values(values)
        try:
            raw_camera_infos(rig)  # the pose must describe a stereo pair, fisheye on the right
        except ValueError as err:
            return str(err)
        for cam, (width, height) in self.frame_sizes.items():
            camera = rig.camera(cam)
            if (camera.width, camera.height) != (width, height):
                return (f"rig.{cam}.width x rig.{cam}.height {camera.width}x{camera.height} contradicts the "
                        f"{width}x{height} frames {cam}.source delivers: CameraInfo must describe the images")
        return None

    def _apply(self, values):
        self.values = values
        self.rig = rig_from_values(values)
        self.infos = raw_camera_infos(self.rig)
        if getattr(self, "timer", None) is not None:
            self.destroy_timer(self.timer)
        self.timer = self.create_timer(1.0 / values["rate_hz"], self._tick)
        if getattr(self, "tf_pub", None) is not None:
            self._publish_tf()

    def _publish_tf(self):
        if self.tf_pub is not None:  # static transforms: one message with the whole tree, as tf2 sends it
            links = rig_links(self.rig, self.values["base_frame"])
            self.tf_pub.publish(tf_message(links, self.get_clock().now().to_msg()))

    def _read_pair(self):
        try:
            return self.pair_source.read_pair()
        except FrameReadError as err:
            if self.values["on_read_error"] == "stop":
                self.get_logger().error(f"{err}; stopping (on_read_error=stop)")
                request_exit(self, 2)
            else:
                self._reject("frame pair", f"{err}; pair skipped (on_read_error=retry)")
                self.frame_rate.failed()
        except EndOfStream as end:
            self.get_logger().info(f"end of stream '{end}'; stopping")
            request_exit(self, 0)
        return None

    def _tick(self):
        pair, self._pending = self._pending or self._read_pair(), None
        if pair is None:
            return
        self.frame_rate.produced()
        frames, truth = pair
        stamp = self.get_clock().now().to_msg()
        for cam, frame in frames.items():
            header = Header(stamp=stamp, frame_id=self.rig.camera(cam).frame_id)
            info = self.infos[cam]
            info.header = header
            self.info_pubs[cam].publish(info)
            if self.image_pubs[cam].get_subscription_count() == 0:
                continue  # converting 7 MB frames nobody reads is the main cost
            pixels = convert_encoding(frame, "rgb8", self.values["encoding"])
            self.image_pubs[cam].publish(array_to_image(pixels, self.values["encoding"], header))
        if truth is not None:
            self._publish_truth(truth, stamp)

    def _publish_truth(self, truth, stamp):
        for topic, msg in truth_messages(truth, self.rig, stamp):
            self.truth_pubs[topic].publish(msg)

    def destroy_node(self):
        self.pair_source.close()
        super().destroy_node()


main = main_for(CameraNode, "camera_node")
