"""fusion_node: identity per track from both views' re-id and the stereo height.

Subscribes ``fisheye/reid``, ``rectilinear/reid`` (ReIdResultArray) and ``persons/heights``;
the two views' arrays of one stamp (paired by identical stamps, or around the rectilinear array
within the tolerance with ``approximate_sync``; a view silent for
``view_max_age_s`` is not waited for) decide every track they contain, with the track's
latest height (if not older than ``height_max_age_s``): one decision per track and frame.
Publishes ``persons/identities`` (IdentityArray, header of the triggering re-id array),
``persons/markers`` (a cylinder foot -> head and a text per identified person with a
height, rectilinear optical frame) and ``owner/pose`` (foot point of ``owner_id`` when it is
identified and its position is known). Path rule, fusion and rejection: perception/fusion.py.
The views' image sizes (is the whole person inside?) come from ``fisheye/dewarped/camera_info``
and ``rectilinear/camera_info``; a view's re-id arrays wait for its CameraInfo (rejected with
the reason until then).

The gallery heights for the rejection come from the reid nodes' SQLite ``gallery`` file
(stored at enrolment: measured from a live track or given in ``Enroll``), checked every
second and re-read only when another process has committed to it; a person without a height
is never rejected. A missing or unreadable file is logged (WARN) and means no heights until
it is readable.
"""
import math
from pathlib import Path

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo
from visualization_msgs.msg import Marker, MarkerArray

from bifocal_reid_msgs.msg import GalleryMatch, Identity, IdentityArray, PersonDetection, PersonHeightArray, \
    ReIdResultArray
from bifocal_reid_ros.perception.fusion import FusionSettings, ViewObservation, cylinder_pose, decide
from bifocal_reid_ros.perception.height import TrackHeight
from bifocal_reid_ros.reid.gallery import GalleryError, HeightReader
from bifocal_reid_ros.ros_io.detections import point
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, OK, WARN, InputMonitor, sync_params
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.spin import main_for
from bifocal_reid_ros.ros_io.sync import stamp_key

VIEWS = ("fisheye", "rectilinear")
# How often the gallery file is checked for changes [s]: a stat and one PRAGMA when unchanged.
_GALLERY_CHECK_S = 1.0
# The image each view's re-id boxes are in: the near path's dewarped view, the raw rectilinear.
INFO_TOPICS = {"fisheye": "fisheye/dewarped/camera_info", "rectilinear": "rectilinear/camera_info"}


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
    Param("min_confidence", 0.05, "unknown when the confidence (s2 - s1) / s2 is below", min=0.0, max=1.0),
    Param("marker_lifetime_s", 1.0, "lifetime of the markers [s]", min=0.0, max=3600.0),
    *sync_params(), *DIAGNOSTICS_PARAMS,
]


def _seconds(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


class FusionNode(Node):
    def __init__(self):
        super().__init__("fusion_node")
        self.schema = ParameterSchema(PARAMS)
        self.view_sizes = {view: None for view in VIEWS}  # (width, height) from each view's CameraInfo
        values = self.schema.declare(self)
        self._build_settings(values)
        self._reject = RejectionLog(self)
        self.gallery = HeightReader(Path(values["gallery"]).expanduser())
        self._gallery_problem, self._logged_heights = "", None
        self._refresh_heights()
        self.create_timer(_GALLERY_CHECK_S, self._refresh_heights)
        self.inputs = InputMonitor(self._reject, self.schema)
        self.sync = self.inputs.pairing(VIEWS, primary="rectilinear",
                                        on_reject=lambda view, why: self._reject(f"{view}/reid", why))
        self.last_stamp = {view: -math.inf for view in VIEWS}
        self.first_stamp = None  # a view not heard from yet is silent only view_max_age_s after this
        self.heights = {}                             # track id -> TrackHeight
        self.identities_pub = self.create_publisher(IdentityArray, "persons/identities", PUBLISHER)
        self.markers_pub = self.create_publisher(MarkerArray, "persons/markers", PUBLISHER)
        self.owner_pub = self.create_publisher(PoseStamped, "owner/pose", PUBLISHER)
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
        self.settings = FusionSettings(*sizes, values["gallery_height_px"], values["min_height_fraction"],
                                       values["border_px"], values["unknown_distance"], values["min_confidence"])

    def _on_info(self, view: str, msg: CameraInfo):
        size = (msg.width, msg.height)
        if size != self.view_sizes[view]:
            self.view_sizes[view] = size
            self.get_logger().info(f"{INFO_TOPICS[view]}: {view} view {size[0]}x{size[1]}")
            self._build_settings(self.schema.values)

    def _on_heights(self, msg: PersonHeightArray):
        stamp = _seconds(msg.header)
        for h in msg.heights:
            previous = self.heights.get(h.track_id)
            if previous is not None and stamp < previous.stamp:
                self._reject("persons/heights", f"track {h.track_id}: stamp {stamp:.9f} s is older than the last")
                continue
            head, foot = (np.array([p.x, p.y, p.z]) for p in (h.head, h.foot))
            self.heights[h.track_id] = TrackHeight(h.track_id, h.height, h.sigma, h.num_measurements, head, foot,
                                                   h.distance, stamp)

    def _on_reid(self, view: str, msg: ReIdResultArray):
        stamp = _seconds(msg.header)
        if msg.view and msg.view != view:
            return self._reject(f"{view}/reid", f"view is '{msg.view}', expected '{view}'")
        if self.view_sizes[view] is None:
            return self._reject(f"{view}/reid", f"no {INFO_TOPICS[view]} received yet (the view's image size)")
        if stamp < self.last_stamp[view]:
            return self._reject(f"{view}/reid", f"stamp {stamp:.9f} s is older than the last {self.last_stamp[view]:.9f} s")
        self.last_stamp[view] = stamp
        self.first_stamp = stamp if self.first_stamp is None else self.first_stamp
        other = VIEWS[1 - VIEWS.index(view)]
        pair = self.sync.add(view, stamp_key(msg.header), msg)
        if pair is not None:
            self._decide(pair, pair["rectilinear"].header)  # a pair's stamp: the rectilinear one
        elif max(self.last_stamp[other], self.first_stamp) < stamp - self.schema.values["view_max_age_s"]:
            self._decide({view: msg}, msg.header)  # the other view is silent: this one alone

    def _decide(self, arrays: dict, header):
        """Identities of every track in the re-id arrays of one stamp (one or both views)."""
        v = self.schema.values
        self.heights = {t: h for t, h in self.heights.items() if _seconds(header) - h.stamp <= v["height_max_age_s"]}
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
        out = IdentityArray(header=header)
        markers = MarkerArray()
        for track_id in sorted(set(seen["fisheye"]) | set(seen["rectilinear"])):
            try:
                d = decide(track_id, seen["fisheye"].get(track_id), seen["rectilinear"].get(track_id),
                           self.heights.get(track_id), self.gallery.heights, self.settings)
            except ValueError as err:
                self._reject(f"track {track_id}", str(err))
                continue
            out.identities.append(self._identity(d))
            if d.person_id and d.height is not None:
                markers.markers.extend(self._markers(header, d))
            if d.person_id and d.person_id == v["owner_id"] and d.height is not None:
                self.owner_pub.publish(PoseStamped(header=header, pose=_pose_at(d.height.foot)))
        self.identities_pub.publish(out)
        if markers.markers:
            self.markers_pub.publish(markers)

    @staticmethod
    def _identity(d) -> Identity:
        h = d.height
        return Identity(track_id=d.track_id, path=d.path, person_id=d.person_id, confidence=float(d.confidence),
                        ranking=[GalleryMatch(person_id=p, distance=float(s)) for p, s in d.ranking],
                        num_rejected_by_height=len(d.rejected),
                        height=math.nan if h is None else float(h.height),
                        height_sigma=math.nan if h is None else float(h.sigma),
                        position=point(None if h is None else h.foot))

    def _markers(self, header, d) -> list:
        centre, q, length = cylinder_pose(d.height.head, d.height.foot)
        lifetime = Duration(seconds=self.schema.values["marker_lifetime_s"]).to_msg()
        body = Marker(header=header, ns="identities", id=2 * d.track_id, type=Marker.CYLINDER,
                      action=Marker.ADD, lifetime=lifetime)
        body.pose = _pose_at(centre, q)
        body.scale.x = body.scale.y = 0.5
        body.scale.z = length
        body.color.r, body.color.g, body.color.b, body.color.a = 0.2, 0.6, 1.0, 0.5
        text = Marker(header=header, ns="identities", id=2 * d.track_id + 1, type=Marker.TEXT_VIEW_FACING,
                      action=Marker.ADD, lifetime=lifetime,
                      text=f"{d.person_id} {d.confidence:.2f} ({d.height.height:.2f} m)")
        text.pose = _pose_at(d.height.head)
        text.scale.z = 0.25
        text.color.r = text.color.g = text.color.b = text.color.a = 1.0
        return [body, text]

    def destroy_node(self):
        self.gallery.close()
        return super().destroy_node()


def _pose_at(position, quaternion=(0.0, 0.0, 0.0, 1.0)):
    pose = Pose()
    pose.position = point(position)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(c) for c in quaternion)
    return pose


main = main_for(FusionNode, "fusion_node")
