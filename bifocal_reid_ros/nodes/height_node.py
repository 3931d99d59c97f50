"""height_node: stereo height of every tracked person, filtered per track.

Subscribes ``stereo/disparity`` and ``rectilinear/detections`` (paired by identical stamps, or
around the detections within the tolerance with ``approximate_sync``;
boxes in the raw rectilinear image) and ``stereo/rectilinear/camera_info`` (the rectified
left R and P, to map the boxes into the disparity image); publishes ``persons/heights``
(PersonHeightArray, header of the detections: rectilinear optical frame) with the tracks
measured in that frame. The raw rectilinear camera comes from ``rectilinear/camera_info`` (a
changed calibration there is followed), the mounting from ``rig.mounting.*``.
"""

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo
from stereo_msgs.msg import DisparityImage

from bifocal_reid_msgs.msg import PersonDetection, PersonDetectionArray, PersonHeight, PersonHeightArray
from bifocal_reid_ros.perception.height import (CROWN_OVER_STATURE_M, HeightError, HeightEstimator, HeightFilter,
                                                HeightSettings)
from bifocal_reid_ros.ros_io.camera_info import CameraInfoError, camera_info_key, model_from_camera_info
from bifocal_reid_ros.ros_io.detections import detections_from_array, point
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, InputMonitor, sync_params
from bifocal_reid_ros.ros_io.image import ImageConversionError, image_to_array
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.rig_parameters import mounting_from_values, mounting_params
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.spin import main_for
from bifocal_reid_ros.ros_io.sync import stamp_key, stamp_seconds
from bifocal_reid_ros.stereo.geometry import StereoGeometry

PARAMS = [
    Param("sigma_m_px", 0.5, "matching standard deviation of a person's disparity [px] (eq. 1 sigma_m)",
          min=0.01, max=10.0),
    Param("sigma_row_px", 1.0, "localisation standard deviation of the head row [px] (eq. 3 sigma_y)",
          min=0.0, max=20.0),
    Param("ground_model", "mounting", "ground plane from rig.mounting (height, pitch) or fitted to the "
          "disparity below each person", choices=HeightEstimator.GROUND_MODELS),
    Param("crown_over_stature_m", CROWN_OVER_STATURE_M, "the box top (crown over hair, on shoe soles, walking) "
          "above the stature reported as the height [m] (perception/height.py; 0 for rigid simulated people)",
          min=-0.2, max=0.2),
    Param("mounting_height_sigma_m", 0.01, "calibration standard deviation of rig.mounting.height_m [m]: shared "
          "by every frame, so part of a track's sigma that no filtering reduces", min=0.0, max=1.0),
    Param("mounting_pitch_sigma_deg", 0.3, "calibration standard deviation of rig.mounting.pitch_deg [deg] "
          "(times a person's horizontal distance: shared by every frame too)", min=0.0, max=10.0),
    Param("filter_max_age_s", 2.0, "a track not measured for this long starts a new height estimate [s]",
          min=0.01, max=3600.0),
    Param("min_valid_pixels", 30, "valid disparity pixels needed in the torso band (and on the ground "
          "for the plane fit)", min=1, max=1000000),
    # Disparity trails the detections (SGM is the slow stage): detections wait for it by time;
    # they are small, so the count cap is generous.
    *sync_params(queue_size=32, window_s=1.0), *DIAGNOSTICS_PARAMS,
    *mounting_params(),
]


def geometry_from_info(info: CameraInfo, baseline_m: float) -> StereoGeometry:
    """Return the rectified stereo geometry of a rectified left CameraInfo with ``baseline_m``."""
    p = np.asarray(info.p, dtype=np.float64).reshape(3, 4)
    return StereoGeometry(p[0, 0], p[1, 1], p[0, 2], p[1, 2], baseline_m, np.asarray(info.r).reshape(3, 3))


class HeightNode(Node):
    """The height_node (module docstring): the stereo height of every tracked person, filtered per track."""

    def __init__(self, **options):  # rclpy Node options (bifocal_container: cli_args)
        super().__init__("height_node", **options)
        self.schema = ParameterSchema(PARAMS)
        self.schema.declare(self)
        self._reject = RejectionLog(self)
        self.info = None
        self.raw_key, self.raw_error, self.camera = None, "no rectilinear/camera_info received yet", None
        self.inputs = InputMonitor(self._reject, self.schema)
        self.sync = self.inputs.pairing(("disparity", "detections"), primary="detections", on_reject=self._reject)
        self.people = False  # the latest detections hold someone
        self.publisher = self.inputs.publisher(PersonHeightArray, "persons/heights", PUBLISHER)
        # disparity_node in roi_mode publishes nothing while nobody is detected.
        self.inputs.subscribe(DisparityImage, "stereo/disparity", lambda m: self._add("disparity", m),
                              SENSOR_SUBSCRIBER, expected=lambda: self.people)
        self.inputs.subscribe(PersonDetectionArray, "rectilinear/detections", lambda m: self._add("detections", m),
                              SENSOR_SUBSCRIBER)
        self.inputs.subscribe(CameraInfo, "stereo/rectilinear/camera_info", self._on_info, SENSOR_SUBSCRIBER)
        self.inputs.subscribe(CameraInfo, "rectilinear/camera_info", self._on_raw_info, SENSOR_SUBSCRIBER)
        self.add_post_set_parameters_callback(lambda _: self._build())

    def _build(self):
        if self.camera is None:
            return  # built when the first rectilinear/camera_info arrives
        values = self.schema.values
        settings = HeightSettings(values["sigma_m_px"], values["sigma_row_px"], values["ground_model"],
                                  values["min_valid_pixels"], values["crown_over_stature_m"],
                                  values["mounting_height_sigma_m"], values["mounting_pitch_sigma_deg"])
        self.estimator = HeightEstimator(self.camera, mounting_from_values(values), settings)
        # New settings or a new calibration change every sigma: earlier measurements are not comparable.
        self.filter = HeightFilter(values["filter_max_age_s"])

    def _on_info(self, msg: CameraInfo):
        self.info = msg

    def _on_raw_info(self, msg: CameraInfo):
        key = camera_info_key(msg)
        if key == self.raw_key:
            return
        self.raw_key = key
        try:
            self.camera, self.raw_error = model_from_camera_info(msg), None
        except CameraInfoError as err:
            self.raw_error = f"rectilinear/camera_info: {err}"
            return self._reject("rectilinear/camera_info", str(err))
        self.get_logger().info(f"rectilinear/camera_info: calibration {msg.width}x{msg.height} "
                               f"fx={self.camera.fx:.2f} fy={self.camera.fy:.2f}; heights follow it")
        self._build()

    def _add(self, key: str, msg):
        if key == "detections":
            self.people = bool(msg.detections)
        pair = self.sync.add(key, stamp_key(msg.header), msg)
        if pair is not None:
            self._process(pair["disparity"], pair["detections"])

    def _process(self, disparity_msg: DisparityImage, detections: PersonDetectionArray):
        if self.info is None:
            return self._reject("stereo/disparity", "no stereo/rectilinear/camera_info received yet")
        if self.raw_error:
            return self._reject("stereo/disparity", self.raw_error)
        try:
            disparity = image_to_array(disparity_msg.image)
            if disparity.dtype != np.float32 or disparity.ndim != 2:
                raise ImageConversionError(f"disparity encoding '{disparity_msg.image.encoding}' is not 32FC1")
            if (self.info.width, self.info.height) != (disparity_msg.image.width, disparity_msg.image.height):
                raise ValueError(f"size {disparity_msg.image.width}x{disparity_msg.image.height} differs from "
                                 f"stereo/rectilinear/camera_info {self.info.width}x{self.info.height}")
            geometry = geometry_from_info(self.info, disparity_msg.t)
            if abs(disparity_msg.f - geometry.fx) > 1e-3 * geometry.fx:
                raise ValueError(f"f = {disparity_msg.f} differs from the camera_info P fx = {geometry.fx}")
        except ValueError as err:  # ImageConversionError included
            return self._reject("stereo/disparity", str(err))
        stamp = stamp_seconds(detections.header.stamp)
        self.filter.expire(stamp)
        out = PersonHeightArray(header=detections.header)
        for track_id, box, _ in detections_from_array(detections):
            if track_id == PersonDetection.TRACK_NONE:
                self._reject("detection", f"box {box} has no track id")
                continue
            try:
                m = self.estimator.measure(disparity, geometry, box, disparity_msg.min_disparity)
                track = self.filter.update(track_id, stamp, m)
            except HeightError as err:
                self._reject(f"track {track_id}", str(err))
                continue
            out.heights.append(PersonHeight(track_id=track_id, height=track.height, sigma=track.sigma,
                                            num_measurements=track.count, head=point(track.head),
                                            foot=point(track.foot), distance=track.distance,
                                            foot_covariance=[float(c) for c in track.foot_covariance.ravel()]))
        self.publisher.publish(out)


main = main_for(HeightNode, "height_node")
