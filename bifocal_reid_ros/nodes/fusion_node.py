"""fusion_node: identity per track from both views' re-id and the stereo height.

Subscribes ``fisheye/reid``, ``rectilinear/reid`` (ReIdResultArray) and ``persons/heights``;
the two views' arrays of one stamp (paired by identical stamps, or around the rectilinear array
within the tolerance with ``approximate_sync``; a view silent for
``view_max_age_s`` is not waited for, and an array whose partner does not come within
``pairing_window_s``, or before a later pair completes, is decided alone) decide every track
they contain, with the track's
latest height (if not older than ``height_max_age_s``): one decision per track and frame, on
each person's median fused score over the track's last ``evidence_window_s`` (perception/fusion.py).
Every output is in ``base_frame`` (z up) whatever view triggered it, stamped with the input's
stamp: ``persons/identities`` (IdentityArray), ``persons/markers`` (an upright cylinder and a
text per identified person with a position) and, for ``owner_id``, ``owner/pose``
(PoseStamped) and ``owner/pose_with_covariance``. Positions (perception/positions.py): near
path from the fisheye foot point on the mounting's ground plane, overlap and long from the
stereo foot point, both with their covariance; orientation = direction of motion, else facing
the rig. The transforms into the base frame come from ``/tf_static`` (camera_node or the
robot's description); until they have arrived identities carry NaN positions, no marker or
pose is published, and ``/diagnostics`` says why. Path rule, fusion and rejection:
perception/fusion.py.

The views' cameras (is the whole person inside? the near path's foot ray) come from
``fisheye/dewarped/camera_info`` and ``rectilinear/camera_info``; a view's re-id arrays wait
for its CameraInfo (rejected with the reason until then). The gallery heights for the
rejection come from the reid nodes' SQLite ``gallery`` file (stored at enrolment: measured
from a live track or given in ``Enroll``), checked every second and re-read only when another
process has committed to it; a person without a height is never rejected. A missing or
unreadable file is logged (WARN) and means no heights until it is readable.
"""
import math
from pathlib import Path

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from bifocal_reid_msgs.msg import GalleryMatch, Identity, IdentityArray, PersonDetection, PersonHeightArray, \
    ReIdResultArray
from bifocal_reid_ros.perception.fusion import PATH_NEAR, FusionSettings, TrackEvidence, ViewObservation, decide
from bifocal_reid_ros.perception.height import TrackHeight, mounting_ground
from bifocal_reid_ros.perception.positions import STEREO, Headings, Position, PositionError, ground_foot_point, \
    ground_plane_in, transformed, yaw_quaternion
from bifocal_reid_ros.reid.gallery import GalleryError, HeightReader
from bifocal_reid_ros.rig.frames import StaticTransforms
from bifocal_reid_ros.ros_io.camera_info import CameraInfoError, camera_info_key, model_from_camera_info
from bifocal_reid_ros.ros_io.detections import point
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, OK, WARN, InputMonitor, sync_params
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.rig_parameters import mounting_from_values, mounting_params
from bifocal_reid_ros.ros_io.spin import main_for
from bifocal_reid_ros.ros_io.sync import stamp_key, stamp_seconds
from bifocal_reid_ros.ros_io.tf import BASE_FRAME_PARAM, TF_STATIC_SUBSCRIBER, TF_STATIC_TOPIC, TFMessage, \
    links_from_message

VIEWS = ("fisheye", "rectilinear")
# How often the gallery file is checked for changes [s]: a stat and one PRAGMA when unchanged.
_GALLERY_CHECK_S = 1.0
# The image each view's re-id boxes are in: the near path's dewarped view, the raw rectilinear.
INFO_TOPICS = {"fisheye": "fisheye/dewarped/camera_info", "rectilinear": "rectilinear/camera_info"}
REFERENCE_HEIGHT_M = 1.75  # DESIGN h_pW: the marker's length for a person without a stereo height
# Roll and pitch of a person are 0 by model (upright); a small variance keeps the matrix regular.
UPRIGHT_VARIANCE = 1e-6


PARAMS = [
    Param("owner_id", "", "gallery person id whose pose is published on owner/pose ('' = none)"),
    Param("gallery", "", "SQLite gallery file of the reid nodes (required); the persons' heights for the "
          "height rejection are read from it and re-read when it changes", read_only=True,
          check=lambda v: None if v.strip() else "gallery: a file path is required"),
    Param("view_max_age_s", 1.0, "a view whose last re-id array is older than this (in stamps) is silent: "
          "the other view's arrays are then decided alone instead of waiting for the pair [s]",
          min=0.0, max=60.0),
    Param("height_max_age_s", 2.0, "a track's height is used if not older than this [s]", min=0.0, max=3600.0),
    Param("gallery_height_px", 128.0, "person height of the gallery images [px]", min=1.0, max=4096.0),
    Param("min_height_fraction", 0.5, "a view is usable when the probe is at least this fraction of the "
          "gallery height tall", min=0.0, max=10.0),
    Param("border_px", 1, "a box this close to a view's edge is cut: the person is not whole there",
          min=0, max=1000),
    Param("unknown_distance", 0.8, "unknown when the best fused score (distance / median distance) is above",
          min=0.0, max=100.0),
    Param("height_floor_m", 0.04, "height error the measurement and gallery sigmas do not hold (posture, hair, "
          "shoes, box extent), added in quadrature to the height gate's sigma [m]", min=0.0, max=1.0),
    Param("min_confidence", 0.05, "unknown when the confidence (s2 - s1) / s2 is below", min=0.0, max=1.0),
    Param("evidence_window_s", 1.0, "a track is decided on each person's median fused score over its frames of "
          "this last window (0 = every frame alone) [s]", min=0.0, max=60.0),
    Param("marker_lifetime_s", 1.0, "lifetime of the markers [s]", min=0.0, max=3600.0),
    BASE_FRAME_PARAM,
    Param("foot_sigma_px", 2.0, "localisation sigma of the near-path foot pixel (on the box's bottom edge in the "
          "dewarped view) on each pixel axis; propagated to the ground position's covariance [px]",
          min=0.01, max=100.0),
    Param("person_radius_m", 0.15, "a box's bottom is the front of the feet: the near-path position is moved "
          "this far on along the viewing direction to the body's centre [m]", min=0.0, max=1.0),
    Param("person_radius_sigma_m", 0.05, "uncertainty of where the body's centre lies behind the box's bottom "
          "centre, in every ground direction; part of the near-path position's covariance [m]", min=0.0, max=1.0),
    Param("heading_window_s", 1.0, "the orientation is the direction of motion over this window [s]",
          min=0.05, max=60.0),
    Param("heading_min_speed_mps", 0.3, "slower than this over the window the person is taken to face the "
          "rig [m/s]", min=0.0, max=10.0),
    # The views' re-id arrays trail the frame by different times (the fisheye's image is dewarped
    # first): one waits for the other by time, and is decided alone when it does not come.
    *sync_params(queue_size=16, window_s=0.5), *DIAGNOSTICS_PARAMS,
    *mounting_params(),
]


class FusionNode(Node):
    """The fusion_node (module docstring): an identity per track from both views' re-id and the height."""

    def __init__(self, **options):  # rclpy Node options (bifocal_container: cli_args)
        super().__init__("fusion_node", **options)
        self.schema = ParameterSchema(PARAMS)
        self.view_sizes = {view: None for view in VIEWS}  # (width, height) from each view's CameraInfo
        values = self.schema.declare(self)
        self.evidence = None  # TrackEvidence, built with the settings
        self._build_settings(values)
        self._reject = RejectionLog(self)
        self.gallery = HeightReader(Path(values["gallery"]).expanduser())
        self._gallery_problem, self._logged_heights = "", None
        self._refresh_heights()
        self.create_timer(_GALLERY_CHECK_S, self._refresh_heights)
        self.inputs = InputMonitor(self._reject, self.schema)
        self.sync = self.inputs.pairing(VIEWS, primary="rectilinear",
                                        on_reject=lambda view, why: self._reject(f"{view}/reid", why),
                                        on_drop=self._decide_alone)
        self.last_decided = -math.inf  # stamp of the latest decision [s]
        self.last_stamp = {view: -math.inf for view in VIEWS}
        self.first_stamp = None  # a view not heard from yet is silent only view_max_age_s after this
        self.heights = {}                             # track id -> TrackHeight
        self.height_frames = {}                       # track id -> frame id of its stereo points
        self.tree = StaticTransforms()
        self.dewarped, self.rect_frame = None, None   # from the views' CameraInfos
        self.dewarped_key = None                      # the dewarped CameraInfo's content
        self.identities_pub = self.inputs.publisher(IdentityArray, "persons/identities", PUBLISHER)
        self.markers_pub = self.inputs.publisher(MarkerArray, "persons/markers", PUBLISHER)
        self.owner_pub = self.inputs.publisher(PoseStamped, "owner/pose", PUBLISHER)
        self.owner_cov_pub = self.inputs.publisher(PoseWithCovarianceStamped, "owner/pose_with_covariance",
                                                   PUBLISHER)
        self.create_subscription(TFMessage, TF_STATIC_TOPIC, self._on_tf_static, TF_STATIC_SUBSCRIBER)
        for view in VIEWS:
            # One view alone is decided alone (view_max_age_s): a silent view degrades, never stops the node.
            self.inputs.subscribe(ReIdResultArray, f"{view}/reid", lambda m, v=view: self._on_reid(v, m),
                                  SENSOR_SUBSCRIBER, needed=WARN)
        # Heights come only for people in the stereo overlap.
        self.inputs.subscribe(PersonHeightArray, "persons/heights", self._on_heights, SENSOR_SUBSCRIBER, needed=OK)
        for view, topic in INFO_TOPICS.items():
            self.inputs.subscribe(CameraInfo, topic, lambda m, v=view: self._on_info(v, m), SENSOR_SUBSCRIBER,
                                  needed=WARN)
        self.add_post_set_parameters_callback(lambda _: self._build_settings(self.schema.values))

    def _refresh_heights(self):
        try:
            heights, problem = self.gallery.refresh(), None
        except GalleryError as err:
            heights, problem = None, str(err)
        if problem != self._gallery_problem:
            self._gallery_problem = problem
            if problem:
                self.get_logger().warning(f"height rejection off until the gallery is readable: {problem}")
        if heights != self._logged_heights:  # logged when the heights change, not at every commit
            self._logged_heights = None if heights is None else dict(heights)
            if heights is not None:
                self.get_logger().info(f"gallery {self.gallery.path}: {len(heights)} persons with a known height")

    def _build_settings(self, values):
        # A view without CameraInfo yet has no observations (they are rejected): its size is unused.
        sizes = [self.view_sizes[view] or (0, 0) for view in VIEWS]
        self.mounting = mounting_from_values(values)
        self.headings = Headings(values["heading_window_s"], values["heading_min_speed_mps"])
        if self.evidence is None or self.evidence.window_s != values["evidence_window_s"]:
            self.evidence = TrackEvidence(values["evidence_window_s"])  # a new window starts afresh
        self.settings = FusionSettings(*sizes, values["gallery_height_px"], values["min_height_fraction"],
                                       values["border_px"], values["unknown_distance"], values["min_confidence"],
                                       values["height_floor_m"])

    def _on_info(self, view: str, msg: CameraInfo):
        size = (msg.width, msg.height)
        if view == "rectilinear":
            if not msg.header.frame_id:
                return self._reject(INFO_TOPICS[view], "no header.frame_id: the ground plane needs the camera's frame")
            self.rect_frame = msg.header.frame_id  # the mounting's ground plane hangs from it
        elif camera_info_key(msg) != self.dewarped_key:  # a calibration change, not only a new size
            try:
                self.dewarped = model_from_camera_info(msg)  # the near path's foot rays
            except CameraInfoError as err:
                return self._reject(INFO_TOPICS[view], str(err))
            self.dewarped_key = camera_info_key(msg)
        if size != self.view_sizes[view]:
            self.view_sizes[view] = size
            self.get_logger().info(f"{INFO_TOPICS[view]}: {view} view {size[0]}x{size[1]}")
            self._build_settings(self.schema.values)

    def _on_heights(self, msg: PersonHeightArray):
        stamp = stamp_seconds(msg.header.stamp)
        for h in msg.heights:
            previous = self.heights.get(h.track_id)
            if previous is not None and stamp < previous.stamp:
                self._reject("persons/heights", f"track {h.track_id}: stamp {stamp:.9f} s is older than the last")
                continue
            head, foot = (np.array([p.x, p.y, p.z]) for p in (h.head, h.foot))
            self.heights[h.track_id] = TrackHeight(h.track_id, h.height, h.sigma, h.num_measurements, head, foot,
                                                   h.distance, stamp, np.reshape(h.foot_covariance, (3, 3)))
            self.height_frames[h.track_id] = msg.header.frame_id

    def _on_tf_static(self, msg: TFMessage):
        try:
            for link in links_from_message(msg):
                self.tree.add(link)
        except ValueError as err:
            self._reject(TF_STATIC_TOPIC, str(err))

    def _on_reid(self, view: str, msg: ReIdResultArray):
        stamp = stamp_seconds(msg.header.stamp)
        if msg.view and msg.view != view:
            return self._reject(f"{view}/reid", f"view is '{msg.view}', expected '{view}'")
        if self.view_sizes[view] is None:
            return self._reject(f"{view}/reid", f"no {INFO_TOPICS[view]} received yet (the view's image size)")
        if stamp < self.last_stamp[view]:
            return self._reject(f"{view}/reid",
                                f"stamp {stamp:.9f} s is older than the last {self.last_stamp[view]:.9f} s")
        self.last_stamp[view] = stamp
        self.first_stamp = stamp if self.first_stamp is None else self.first_stamp
        other = VIEWS[1 - VIEWS.index(view)]
        pair = self.sync.add(view, stamp_key(msg.header), msg)
        if pair is not None:
            self._decide_once(pair, pair["rectilinear"].header)  # a pair's stamp: the rectilinear one
        elif max(self.last_stamp[other], self.first_stamp) < stamp - self.schema.values["view_max_age_s"]:
            self._decide_once({view: msg}, msg.header)  # the other view is silent: this one alone

    def _decide_alone(self, arrays: dict):
        """Decide the arrays of a pair whose partner never came."""
        self._decide_once(arrays, (arrays.get("rectilinear") or arrays["fisheye"]).header)

    def _decide_once(self, arrays: dict, header):
        """Decide a frame unless a frame of this stamp or a later one was decided.

        A silent view's arrays are decided on arrival: the pair it may still complete, or its
        drop, must not decide that frame again.
        """
        if stamp_seconds(header.stamp) > self.last_decided:
            self._decide(arrays, header)

    def _decide(self, arrays: dict, header):
        """Identities of every track in the re-id arrays of one stamp (one or both views)."""
        v, stamp = self.schema.values, stamp_seconds(header.stamp)
        self.last_decided = max(self.last_decided, stamp)
        self.heights = {t: h for t, h in self.heights.items() if stamp - h.stamp <= v["height_max_age_s"]}
        self.height_frames = {t: f for t, f in self.height_frames.items() if t in self.heights}
        self.headings.expire(stamp)
        self.evidence.expire(stamp)
        frames = {view: msg.header.frame_id for view, msg in arrays.items()}
        seen = {view: {} for view in VIEWS}
        for view, msg in arrays.items():
            for result in msg.results:
                if result.track_id == PersonDetection.TRACK_NONE:
                    self._reject(f"{view}/reid", "result without track id")
                    continue
                r = result.roi
                seen[view][result.track_id] = ViewObservation(
                    (r.x_offset, r.y_offset, r.width, r.height), result.probe_height_px,
                    tuple((m.person_id, m.distance) for m in result.ranking))
        header = Header(stamp=header.stamp, frame_id=v["base_frame"])  # one frame for the whole stream
        out = IdentityArray(header=header)
        markers = MarkerArray()
        for track_id in sorted(set(seen["fisheye"]) | set(seen["rectilinear"])):
            try:
                d = decide(track_id, seen["fisheye"].get(track_id), seen["rectilinear"].get(track_id),
                           self.heights.get(track_id), self.gallery.heights, self.settings, self.evidence, stamp)
            except ValueError as err:
                self._reject(f"track {track_id}", str(err))
                continue
            position = self._position(d, seen["fisheye"].get(track_id), frames.get("fisheye"))
            out.identities.append(self._identity(d, position))
            if position is None:
                continue
            yaw = self._heading(track_id, stamp_seconds(header.stamp), position)
            if d.person_id:
                markers.markers.extend(self._markers(header, d, position.point))
            if d.person_id and d.person_id == v["owner_id"]:
                self._publish_owner(header, position, *yaw)
        self.identities_pub.publish(out)
        if markers.markers:
            self.markers_pub.publish(markers)

    def _position(self, d, fisheye: ViewObservation | None, fisheye_frame: str | None) -> Position | None:
        """Return the track's foot point in the base frame, or None.

        The track's foot point in the base frame: stereo unless near (or without a height), else the
        fisheye foot point on the ground; None (with the reason on /diagnostics) when there is none.
        """
        base = self.schema.values["base_frame"]
        try:
            h = d.height
            if d.path != PATH_NEAR and h is not None and np.all(np.isfinite(h.foot)):
                to_base = self.tree.lookup(base, self.height_frames[d.track_id])
                return transformed(Position(h.foot, h.foot_covariance, STEREO), to_base)
            if fisheye is None:
                return None
            if self.dewarped is None or self.rect_frame is None:
                raise PositionError(f"no {' / '.join(INFO_TOPICS.values())} received yet")
            rect_in_base = self.tree.lookup(base, self.rect_frame)
            normal, offset = ground_plane_in(rect_in_base, mounting_ground(self.mounting, np.eye(3)).normal,
                                             self.mounting.height_m)
            v = self.schema.values
            return ground_foot_point(fisheye.box, self.dewarped, self.tree.lookup(base, fisheye_frame), normal,
                                     offset, v["foot_sigma_px"], v["person_radius_m"], v["person_radius_sigma_m"])
        except LookupError as err:
            self._reject("position", f"track {d.track_id}: no transform into {base!r} yet: {err.args[0]}")
        except PositionError as err:
            self._reject("position", f"track {d.track_id}: {err}")
        return None

    def _heading(self, track_id: int, stamp: float, position: Position) -> tuple[float, float]:
        """(yaw variance [rad^2], yaw [rad]): the direction of motion, else facing the rig (a guess: pi^2)."""
        # The rig is where the position was seen from: the stereo points' frame or, on the ground,
        # the rectilinear frame; both are in the tree since the position was found through them.
        seen_from = self.height_frames[track_id] if position.source == STEREO else self.rect_frame
        rig = self.tree.lookup(self.schema.values["base_frame"], seen_from).translation
        yaw, travelled = self.headings.update(track_id, stamp, position.point, rig, position.source)
        if travelled is None:
            return math.pi ** 2, yaw
        # The end points' horizontal errors across the displacement turn it by sigma / distance.
        horizontal = 0.5 * (position.covariance[0, 0] + position.covariance[1, 1])
        return min(math.pi ** 2, 2.0 * horizontal / travelled ** 2), yaw

    def _publish_owner(self, header, position: Position, yaw_variance: float, yaw: float):
        pose = _pose_at(position.point, yaw_quaternion(yaw))
        self.owner_pub.publish(PoseStamped(header=header, pose=pose))
        covariance = np.zeros((6, 6))  # x, y, z, roll, pitch, yaw
        covariance[:3, :3] = position.covariance
        covariance[3:, 3:] = np.diag([UPRIGHT_VARIANCE, UPRIGHT_VARIANCE, yaw_variance])
        msg = PoseWithCovarianceStamped(header=header)
        msg.pose.pose = pose
        msg.pose.covariance = [float(c) for c in covariance.ravel()]
        self.owner_cov_pub.publish(msg)

    @staticmethod
    def _identity(d, position: Position | None) -> Identity:
        h = d.height
        return Identity(track_id=d.track_id, path=d.path, person_id=d.person_id, confidence=float(d.confidence),
                        ranking=[GalleryMatch(person_id=p, distance=float(s)) for p, s in d.ranking],
                        num_rejected_by_height=len(d.rejected),
                        height=math.nan if h is None else float(h.height),
                        height_sigma=math.nan if h is None else float(h.sigma),
                        position=point(None if position is None else position.point))

    def _markers(self, header, d, foot) -> list:
        """Return an upright cylinder (base z is up) from the foot point, as tall as the person, and a text above."""
        measured = d.height is not None and math.isfinite(d.height.height)
        length = d.height.height if measured else REFERENCE_HEIGHT_M
        lifetime = Duration(seconds=self.schema.values["marker_lifetime_s"]).to_msg()
        body = Marker(header=header, ns="identities", id=2 * d.track_id, type=Marker.CYLINDER,
                      action=Marker.ADD, lifetime=lifetime)
        body.pose = _pose_at(foot + np.array([0.0, 0.0, 0.5 * length]))
        body.scale.x = body.scale.y = 0.5
        body.scale.z = float(length)
        body.color.r, body.color.g, body.color.b, body.color.a = 0.2, 0.6, 1.0, 0.5
        text = Marker(header=header, ns="identities", id=2 * d.track_id + 1, type=Marker.TEXT_VIEW_FACING,
                      action=Marker.ADD, lifetime=lifetime,
                      text=f"{d.person_id} {d.confidence:.2f}" + (f" ({d.height.height:.2f} m)" if measured else ""))
        text.pose = _pose_at(foot + np.array([0.0, 0.0, length + 0.2]))
        text.scale.z = 0.25
        text.color.r = text.color.g = text.color.b = text.color.a = 1.0
        return [body, text]

    def destroy_node(self):
        """Close the gallery's height reader and destroy the node."""
        self.gallery.close()
        return super().destroy_node()


def _pose_at(position, quaternion=(0.0, 0.0, 0.0, 1.0)):
    pose = Pose()
    pose.position = point(position)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(c) for c in quaternion)
    return pose


main = main_for(FusionNode, "fusion_node")
