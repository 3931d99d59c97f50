"""camera_node: captures the fisheye and the rectilinear camera as stamped pairs.

Publishes ``fisheye/image_raw``, ``fisheye/camera_info``, ``rectilinear/image_raw``,
``rectilinear/camera_info``; both images of a pair carry one identical stamp. CameraInfo
comes from the ``rig.*`` parameters (config/rig.yaml), or per camera from
``<cam>.camera_info_url``; ``<cam>/set_camera_info`` stores a new calibration. Its R and P
carry the stereo pose as in a calibrated ROS stereo pair (the right P holds -fx * baseline),
so downstream nodes take the whole calibration from it. A live ``rig.*`` change that
contradicts the frames the sources deliver (their size) is refused with the reason; one that
keeps the size is published. With ``publish_tf`` (default) the rig's static transforms go to
``/tf_static`` (rig/frames.py: ``base_frame`` -> rectilinear optical frame from the mounting ->
fisheye optical frame from the rig), again whenever the rig parameters change.
``/diagnostics`` carries the pair rate against ``rate_hz``, missed pairs and failed reads. With
``sim.scenario`` set, the rig simulator renders the pairs and the ground truth is published
too: ``{fisheye,rectilinear}/groundtruth/detections`` (true boxes, track id = person label)
and ``groundtruth/identities`` (true person ids, heights, foot points in the rectilinear frame).
A scenario with realism's calibration error (sim/realism.py) renders with its true rig but
replaces the ``rig.*`` parameters with its estimated rig at start-up, so CameraInfo, TF and
everything downstream carry the calibration error.

Sources ``aravis:<device id>`` are GenICam cameras: they stream on their own, the pair is
stamped with the exposure time (device timestamps mapped to ROS time) and published as it
completes, in the cameras' own encodings (Bayer stays Bayer). Other sources are read at
``rate_hz`` and stamped with the read time.
"""
import threading

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image
from sensor_msgs.srv import SetCameraInfo
from std_msgs.msg import Header

from bifocal_reid_msgs.msg import IdentityArray, PersonDetectionArray

from bifocal_reid_ros.capture.pair_source import AravisPair, CameraPair, SimulatedPair
from bifocal_reid_ros.capture.sources import SOURCE_TYPES, EndOfStream, FrameReadError, SourceError
from bifocal_reid_ros.rig.frames import rig_links
from bifocal_reid_ros.rig.rig import CAMERAS, rig_to_parameters
from bifocal_reid_ros.ros_io.camera_info import raw_camera_infos
from bifocal_reid_ros.ros_io.camera_settings import (ARAVIS_PREFIX, CameraInfoStore, CameraStatus,
                                                     aravis_settings, device_settings, settings_params)
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, FrameRate
from bifocal_reid_ros.ros_io.image import array_to_image, convert_encoding, encodings_from
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema, plain
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.sim_messages import truth_messages
from bifocal_reid_ros.ros_io.rig_parameters import incomplete_rig, rig_from_values, rig_params
from bifocal_reid_ros.ros_io.spin import StartupError, main_for, request_exit
from bifocal_reid_ros.ros_io.tf import BASE_FRAME_PARAM, TF_STATIC_PUBLISHER, TF_STATIC_TOPIC, TFMessage, \
    rig_frames_error, tf_message


def _source_params(cam: str) -> list[Param]:
    return [
        Param(f"{cam}.source", "", f"{cam} source: {ARAVIS_PREFIX}<device id> (GenICam camera as Aravis "
              "lists it), device index or /dev/videoN, video file, image folder or glob", read_only=True),
        Param(f"{cam}.source_type", "auto", f"how to open {cam}.source", choices=SOURCE_TYPES,
              read_only=True),
        *settings_params(cam),
    ]


PARAMS = [
    *_source_params("fisheye"), *_source_params("rectilinear"),
    Param("sim.scenario", "", "scenario YAML to render with the rig simulator instead of cameras "
          "(config/scenarios/); empty = use the camera sources", read_only=True),
    Param("sim.dataset", "", "re-id data set (PKU layout) whose camera-02 images dress the simulated "
          "people; empty = the scenario's setting", read_only=True),
    Param("rate_hz", 10.0, "pair rate [Hz]", min=0.1, max=120.0),
    Param("loop", True, "restart video files and image folders at their end", read_only=True),
    Param("encoding", "rgb8", "published image encoding", choices=encodings_from("rgb8")),
    Param("on_read_error", "retry", "a frame that cannot be read: skip the pair and retry "
          "at the next tick, or stop the node (exit code 2)", choices=("retry", "stop")),
    Param("pair_slop_s", 0.005, "aravis: largest difference of the two exposure times paired [s]; "
          "unmatched frames are dropped and counted", min=0.0, max=1.0, read_only=True),
    Param("require_both", True, "aravis: publish only complete pairs; false = while one camera is "
          "lost, the other's frames are published alone", read_only=True),
    Param("exposure_leader", "", "aravis: camera whose exposure and gain (e.g. its auto loops' choice) the "
          "other camera takes, so both views keep comparable brightness; empty = each its own",
          choices=("", *CAMERAS), read_only=True),
    *DIAGNOSTICS_PARAMS,
    Param("publish_tf", True, "publish the rig's static transforms on /tf_static (off when the robot's "
          "own description, e.g. a URDF, publishes them)", read_only=True),
    BASE_FRAME_PARAM,
    *rig_params(),
]


class CameraNode(Node):
    """The camera_node (module docstring): both cameras captured as stamped pairs."""

    def __init__(self, **options):  # rclpy Node options (bifocal_container: cli_args)
        super().__init__("camera_node", **options)
        self._closing = threading.Event()
        self.frame_sizes = {}  # (width, height) per camera of a polled source, known once the first pair is read
        self.schema = ParameterSchema(PARAMS, cross_check=self._parameters_error, overrides_check=incomplete_rig)
        values = self.schema.declare(self)
        self.info_store = CameraInfoStore(values)
        values = self._load_camera_info()
        self.streaming = any(values[f"{cam}.source"].startswith(ARAVIS_PREFIX) for cam in CAMERAS)
        try:
            self.pair_source = self._open_source(values)
        except SourceError as err:
            raise StartupError(str(err)) from None
        values = self._advertise_calibration(values)
        self._reject = RejectionLog(self)
        self.frame_rate = FrameRate(self._reject, self.schema, lambda: self.values["rate_hz"])
        self.tf_pub = self.create_publisher(TFMessage, TF_STATIC_TOPIC, TF_STATIC_PUBLISHER) \
            if values["publish_tf"] else None
        self._apply(values)
        if self.streaming:
            self._start_streaming(values)
        else:
            self._check_first_pair(values)
        self.image_pubs = {cam: self.create_publisher(Image, f"{cam}/image_raw", PUBLISHER) for cam in CAMERAS}
        self.info_pubs = {cam: self.create_publisher(CameraInfo, f"{cam}/camera_info", PUBLISHER)
                          for cam in CAMERAS}
        self.truth_pubs = {f"{cam}/groundtruth/detections": self.create_publisher(
            PersonDetectionArray, f"{cam}/groundtruth/detections", PUBLISHER) for cam in CAMERAS}
        self.truth_pubs["groundtruth/identities"] = self.create_publisher(IdentityArray, "groundtruth/identities",
                                                                          PUBLISHER)
        for cam in CAMERAS:
            self.create_service(SetCameraInfo, f"{cam}/set_camera_info",
                                lambda request, response, cam=cam: self._set_camera_info(cam, request, response))
        self.add_on_set_parameters_callback(self._check_settings)
        self.add_post_set_parameters_callback(lambda _: self._apply(self.schema.values))
        if self.streaming:
            self._stream_thread = threading.Thread(target=self._stream, name="publish pairs", daemon=True)
            self._stream_thread.start()
        self.get_logger().info(
            ("publishing pairs as the cameras deliver them from " if self.streaming else
             f"publishing pairs at {values['rate_hz']} Hz from ") + (
                f"scenario {values['sim.scenario']}" if values["sim.scenario"] else
                f"{values['fisheye.source']} | {values['rectilinear.source']}"))

    def _open_source(self, values):
        if values["sim.scenario"]:
            return SimulatedPair(values["sim.scenario"], values["sim.dataset"], values["loop"])
        if self.streaming:
            specs = {cam: values[f"{cam}.source"] for cam in CAMERAS}
            plain = [f"{cam}.source" for cam, spec in specs.items() if not spec.startswith(ARAVIS_PREFIX)]
            if plain:
                raise SourceError(f"{plain[0]}: both cameras must be {ARAVIS_PREFIX} sources when one is "
                                  "(the pair is stamped and paired by the cameras' clocks)")
            return AravisPair({cam: spec[len(ARAVIS_PREFIX):] for cam, spec in specs.items()},
                              {cam: aravis_settings(values, cam) for cam in CAMERAS}, values["pair_slop_s"],
                              values["require_both"], values["rate_hz"], exposure_leader=values["exposure_leader"])
        return CameraPair({cam: values[f"{cam}.source"] for cam in CAMERAS},
                          {cam: values[f"{cam}.source_type"] for cam in CAMERAS}, values["loop"],
                          {cam: device_settings(values, cam) for cam in CAMERAS})

    def _start_streaming(self, values):
        for cam, (width, height) in self.pair_source.sizes().items():
            camera = self.rig.camera(cam)
            if (width, height) != (camera.width, camera.height):
                self.pair_source.close()
                raise StartupError(f"{cam}.source '{values[f'{cam}.source']}' is set to {width}x{height} but "
                                   f"rig.{cam}.width x rig.{cam}.height is {camera.width}x{camera.height}")
        for cam in CAMERAS:
            self._reject.add_status_source(CameraStatus(self.get_fully_qualified_name(), cam, self.pair_source))
        for cam, camera in self.pair_source.cameras.items():
            self.get_logger().info(f"{cam}: {camera.device_id} {camera.camera.readback()}")

    def _check_first_pair(self, values):
        # The first pair is read now so that a size that contradicts the calibration stops
        # the node at start-up instead of at every frame.
        self._pending = self._read_pair()
        if self._pending is None:
            raise StartupError("the first frame pair could not be read")
        for cam, frame in self._pending[0].items():
            camera = self.rig.camera(cam)
            if frame.shape[1::-1] != (camera.width, camera.height):
                source = values["sim.scenario"] or values[f"{cam}.source"]
                requested = getattr(self.pair_source, "sources", {}).get(cam)
                requested = f" (requested {requested.requested})" if getattr(requested, "requested", "") else ""
                raise StartupError(
                    f"{cam}.source '{source}' delivers {frame.shape[1]}x{frame.shape[0]} "
                    f"frames{requested} but rig.{cam}.width x rig.{cam}.height is {camera.width}x{camera.height}")
        self.frame_sizes = {cam: frame.shape[1::-1] for cam, frame in self._pending[0].items()}

    def _parameters_error(self, values) -> str | None:
        """Return why these parameter values are refused, or None.

        Why these parameter values are refused: an invalid rig, or CameraInfo that would
        contradict the frames a polled source delivers (GenICam sizes: _check_settings).
        """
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

    def _load_camera_info(self):
        """Intrinsics from each ``<cam>.camera_info_url`` replace the rig file's, as parameters."""
        loaded = self.info_store.load_all()
        if loaded:
            result = self.set_parameters([Parameter(name, value=value) for name, value in loaded.items()])
            failed = [r.reason for r in result if not r.successful]
            if failed:
                raise StartupError(f"camera_info_url: {failed[0]}")
        return dict(self.schema.values)

    def _advertise_calibration(self, values):
        """Replace the ``rig.*`` parameters by a simulated scenario's estimated rig (calibration error)."""
        scenario = getattr(self.pair_source, "scenario", None)
        if scenario is None or scenario.estimated_rig is None:
            return values
        params = rig_to_parameters(scenario.estimated_rig)
        params.update({f"rig.{cam}.frame_id": values[f"rig.{cam}.frame_id"] for cam in CAMERAS})
        result = self.set_parameters([Parameter(name, value=value) for name, value in params.items()])
        failed = [r.reason for r in result if not r.successful]
        if failed:
            raise StartupError(f"sim.scenario: estimated rig: {failed[0]}")
        self.get_logger().info(f"advertising the scenario's estimated rig (calibration errors "
                               f"{scenario.calibration_errors})")
        return dict(self.schema.values)

    def _check_settings(self, parameters):
        """Live camera settings are checked against the cameras' own limits and the rig."""
        if not self.streaming:
            return SetParametersResult(successful=True)
        proposed = {**self.schema.values, **{p.name: plain(p.value) for p in parameters}}
        for cam in CAMERAS:
            settings = aravis_settings(proposed, cam)
            rig_size = (proposed[f"rig.{cam}.width"], proposed[f"rig.{cam}.height"])
            if (settings.width, settings.height) != rig_size:
                return SetParametersResult(successful=False, reason=(
                    f"{cam}: {settings.width}x{settings.height} frames would contradict rig.{cam} "
                    f"({rig_size[0]}x{rig_size[1]})"))
            reason = self.pair_source.check(cam, settings)
            if reason:
                return SetParametersResult(successful=False, reason=f"{cam}: {reason}")
        return SetParametersResult(successful=True)

    def _apply(self, values):
        self.values = values
        self.rig = rig_from_values(values)
        self.infos = raw_camera_infos(self.rig)
        self._publish_tf()
        if self.streaming:
            self.pair_source.set_trigger_rate(values["rate_hz"])
            for cam in CAMERAS:
                self.pair_source.update(cam, aravis_settings(values, cam))
            return
        if getattr(self, "timer", None) is not None:
            self.destroy_timer(self.timer)
        self.timer = self.create_timer(1.0 / values["rate_hz"], self._tick)

    def _publish_tf(self):
        if getattr(self, "tf_pub", None) is not None:  # static: one message with the whole tree, as tf2 sends it
            links = rig_links(self.rig, self.values["base_frame"])
            self.tf_pub.publish(tf_message(links, self.get_clock().now().to_msg()))

    def _set_camera_info(self, cam, request, response):
        camera = self.rig.camera(cam)
        response.success, response.status_message = self.info_store.store(
            cam, request.camera_info, (camera.width, camera.height), lambda values: self.set_parameters(
                [Parameter(name, value=value) for name, value in values.items()]))
        if response.success:
            self.get_logger().info(f"{cam}/set_camera_info: {response.status_message}")
        else:
            self._reject(f"{cam}/set_camera_info request", response.status_message)
        return response

    def _stream(self):
        while self.context.ok() and not self._closing.is_set():
            pair = self.pair_source.next_pair(0.2)
            if pair is not None:
                self.frame_rate.produced()
                try:
                    self._publish(pair.frames, Time(nanoseconds=pair.stamp_ns).to_msg())
                except RuntimeError:  # rclpy's RCLError once a signal has shut the context down
                    if self.context.ok():
                        raise
                    return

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
        self._publish({cam: (frame, "rgb8") for cam, frame in frames.items()}, stamp, self.values["encoding"])
        if truth is not None:
            self._publish_truth(truth, stamp)

    def _publish(self, frames, stamp, encoding=None):
        """Publish ``frames`` ({cam: (pixels, encoding)}), converted to ``encoding`` if given."""
        for cam, (pixels, source_encoding) in frames.items():
            header = Header(stamp=stamp, frame_id=self.rig.camera(cam).frame_id)
            info = self.infos[cam]
            info.header = header
            self.info_pubs[cam].publish(info)
            if self.image_pubs[cam].get_subscription_count() == 0:
                continue  # converting 7 MB frames nobody reads is the main cost
            target = encoding or source_encoding
            pixels = convert_encoding(pixels, source_encoding, target)
            self.image_pubs[cam].publish(array_to_image(pixels, target, header))

    def _publish_truth(self, truth, stamp):
        for topic, msg in truth_messages(truth, self.rig, stamp):
            self.truth_pubs[topic].publish(msg)

    def destroy_node(self):
        """Stop the streaming thread, close the pair source and destroy the node."""
        self._closing.set()
        if getattr(self, "_stream_thread", None) is not None:
            self._stream_thread.join(timeout=2)
        self.pair_source.close()
        super().destroy_node()


main = main_for(CameraNode, "camera_node")
